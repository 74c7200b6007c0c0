"""The ROS 2 view (misc_world.ros2): rmw_zenoh keys, attachments and liveliness tokens by the design
document of ros2/rmw_zenoh (docs/design.md), CDR and RIHS01 with rosbags, MCAP recordings read back
with rosbags.  No ROS 2 installation here: the wire format is checked against the design document's
own examples and grammar, and the payloads against rosbags."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from conftest import module_cmd, port_open, wait_until
from zenoh.ext import Int64, z_deserialize

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.keys import Keys
from misc_mapstore.protocol.lattice import COVERED, OBSTACLE, PLANNED, UNKNOWN
from misc_mapstore.protocol.messages import SyncReply, SyncRequest
from misc_mapstore.zenoh_cfg import session_config
from misc_world.floorplan import load
from misc_world.ros2 import msgs, rmw
from misc_world.ros2.msgs import Geometry, Ros
from misc_world.ros2.view import RunView, Topics

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"  # design.md
DESIGN_TOKENS = [  # the design document's examples, verbatim
    "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener",
    "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/"
    f"{STRING_HASH}/::,10:,:,:,,",
    "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
    f"{STRING_HASH}/::,7:,:,:,,",
    "@ros2_lv/2/f9980ee0495eaafb3e38f0d19e2eae12/0/10/SS/%/%/add_two_ints_server/%add_two_ints/"
    "example_interfaces::srv::dds_::AddTwoInts_/"
    "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a/::,10:,:,:,,",
]
DDS_TO_ROS = {rmw.dds_type_name(t): t for t in msgs.TYPES}


# ------------------------------------------------------------------------------------ pure parts


def test_data_keys_are_the_design_documents_examples():
    ros = Ros("jazzy")
    h = ros.store.hash_rihs01("std_msgs/msg/String")
    assert h == STRING_HASH
    assert rmw.data_key(0, "/chatter", "std_msgs/msg/String", h) == \
        f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert rmw.data_key(0, "/robot1/chatter", "std_msgs/msg/String", h) == \
        f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert rmw.dds_type_name("example_interfaces/srv/AddTwoInts") == "example_interfaces::srv::dds_::AddTwoInts_"


def test_type_hashes_per_distro():
    jazzy, humble = Ros("jazzy"), Ros("humble")
    for t in msgs.TYPES:
        assert jazzy.key_hash(t) == jazzy.store.hash_rihs01(t)
        assert jazzy.key_hash(t).startswith("RIHS01_") and len(jazzy.key_hash(t)) == 7 + 64
        assert humble.key_hash(t) == "TypeHashNotSupported"
    with pytest.raises(ValueError):
        Ros("iron")


def test_design_document_tokens_parse():
    toks = [rmw.parse_token(k) for k in DESIGN_TOKENS]
    assert [t.kind for t in toks] == ["NN", "MS", "MP", "SS"]
    assert toks[0].domain == 2 and toks[0].node == "listener" and toks[0].namespace == "%"
    assert toks[1].topic_name == "/chatter" and toks[1].qos == rmw.Qos(depth=10)
    assert toks[2].qos == rmw.Qos(depth=7) and toks[2].qos.keyexpr() == "::,7:,:,:,,"
    for bad in ("@ros2_lv/0/zz/0/0/NN/%/%/n", "@ros2_lv/0/ab/0/1/NN/%/%/n", "@ros2/0/ab/0/0/NN/%/%/n",
                "@ros2_lv/0/ab/0/1/MP/%/%/n/%t/std_msgs::msg::dds_::String_/RIHS01_00/::,:,:,:,,",
                "@ros2_lv/0/ab/0/1/MP/%/%/n/%t/std_msgs::msg::dds_::String_/TypeHashNotSupported/::"):
        with pytest.raises(ValueError):
            rmw.parse_token(bad)


def test_own_tokens_follow_the_grammar():
    ros = Ros("jazzy")
    topics = Topics("/misc")
    qos = topics.qos(topics.map)
    assert qos.keyexpr() == ":1:,1:,:,:,,"  # transient local, depth 1
    key = rmw.entity_token(0, "ab12", 0, 3, "MP", "/misc", "misc_ros2", topics.map, msgs.MAP,
                           ros.key_hash(msgs.MAP), qos)
    t = rmw.parse_token(key)
    assert (t.kind, t.namespace, t.node, t.topic, t.topic_name) == ("MP", "%misc", "misc_ros2", "%misc%map", "/misc/map")
    assert t.dds_type == "nav_msgs::msg::dds_::OccupancyGrid_" and t.type_hash == ros.key_hash(msgs.MAP)
    assert t.qos.transient_local and t.qos.depth == 1
    node = rmw.parse_token(rmw.node_token(5, "ab12", 0, "/", "misc_ros2"))
    assert (node.domain, node.namespace, node.kind) == (5, "%", "NN")
    assert rmw.parse_qos(rmw.Qos(reliability=rmw.BEST_EFFORT, history=rmw.KEEP_ALL).keyexpr()) == \
        rmw.Qos(reliability=rmw.BEST_EFFORT, history=rmw.KEEP_ALL)


def test_names():
    assert Topics("/misc").pose("1") == "/misc/robot_1/pose"
    assert Topics("/").map == "/map"
    assert Topics("/a/b/").path("r-2.x") == "/a/b/robot_r_2_x/path"
    for bad in ("misc", "/1misc", "/a//b", "/a__b", "/a-b"):
        with pytest.raises(rmw.RosNameError):
            rmw.check_namespace(bad)


def test_attachment_is_zenoh_ext_serialisation_of_int64_int64_gid():
    gid = rmw.gid_for("@ros2_lv/0/ab/0/1/MP/%/%/n/%t/std_msgs::msg::dds_::String_/TypeHashNotSupported/::,:,:,:,,")
    assert len(gid) == 16
    data = rmw.attachment(7, 1_700_000_000_123_456_789, gid)
    assert len(data) == 33 and data[16] == 16
    assert rmw.parse_attachment(data) == (7, 1_700_000_000_123_456_789, gid)
    seq, ts, g = z_deserialize(tuple[Int64, Int64, bytes], zenoh.ZBytes(data))
    assert (int(seq), int(ts), bytes(g)) == (7, 1_700_000_000_123_456_789, gid)
    with pytest.raises(ValueError):
        rmw.parse_attachment(data[:-1])


def test_occupancy_values_and_frame():
    grid = np.array([[UNKNOWN, PLANNED], [COVERED, OBSTACLE], [COVERED, COVERED]], dtype=np.uint8)
    data = msgs.occupancy(grid)
    # bottom row of the plan first
    assert data.tolist() == [0, 0, 0, 100, -1, 20]
    geo = Geometry(3, 2, 0.2)
    assert geo.xy((2, 0)) == pytest.approx((0.1, 0.1))
    assert geo.xy((0, 1)) == pytest.approx((0.3, 0.5))
    assert msgs.yaw_of(0) == pytest.approx(math.pi / 2) and msgs.yaw_of(1) == 0.0
    ros = Ros("jazzy")
    m = ros.deserialize(ros.serialize(ros.occupancy_grid(1_500_000_000, geo, grid), msgs.MAP), msgs.MAP)
    assert (m.info.width, m.info.height, m.header.frame_id) == (2, 3, "map")
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (1, 500_000_000)
    assert m.data.tolist() == data.tolist()


def test_view_is_throttled_and_finishes_with_the_report():
    from misc_world.core.world import TICK_SECONDS
    from misc_world.ros2 import view as view_mod

    assert view_mod.TICK_SECONDS == TICK_SECONDS
    ros, geo, topics = Ros("jazzy"), Geometry(4, 4, 0.2), Topics("/misc")
    view = RunView(ros, geo, topics, rate=10.0, map_rate=2.0, clock=lambda: 0.0)  # frames cost nothing
    grid = np.zeros((4, 4), dtype=np.uint8)
    view.observe("1", 0, (3, 0), 0)
    first = view.frame(0.0, grid, 1)
    assert {o.topic for o in first} == {"/misc/robot_1/pose", "/misc/robot_1/path", "/misc/map"}
    view.observe("1", 1, (2, 0), 0)
    view.observe("1", 1, (2, 0), 0)  # a re-sent observation changes nothing
    assert view.frame(0.05, grid, 1) == []  # within the pose period
    assert [o.topic for o in view.frame(0.11, grid, 1)] == ["/misc/robot_1/pose"]  # map: same version, period
    view.observe("1", 2, (3, 0), 3)  # back: a repeated move
    view.progress(2, 3, 12, 2)
    outs = view.frame(0.6, grid, 2)
    assert {o.topic for o in outs} == {"/misc/coverage", "/misc/map", "/misc/robot_1/path", "/misc/robot_1/pose"}
    cov = ros.deserialize(next(o.data for o in outs if o.topic == "/misc/coverage"), msgs.COVERAGE)
    assert cov.data.tolist() == pytest.approx([0.25, 0.5])
    report = {"ticks": 9, "coverable_cells": 12, "covered_cells": 12, "repetition_rate": 0.25,
              "robots": {"1": {"path": [[3, 0], [2, 0], [1, 0]]}}}
    fin = view.finish(grid, report)
    path = ros.deserialize(next(o.data for o in fin if o.topic == "/misc/robot_1/path"), msgs.PATH)
    assert _xy(path) == pytest.approx(_flat(geo, [(3, 0), (2, 0), (1, 0)]))
    assert all(o.stamp_ns == 9 * 500_000_000 for o in fin)


def test_map_and_path_frames_keep_to_their_time_budget():
    ticks = iter(np.arange(0.0, 100.0, 0.1))  # every clock read 0.1 s later: a frame "costs" 0.1 s
    view = RunView(Ros("jazzy"), Geometry(4, 4, 0.2), Topics("/misc"), map_rate=2.0, budget=0.05,
                   clock=lambda: float(next(ticks)))
    grid = np.zeros((4, 4), dtype=np.uint8)
    view.observe("1", 0, (3, 0), 0)
    assert any(o.ros_type == msgs.MAP for o in view.frame(0.0, grid, 1))
    view.observe("1", 1, (2, 0), 0)
    assert not any(o.ros_type in (msgs.MAP, msgs.PATH) for o in view.frame(1.0, grid, 2))  # 0.1 / 0.05 = 2 s
    assert any(o.ros_type == msgs.MAP for o in view.frame(2.0, grid, 2))


def test_humble_keys_and_domain_on_a_real_session():
    """--ros-distro humble --ros-domain 3: keys and tokens carry the placeholder hash and the domain."""
    from misc_world.ros2.publish import RmwZenohPublisher

    session = zenoh.open(session_config("peer"))  # no endpoints: this session's own subscribers only
    got: list[tuple[str, bytes]] = []
    sub = session.declare_subscriber("3/**", lambda s: got.append((str(s.key_expr), s.attachment.to_bytes())))
    ros = Ros("humble")
    pub = RmwZenohPublisher(session, ros, Topics("/misc"), domain=3)
    try:
        for seq in (1, 2):
            pub.write("/misc/robot_7/pose", msgs.POSE, ros.serialize(ros.pose_stamped(seq, 0.0, 0.0, 0.0), msgs.POSE))
        wait_until(lambda: len(got) == 2, 10, what="two local samples")
        keys = {k for k, _ in got}
        assert keys == {"3/misc/robot_7/pose/geometry_msgs::msg::dds_::PoseStamped_/TypeHashNotSupported"}
        assert [rmw.parse_attachment(a)[0] for _, a in got] == [1, 2]
        toks = [rmw.parse_token(str(r.ok.key_expr)) for r in session.liveliness().get("@ros2_lv/3/**", timeout=2.0)
                if r.ok is not None]
        assert sorted(t.kind for t in toks) == ["MP", "NN"]
        mp = next(t for t in toks if t.kind == "MP")
        assert (mp.domain, mp.type_hash, mp.topic_name) == (3, "TypeHashNotSupported", "/misc/robot_7/pose")
    finally:
        pub.close()
        sub.undeclare()
        session.close()


def test_launch_failure_reasons(tmp_path):
    import argparse

    from misc_world.ros2.launch import child_cmd, failure

    done = tmp_path / "done.mcap"
    done.write_bytes(b"")
    ns = argparse.Namespace(mcap=str(done), ros2=False, map="paper", robot_diameter=None, ros_domain=4,
                            ros_namespace="/x", ros_distro="humble", ros_rate=None, ros_map_rate=None, ros_scale=None)
    assert failure(0, ns) is None
    assert "did not end" in failure(None, ns) and "exited 3" in failure(3, ns)
    assert "wrote no" in failure(0, argparse.Namespace(mcap=str(tmp_path / "missing.mcap")))
    cmd = child_cmd(ns, ["tcp/127.0.0.1:1"], "R")
    assert cmd[cmd.index("--ros-domain") + 1] == "4" and cmd[cmd.index("--ros-distro") + 1] == "humble"
    assert "--no-topics" in cmd and cmd[cmd.index("--mcap") + 1] == str(done)


def _xy(path) -> list[float]:
    return [v for p in path.poses for v in (p.pose.position.x, p.pose.position.y)]


def _flat(geo: Geometry, cells) -> list[float]:
    return [v for c in cells for v in geo.xy(c)]


def test_bad_options_are_one_line_and_status_2(tmp_path, capsys):
    from misc_world.launch import sim
    from misc_world.node import cli
    from misc_world.ros2 import node

    ep = ["--connect", "tcp/127.0.0.1:1"]
    cases = [
        (node.main, [*ep, "--map", "gates", "--ros-namespace", "misc"], "namespace"),
        (node.main, [*ep, "--map", "gates", "--ros-domain", "300"], "domain"),
        (node.main, [*ep, "--map", "gates", "--ros-distro", "iron"], "ros-distro"),
        (node.main, [*ep, "--map", "nosuchmap"], "nosuchmap"),
        (node.main, [*ep, "--map", "gates", "--no-topics"], "--mcap"),
        (sim.main, ["--engine", "grid", "--map", "gates", "--robots", "1", "--mcap", str(tmp_path / "x.mcap")],
         "--engine grid"),
        (cli.main, ["run", "--map", "gates", "--listen", "tcp/127.0.0.1:0", "--mcap", str(tmp_path / "x.mcap")],
         "--connect"),
    ]
    for main, argv, word in cases:
        try:
            rc = main(argv)
        except SystemExit as e:  # argparse
            rc = e.code
        err = capsys.readouterr().err
        assert rc == 2, (argv, err)
        assert word in err.strip().splitlines()[-1], (argv, err)  # argparse's usage lines, then one error line


# ------------------------------------------------------------------------------------ a real run


class Collector:
    """A plain Zenoh subscriber on ``<domain>/misc/**`` and on the graph tokens ``@ros2_lv/<domain>/**``."""

    def __init__(self, session: zenoh.Session, domain: int = 0) -> None:
        self.lock = threading.Lock()
        self.samples: dict[str, list[tuple[bytes, bytes | None]]] = {}
        self.tokens: dict[str, bool] = {}

        def on_data(s):
            att = s.attachment.to_bytes() if s.attachment is not None else None
            with self.lock:
                self.samples.setdefault(str(s.key_expr), []).append((s.payload.to_bytes(), att))

        def on_token(s):
            with self.lock:
                self.tokens[str(s.key_expr)] = s.kind == zenoh.SampleKind.PUT

        self._subs = [session.declare_subscriber(f"{domain}/misc/**", on_data),
                      session.liveliness().declare_subscriber(f"@ros2_lv/{domain}/**", on_token, history=True)]

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def _store_grid(session, keys: Keys, rows: int, cols: int) -> np.ndarray:
    req = wire.encode(SyncRequest(versions={}, want_snapshot=True))
    for r in session.get(keys.sync, payload=req, timeout=3.0):
        if r.ok is not None:
            rep = wire.decode(r.ok.payload.to_bytes(), SyncReply, rows=rows, cols=cols)
            if rep.snapshot is not None:
                return rep.snapshot.array().copy()
    raise AssertionError("no snapshot from the store")


def _read_mcap(path: Path):
    from rosbags.rosbag2 import Reader

    ros = Ros("jazzy")
    with Reader(path) as r:
        conns = {c.topic: c for c in r.connections}
        msgs_by_topic: dict[str, list] = {}
        for c, t, data in r.messages():
            msgs_by_topic.setdefault(c.topic, []).append((t, ros.deserialize(data, c.msgtype)))
    return conns, msgs_by_topic


def _grid_of(m) -> np.ndarray:
    return np.asarray(m.data, dtype=np.int8).reshape(m.info.height, m.info.width)


def test_run_on_rmw_zenoh_keys_and_in_the_worlds_mcap(procs, tmp_path, port):
    """Store, misc-ros2 (topics), misc-world --mcap (its own recorder child), 2 agents; a plain Zenoh
    subscriber sees the topics; a late transient-local subscriber gets the map; the MCAP reads back."""
    ep = f"tcp/127.0.0.1:{port}"
    run, map_spec = "ros2test", "gates"
    keys = Keys(run)
    plan = load(map_spec)
    mcap = tmp_path / "world.mcap"
    report_path = tmp_path / "report.json"
    procs.start("store", module_cmd("misc_world.launch.mapstore", "--listen", ep, "--run", run, "--map", map_spec))
    wait_until(lambda: port_open(port) and "misc-mapstore: ready" in procs.log("store"), 20,
               what="the store's router and queryables")
    session = zenoh.open(session_config("client", connect=[ep]))
    col = Collector(session)
    try:
        ros2 = procs.start("ros2", module_cmd("misc_world.ros2.node", "--connect", ep, "--run", run, "--map", map_spec,
                                              "--linger", "8", "--timeout", "200"))

        def ready():
            return any(r.ok is not None for r in session.liveliness().get(f"misc/{run}/ros2", timeout=1.0))

        wait_until(ready, 30, what="misc-ros2's ready token")
        world = procs.start("world", module_cmd("misc_world.node.cli", "run", "--map", map_spec, "--connect", ep,
                                                "--run", run, "--robots", "2", "--engine", "grid",
                                                "--report", str(report_path), "--mcap", str(mcap)))
        wait_until(lambda: any(r.ok is not None for r in session.liveliness().get(keys.world_token, timeout=1.0)),
                   30, what="the world")
        for rid in ("1", "2"):
            procs.start(f"agent-{rid}", module_cmd("misc_agent.agent", "--connect", ep, "--run", run, "--robot", rid))
        reports: list[bytes] = []
        rsub = session.declare_subscriber(keys.report, lambda s: reports.append(s.payload.to_bytes()))
        wait_until(lambda: reports or world.poll() is not None, 180, what="the report")
        rsub.undeclare()
        # the final map (the store's) reaches the plain subscriber; misc-ros2 lingers, and a
        # transient-local subscriber that joins after that gets it from the publisher's cache
        ros = Ros("jazzy")
        store_grid = _store_grid(session, keys, plan.rows, plan.cols)
        expected = msgs.occupancy(store_grid).reshape(plan.rows, plan.cols)  # bottom row first, as the messages
        map_key = next(k for k in col.samples if "/misc/map/" in k)

        def final_map_seen():
            with col.lock:
                last = col.samples[map_key][-1][0]
            return (_grid_of(ros.deserialize(last, msgs.MAP)) == expected).all()

        wait_until(final_map_seen, 20, what="the final map on the plain subscriber")
        late: list[bytes] = []
        adv = zenoh.ext.declare_advanced_subscriber(
            session, map_key, lambda s: late.append(s.payload.to_bytes()),
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True))
        wait_until(lambda: late, 10, what="the cached map for a late joiner")
        adv.undeclare()
        assert world.wait(timeout=120) == 0, procs.log("world")[-3000:]
        report = json.loads(report_path.read_text())
        assert report["complete"]
        assert ros2.wait(timeout=60) == 0, procs.log("ros2")[-3000:]
        wait_until(lambda: col.tokens and not any(col.tokens.values()), 10, what="the tokens to go")
    finally:
        col.close()
        session.close()

    # -- data keys: <domain>/<topic>/<DDS type>/<RIHS01>, payloads rosbags can read as that type
    topics_seen = {}
    for key, samples in col.samples.items():
        parts = key.split("/")
        assert parts[0] == "0" and parts[1] == "misc"
        dds, hash_ = parts[-2], parts[-1]
        ros_type = DDS_TO_ROS[dds]
        assert hash_ == ros.store.hash_rihs01(ros_type)
        topic = "/" + "/".join(parts[1:-2])
        topics_seen[topic] = ros_type
        seqs, gids = [], set()
        for payload, att in samples:
            ros.deserialize(payload, ros_type)
            seq, ts, gid = rmw.parse_attachment(att)
            seqs.append(seq)
            gids.add(gid)
            assert abs(ts - time.time_ns()) < 3600 * 10**9
        assert seqs[0] == 1 and all(b > a for a, b in zip(seqs, seqs[1:], strict=False)), (key, seqs[:20])
        assert len(gids) == 1
    assert set(topics_seen) >= {"/misc/map", "/misc/coverage", "/misc/robot_1/pose", "/misc/robot_2/pose",
                                "/misc/robot_1/path", "/misc/robot_2/path"}
    last_map = ros.deserialize(col.samples[map_key][-1][0], msgs.MAP)
    assert (_grid_of(last_map) == expected).all()
    assert all((_grid_of(ros.deserialize(m, msgs.MAP)) == expected).all() for m in late)  # only the cached one
    # -- liveliness tokens: one node, one publisher per topic, by the documented grammar
    toks = [rmw.parse_token(k) for k in col.tokens]
    nodes = [t for t in toks if t.kind == "NN"]
    pubs = {t.topic_name: t for t in toks if t.kind == "MP"}
    assert len(nodes) == 1 and nodes[0].node == "misc_ros2" and nodes[0].namespace == "%misc"
    assert set(pubs) == set(topics_seen)
    for name, t in pubs.items():
        assert t.dds_type == rmw.dds_type_name(topics_seen[name]) and t.type_hash == ros.key_hash(topics_seen[name])
        assert t.zid == nodes[0].zid and t.node == "misc_ros2"
        assert t.qos.transient_local == (name == "/misc/map")
    assert len({t.entity_id for t in pubs.values()}) == len(pubs)
    # -- the world's MCAP: every topic, counts, the final map equal to the store's, paths the report's
    conns, by_topic = _read_mcap(mcap)
    assert set(conns) == set(topics_seen)
    for topic, c in conns.items():
        assert c.msgtype == topics_seen[topic] and c.msgcount == len(by_topic[topic]) > 0
    assert (_grid_of(by_topic["/misc/map"][-1][1]) == expected).all()
    geo = Geometry(plan.rows, plan.cols, plan.cell_size * 0.01)
    for rid, info in report["robots"].items():
        path = by_topic[f"/misc/robot_{rid}/path"][-1][1]
        assert _xy(path) == pytest.approx(_flat(geo, info["path"]))
        # a pose for every tick the robot moved or turned (the recording's poses are not throttled)
        assert len(by_topic[f"/misc/robot_{rid}/pose"]) >= info["moves"]
    times = [t for t, _ in by_topic["/misc/robot_1/pose"]]
    assert times == sorted(times)


def test_sim_ros2_and_mcap(procs, tmp_path):
    """misc-sim --ros2 --mcap FILE: the recording reads back; its final map is the report's (every
    cell on a path covered, nothing else), its grid the report's grid."""
    mcap = tmp_path / "sim.mcap"
    report_path = tmp_path / "sim.json"
    p = procs.start("sim", module_cmd("misc_world.launch.sim", "--map", "tee1", "--robots", "2", "--world-engine", "grid",
                                      "--ros2", "--mcap", str(mcap), "--ros-namespace", "/cov",
                                      "--report", str(report_path), "--log-dir", str(tmp_path / "logs"),
                                      "--quiet", "--timeout", "150"))
    assert p.wait(timeout=180) == 0, procs.log("sim")[-3000:]
    report = json.loads(report_path.read_text())
    conns, by_topic = _read_mcap(mcap)
    robots = sorted(report["robots"])
    assert set(conns) == {"/cov/map", "/cov/coverage", *(f"/cov/robot_{r}/{leaf}" for r in robots
                                                          for leaf in ("pose", "path"))}
    final = by_topic["/cov/map"][-1][1]
    assert (final.info.height, final.info.width) == (report["grid"]["rows"], report["grid"]["cols"])
    assert final.info.resolution == pytest.approx(report["grid"]["cell_size"] * 0.01)
    g = _grid_of(final)[::-1]
    on_paths = {tuple(c) for info in report["robots"].values() for c in info["path"]}
    assert {tuple(map(int, c)) for c in np.argwhere(g == 0)} == on_paths
    assert int((g == 0).sum()) >= report["covered_cells"]
    cov = by_topic["/cov/coverage"][-1][1]
    assert cov.data.tolist() == pytest.approx([report["covered_cells"] / report["coverable_cells"],
                                               report["repetition_rate"]])
    assert conns["/cov/map"].ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"
    # Rerun reads the recording too (its MCAP importer, ROS 2 message support)
    rerun = str(Path(sys.executable).parent / "rerun")
    rrd = tmp_path / "sim.rrd"
    for argv in (["mcap", "check", str(mcap)], ["mcap", "convert", str(mcap), "-o", str(rrd)]):
        p = subprocess.run([rerun, *argv], capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, (argv, p.stdout[-2000:], p.stderr[-2000:])
    printed = subprocess.run([rerun, "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=120)
    assert printed.returncode == 0 and "cov/map" in printed.stdout + printed.stderr


def test_view_takes_the_worlds_progress_as_the_world_puts_it():
    """The world puts misc-progress/1 as JSON (docs/protocol.md); misc-ros2 must read it so that
    /misc/coverage follows the run, not only the final report (it was decoded as msgpack and every
    progress counted rejected: no coverage until the end).  Real session, the world's own encoder."""
    from misc_mapstore.protocol import jsonview
    from misc_mapstore.protocol.messages import Progress
    from misc_world.node.node import ENC_JSON
    from misc_world.ros2.node import Ros2Node, geometry_of

    plan = load("tee1")
    session = zenoh.open(session_config("peer"))  # no endpoints: this session's own subscribers only
    node = Ros2Node(session, "viewprog", plan, ros=Ros("jazzy"), geo=geometry_of(plan, None),
                    topics=Topics("/misc"), publish=False, mcap=None, rate=10.0, map_rate=2.0, domain=0)
    try:
        msg = Progress(7, 3.5, 10, 40, ("1",), (), 9, False)
        session.put(Keys("viewprog").progress, jsonview.encode_json(msg), encoding=ENC_JSON)

        def taken():
            node.drain()
            return node.view.coverage is not None or node.rejected

        wait_until(taken, 10, what="the progress sample")
        assert node.rejected == 0
        assert node.view.coverage == pytest.approx((0.25, 0.0))
        outs = node.view.frame(0.0)
        assert [o.topic for o in outs if o.topic == "/misc/coverage"] == ["/misc/coverage"]
    finally:
        node.close()
        session.close()
