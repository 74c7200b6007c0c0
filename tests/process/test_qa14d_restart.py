"""QA 14d: a new user of the distributed deployment, by hand, with kills mid-run.  Real processes over real
Zenoh on 127.0.0.1; kills are SIGKILL; every process is stopped by its pid (``procs``)."""

from __future__ import annotations

import os
import re
import signal
import sys

import numpy as np
from conftest import free_port, module_cmd, wait_until

from misc_mapstore.protocol.keys import Keys
from misc_mapstore.replica import MapClient
from misc_mapstore.zenoh_cfg import open_session


def test_a_map_client_started_again_for_a_writer_takes_in_what_its_predecessor_wrote(procs):
    # an agent started again for its robot (systemd's Restart=on-failure after a crash, deploy/README) is a
    # new MapClient of the same writer: before, its sync took in every other writer's deltas but skipped
    # its own id's, so the cells the crashed process had written (covered, obstacles, planned) stayed
    # UNKNOWN in the new replica, whose version vector lacked the writer for good
    ep = f"tcp/127.0.0.1:{free_port()}"
    store = procs.start("store", module_cmd("misc_world.launch.mapstore", "--listen", ep, "--run", "r",
                                            "--map", "paper"))
    procs.wait_line(store, "ready", timeout=30)
    keys = Keys("r")
    with open_session("client", connect=[ep]) as s:
        old = MapClient(s, keys, 35, 45, writer="2", ordered=True, subscribe=False)
        try:
            assert old.sync()
            old.publish([(5, 5, 3), (5, 6, 2)], put=True)
            old.publish([(6, 5, 1)], put=True)
            wait_until(lambda: old.sync() and not old.unacknowledged(), 10, what="the store to hold both deltas")
        finally:
            old.close()
    with open_session("client", connect=[ep]) as s:
        new = MapClient(s, keys, 35, 45, writer="2", ordered=True, subscribe=False)
        try:
            assert new.sync()
            a = new.grid.array
            assert (a[5, 5], a[5, 6], a[6, 5]) == (3, 2, 1), (a[5, 5], a[5, 6], a[6, 5])
            assert new.versions.get("2") == 2 and new.seq == 2, (new.versions, new.seq)
            new.publish([(7, 7, 3)])  # numbered after its predecessor's, and contiguous with them
            assert new.versions.get("2") == 3 and new.grid.array[7, 7] == 3, new.versions
        finally:
            new.close()


def test_an_agent_restarted_after_a_sigkill_plans_on_the_cells_its_robot_wrote_before(system, procs, tmp_path):
    # README / deploy/README: "A robot host crashes or reboots ... the new process fetches the map from the
    # store and takes over its body where it stopped".  It fetched the others' cells only: its robot's own
    # (every cell it had covered, planned or found blocked) were UNKNOWN to it, so it planned to explore them
    # again (found in a netns mTLS run: the restarted robot drove on 126 ticks after the others had finished)
    hall = tmp_path / "hall.txt"
    hall.write_text("\n".join(["#" * 42] + ["#" + "." * 40 + "#"] * 30 + ["#" * 42]) + "\n")
    s = system(str(hall), robots=3, world_args=("--rejoin-grace", "30"))
    s.start_all()
    s.wait_tick(25)
    os.kill(s.agents["2"].pid, signal.SIGKILL)
    s.agents["2"].wait(timeout=10)
    wait_until(lambda: s.last_tick is not None and "2" in s.last_tick.failed, 10, interval=0.01,
               what="the world to take the killed robot for lost")
    known_before = int(np.count_nonzero(s.snapshot()))  # the store only grows from here
    again = procs.start("agent-2b", module_cmd("misc_agent.agent", "--connect", s.ep, "--run", s.run,
                                               "--robot", "2"))
    m = procs.wait_line(again, r"robot 2: first plan at tick \d+, known cells (\d+)", timeout=60)
    assert int(m.group(1)) >= known_before, (m.group(0), known_before)
    rep = s.wait_report(120)
    assert rep["complete"], rep["uncovered"]
    assert again.wait(timeout=30) == 0, procs.log("agent-2b")[-2000:]
    assert re.search(r"rejoin", str(rep["events"])), rep["events"]


