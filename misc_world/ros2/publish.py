"""The Zenoh side of the ROS 2 view: rmw_zenoh's key expressions, attachments and graph liveliness
tokens (``misc_world.ros2.rmw``), so ``ros2 topic list/echo``, RViz and Foxglove on ROS 2 with
``rmw_zenoh_cpp`` see the topics, without a bridge.

One ROS node (``misc_ros2`` in the view's namespace: token ``NN``) owns every publisher (token ``MP``
each, declared when its topic is first published).  A transient-local topic (the map) is published
through a Zenoh *advanced publisher* with a cache of ``depth`` samples, publisher detection and
sporadic heartbeats (0.5 s), which is what rmw_zenoh's transient-local subscriptions (advanced
subscribers with history and late-publisher detection) query to get the last map when they join late.
Volatile topics use plain publishers.  Congestion control: drop for poses and coverage (stale anyway),
block for the map and the paths (the last one must arrive).
"""

from __future__ import annotations

import contextlib
import time

import zenoh

from misc_world.ros2 import rmw
from misc_world.ros2.msgs import MAP, PATH, Ros
from misc_world.ros2.view import Topics

NODE_NAME = "misc_ros2"
NODE_ID = 0
HEARTBEAT_S = 0.5


class _Pub:
    def __init__(self, pub, token, key: str, gid: bytes) -> None:
        self.pub = pub
        self.token = token
        self.key = key
        self.gid = gid
        self.seq = 0


class RmwZenohPublisher:
    """Publishes serialised messages on rmw_zenoh keys; ``close()`` undeclares everything."""

    def __init__(self, session: zenoh.Session, ros: Ros, topics: Topics, domain: int = 0) -> None:
        if not 0 <= int(domain) <= 232:
            raise ValueError(f"ROS domain id must be 0..232, got {domain}")
        self.session = session
        self.ros = ros
        self.topics = topics
        self.domain = int(domain)
        self.zid = str(session.info.zid())
        self._pubs: dict[str, _Pub] = {}
        self._next_id = NODE_ID + 1
        self.node_key = rmw.node_token(self.domain, self.zid, NODE_ID, topics.namespace, NODE_NAME)
        self._node_token = session.liveliness().declare_token(self.node_key)
        self.published = 0

    def declare(self, topic: str, ros_type: str) -> _Pub:
        p = self._pubs.get(topic)
        if p is not None:
            return p
        qos = self.topics.qos(topic)
        type_hash = self.ros.key_hash(ros_type)
        key = rmw.data_key(self.domain, topic, ros_type, type_hash)
        lv = rmw.entity_token(self.domain, self.zid, NODE_ID, self._next_id, "MP", self.topics.namespace,
                              NODE_NAME, topic, ros_type, type_hash, qos)
        self._next_id += 1
        block = ros_type in (MAP, PATH)
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        if qos.transient_local:
            from zenoh import ext

            pub = ext.declare_advanced_publisher(
                self.session, key, congestion_control=cc, reliability=zenoh.Reliability.RELIABLE,
                cache=ext.CacheConfig(max_samples=qos.depth),
                sample_miss_detection=ext.MissDetectionConfig(sporadic_heartbeat=HEARTBEAT_S),
                publisher_detection=True)
        else:
            pub = self.session.declare_publisher(key, congestion_control=cc, reliability=zenoh.Reliability.RELIABLE)
        token = self.session.liveliness().declare_token(lv)
        p = self._pubs[topic] = _Pub(pub, token, key, rmw.gid_for(lv))
        return p

    def write(self, topic: str, ros_type: str, data: bytes) -> None:
        p = self.declare(topic, ros_type)
        p.seq += 1
        p.pub.put(data, attachment=rmw.attachment(p.seq, time.time_ns(), p.gid))
        self.published += 1

    @property
    def keys(self) -> dict[str, str]:
        return {t: p.key for t, p in self._pubs.items()}

    def close(self) -> None:
        for p in self._pubs.values():
            for ent in (p.token, p.pub):
                with contextlib.suppress(Exception):
                    ent.undeclare()
        self._pubs = {}
        with contextlib.suppress(Exception):
            self._node_token.undeclare()
