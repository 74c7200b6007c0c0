"""``--mcap FILE``: the view's messages as a ROS 2 recording in one MCAP file, written with rosbags'
rosbag2 writer (storage ``mcap``, bag format 9): ``ros2msg`` schemas (the message definitions),
``cdr`` messages, each topic's offered QoS (the map transient local) and the rosbag2 metadata inside
the file, so ``ros2 bag info/play FILE``, Foxglove, Rerun and rosbags itself open the single file.

rosbags writes a bag *directory*; the recorder writes it beside FILE (``.FILE.bag/``), then moves its
``.mcap`` to FILE and removes the directory.  Log times are the run's clock (the header stamps).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from misc_world.ros2 import rmw
from misc_world.ros2.msgs import Ros
from misc_world.ros2.view import Out, Topics


def _qos(q: rmw.Qos):
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    inf = QosTime(sec=9223372036, nsec=854775807)
    return Qos(history=QosHistory(q.history), depth=q.depth, reliability=QosReliability(q.reliability),
               durability=QosDurability(q.durability), deadline=inf, lifespan=inf,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=inf,
               avoid_ros_namespace_conventions=False)


class McapRecorder:
    def __init__(self, path: str | os.PathLike, ros: Ros, topics: Topics) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.path = Path(path)
        if self.path.is_dir():
            raise ValueError(f"--mcap {path}: is a directory")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.ros = ros
        self.topics = topics
        self._dir = self.path.parent / f".{self.path.name}.bag"
        if self._dir.exists():
            shutil.rmtree(self._dir)
        self._writer = Writer(self._dir, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._conns: dict[str, object] = {}
        self.count = 0
        self.closed = False

    def write(self, out: Out) -> None:
        conn = self._conns.get(out.topic)
        if conn is None:
            conn = self._conns[out.topic] = self._writer.add_connection(
                out.topic, out.ros_type, typestore=self.ros.store,
                offered_qos_profiles=[_qos(self.topics.qos(out.topic))])
        self._writer.write(conn, out.stamp_ns, out.data)
        self.count += 1

    def close(self) -> Path:
        """Finish the file (index, summary) and move it to ``path``."""
        if self.closed:
            return self.path
        self.closed = True
        self._writer.close()
        mcaps = sorted(self._dir.glob("*.mcap"))
        if len(mcaps) != 1:
            raise RuntimeError(f"rosbags wrote {len(mcaps)} mcap files in {self._dir}")
        os.replace(mcaps[0], self.path)
        shutil.rmtree(self._dir, ignore_errors=True)
        return self.path