def test_misc_ros2_records_on_through_a_store_restart_and_ends_with_the_report(system, procs, tmp_path):
    # a ROS user recording a run (misc-ros2 --mcap, or misc-sim --mcap) whose store, the run's router, is
    # SIGKILLed and started again on its data directory (misc-sim does it by itself): the router's restart
    # takes the world's liveliness token with it; misc-ros2 took that for the end of the run and ended
    # (status 1, "run over" at the restart), its recording cut there while the run went on to complete
    from rosbags.rosbag2 import Reader

    hall = tmp_path / "hall.txt"
    hall.write_text("\n".join(["#" * 42] + ["#" + "." * 40 + "#"] * 30 + ["#" * 42]) + "\n")
    s = system(str(hall), robots=2, data_dir=tmp_path / "data")
    s.start_store()
    s.connect()
    mcap = tmp_path / "run.mcap"
    ros2 = procs.start("ros2", module_cmd("misc_world.ros2.node", "--connect", s.ep, "--run", s.run, "--map",
                                          str(hall), "--mcap", str(mcap), "--no-topics", "--linger", "0.5",
                                          "--timeout", "150"))
    wait_until(lambda: s.alive(f"misc/{s.run}/ros2"), 30, what="misc-ros2's ready token")
    s.start_world()
    for rid in ("1", "2"):
        s.start_agent(rid)
    s.wait_tick(30)
    os.kill(s.store.pid, signal.SIGKILL)
    s.store.wait(timeout=10)
    s.start_store()
    rep = s.wait_report(120)
    assert rep["complete"], rep["uncovered"]
    assert ros2.wait(timeout=60) == 0, procs.log("ros2")[-2000:]
    with Reader(mcap) as r:
        maps = [c for c in r.connections if c.topic == "/misc/map"]
        assert maps and maps[0].msgcount > 0
        poses = sum(c.msgcount for c in r.connections if c.topic.endswith("/pose"))
    assert poses >= rep["total_moves"], (poses, rep["total_moves"])  # every move, after the restart too


def test_misc_ros2_whose_world_is_killed_says_it_ends_without_the_report(system, procs, tmp_path):
    # the world SIGKILLed mid-run: misc-ros2 ended with status 1 saying only "recorded N messages" and "run
    # over: ...", as after a complete run; now one line says that no report came and why it ends
    hall = tmp_path / "hall.txt"
    hall.write_text("\n".join(["#" * 42] + ["#" + "." * 40 + "#"] * 30 + ["#" * 42]) + "\n")
    s = system(str(hall), robots=2, world_args=("--clock", "realtime", "--rtf", "20"))
    s.start_store()
    s.connect()
    ros2 = procs.start("ros2", module_cmd("misc_world.ros2.node", "--connect", s.ep, "--run", s.run, "--map",
                                          str(hall), "--mcap", str(tmp_path / "run.mcap"), "--no-topics",
                                          "--linger", "0.5", "--timeout", "100"))
    wait_until(lambda: s.alive(f"misc/{s.run}/ros2"), 30, what="misc-ros2's ready token")
    s.start_world()
    for rid in ("1", "2"):
        s.start_agent(rid)
    s.wait_tick(20)
    os.kill(s.world.pid, signal.SIGKILL)
    assert ros2.wait(timeout=60) == 1, procs.log("ros2")[-2000:]
    assert "the world's liveliness token has been gone for 10 s and no report came" in procs.log("ros2")


def test_misc_ctl_add_with_an_identity_config_and_no_no_agent_is_refused_before_anything(procs, tmp_path):
    # deploy/README: misc-ctl runs with the ctl identity (--zenoh-config ctl.json5); 'add 4' without --no-agent
    # started a local misc-agent with that same config, so as 'ctl', whom the access control lets write
    # nothing: its token and body request were dropped, it gave up after --spawn-timeout (status 3) and the
    # reservation ended as add-never-joined.  Now refused at once (status 2), naming the identity
    import subprocess

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    certs = tmp_path / "certs"
    subprocess.run(["bash", f"{root}/deploy/make-certs.sh", "-o", str(certs), "1"], check=True,
                   capture_output=True, timeout=60)
    render = [sys.executable, f"{root}/deploy/render-config.py"]
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    configs = {"mtls": ["robot-mtls", f"ROUTER=tls/127.0.0.1:{port}", "IDENTITY=ctl", f"CERT_DIR={certs}"],
               "userpass": ["robot-userpass", f"ROUTER={ep}", "USER_NAME=ctl", "PASSWORD=x"],
               "plain": ["robot", f"ROUTER={ep}", "ROBOT=1", "CONNECT_TIMEOUT_MS=500"]}
    for name, args in configs.items():
        subprocess.run([*render, *args, "-o", str(tmp_path / f"{name}.json5")], check=True, capture_output=True,
                       timeout=60)
    for name in ("mtls", "userpass"):
        ctl = procs.start(f"ctl-{name}", module_cmd("misc_world.launch.ctl", "--zenoh-config",
                                                    str(tmp_path / f"{name}.json5"), "--timeout", "1", "add", "4"))
        assert ctl.wait(timeout=30) == 2, procs.log(f"ctl-{name}")
        out = procs.log(f"ctl-{name}")
        assert "give --no-agent" in out and ("ctl.pem" in out or "'ctl'" in out), out
    # a config that names nobody (plain TCP) is not refused: misc-ctl goes on (no router here: status 3)
    ctl = procs.start("ctl-plain", module_cmd("misc_world.launch.ctl", "--zenoh-config", str(tmp_path / "plain.json5"),
                                              "--timeout", "1", "add", "4", "--agent-log", str(tmp_path / "a4.log")))
    assert ctl.wait(timeout=30) == 3, procs.log("ctl-plain")
