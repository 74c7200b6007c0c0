"""QA round 7 of the real, distributed mode: the parts started by hand in separate shells as a user deploying
on several machines would (here all on 127.0.0.1), with the faults and odd orders earlier rounds did not try.
Real processes over real Zenoh; every process is stopped by its pid (``procs``)."""

from __future__ import annotations

import os
import signal
import time

from conftest import module_cmd, wait_until

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.messages import SyncReply, SyncRequest


def test_an_agent_restarted_within_the_grace_takes_its_body_back_without_a_false_failure(system, procs, tmp_path):
    # a crashed agent started again by hand (or by systemd's Restart=on-failure) while the world keeps its
    # body (--rejoin-grace): the new process subscribes to the clock before it asks for the body, so the Ticks
    # published while its robot was lost (naming it failed) reach it just after its body: before, it took the
    # first for a new failure, logged "the world failed this robot at tick N; re-syncing and asking to rejoin"
    # and asked for the body a second time, a false warning at every such restart
    # lockstep: the clock runs on without the lost robot, many Ticks a second (realtime: one per 50 ms at
    # --rtf 10, seldom one between the new agent's subscription and its body)
    hall = tmp_path / "hall.txt"
    hall.write_text("\n".join(["#" * 62] + ["#" + "." * 60 + "#"] * 40 + ["#" * 62]) + "\n")
    s = system(str(hall), robots=3, world_args=("--rejoin-grace", "30"))
    s.start_all()
    s.wait_tick(20)
    os.kill(s.agents["2"].pid, signal.SIGKILL)
    s.agents["2"].wait(timeout=10)
    wait_until(lambda: s.last_tick is not None and "2" in s.last_tick.failed, 10, interval=0.01,
               what="the world to take the killed robot for lost")
    again = procs.start("agent-2b", module_cmd("misc_agent.agent", "--connect", s.ep, "--run", s.run,
                                               "--robot", "2"))
    procs.wait_line(again, r"robot 2 has a body at", timeout=60)
    wait_until(lambda: s.last_tick is not None and "2" in s.last_tick.live, 20, interval=0.02,
               what="the restarted robot 2 to be live")
    time.sleep(1.0)  # the Ticks in flight when it got its body have arrived
    log = procs.log("agent-2b")
    assert "failed this robot" not in log and "rejoined at" not in log, log
    assert again.poll() is None, log


def test_an_agent_waits_with_a_world_that_waits_for_the_other_robots(system, procs):
    # README's parts by hand: the world (--robots 2) and robot 1 are up, robot 2's machine takes longer than
    # --idle-timeout (120 s by default) to come: before the run starts the world sends nothing, and robot 1
    # gave up ("nothing from the world for 120 s (--idle-timeout), giving up", exit 3) while the world, its
    # token up, was waiting for robot 2 (and then for robot 1 again: the run never started unless its agent
    # was started again)
    s = system("tee1", robots=2)
    s.start_store()
    s.connect()
    s.start_world()
    first = s.start_agent("1", "--idle-timeout", "2")
    procs.wait_line(s.world, r"robot 1 joined at", timeout=60)
    time.sleep(5.0)  # more than its --idle-timeout with nothing from the world: the run has not started
    assert first.poll() is None, procs.log("agent-1")
    s.start_agent("2")
    assert s.world.wait(timeout=60) == 0, procs.log("world")
    assert first.wait(timeout=30) == 0, procs.log("agent-1")
    assert s.wait_report(10)["robots"]["1"]["status"] == "done"


def test_misc_ctl_that_cannot_listen_names_the_endpoint(procs, port):
    # misc-ctl --listen on a port another program holds: before, "misc-ctl: cannot reach zenoh at : cannot
    # open zenoh session: ... Address already in use" (the empty --connect list named)
    import socket

    with socket.socket() as held:
        held.bind(("127.0.0.1", port))
        held.listen()
        ctl = procs.start("ctl", module_cmd("misc_world.launch.ctl", "--listen", f"tcp/127.0.0.1:{port}",
                                            "--timeout", "2", "status"))
        assert ctl.wait(timeout=30) == 3, procs.log("ctl")
    lines = procs.log("ctl").strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"misc-ctl: cannot reach zenoh at --listen tcp/127.0.0.1:{port}: "), \
        lines


def test_a_robot_added_after_the_store_restarted_without_its_data_dir_joins_and_works(system, procs):
    # README's parts by hand: the store (no --data-dir, as in the README's first command) SIGKILLed mid-run and
    # started again with the same command: the deltas the first one had acknowledged are lost to it (said in one
    # warning line).  Before, it never acknowledged those robots' deltas again (its version vector stuck below
    # the gap): every re-sync put them all again, and a robot added afterwards waited 10 s for deltas nobody
    # had ("planning without deltas"), missed its deadline and was failed (exit 4)
    s = system("paper", robots=2, world_args=("--clock", "realtime", "--rtf", "10"))
    s.start_all()
    # past the agents' last re-sync with the first store (1 s and 3 s after it appeared): it has acknowledged
    # deltas they no longer hold (before it, they would put every delta again and nothing would be lost)
    s.wait_tick(100)
    os.kill(s.store.pid, signal.SIGKILL)
    s.store.wait(timeout=10)
    time.sleep(1.0)
    store = s.start_store()
    procs.wait_line(store, r"(is|are) lost to it", timeout=30)
    third = s.start_agent("3")
    procs.wait_line(third, r"robot 3: first plan at tick", timeout=60)
    time.sleep(4.0)  # past its first deadline (--deadline 2 s, 5 s more before its first action)
    log = procs.log("agent-3")
    assert third.poll() is None and "planning without deltas" not in log and "failed" not in log, log
    assert "3" in s.last_tick.live, (s.last_tick.live, s.last_tick.failed)
    # the store acknowledges robot 1's deltas again: its version vector has reached the seq the Tick names
    req = wire.encode(SyncRequest(versions={}, want_snapshot=True))
    replies = [r for r in s.session.get(s.keys.sync, payload=req, timeout=3.0) if r.ok is not None]
    versions = wire.decode(replies[0].ok.payload.to_bytes(), SyncReply, rows=s.plan.rows, cols=s.plan.cols).versions
    assert versions.get("1", 0) >= s.last_tick.robots["1"].delta_seq - 50, (versions, s.last_tick.robots["1"])


def test_agents_leaving_a_run_stopped_at_max_ticks_are_not_said_to_have_failed(system, procs):
    # a run stopped at --max-ticks: every agent leaves at the Tick that says the run is over; before, the
    # world, lingering with its report, logged "robot N failed (its liveliness token went away) at tick 30"
    # for each of them (the report said "running", as they were)
    s = system("gates", robots=2, world_args=("--max-ticks", "30"))
    s.start_all()
    assert s.world.wait(timeout=60) == 1, procs.log("world")
    world_log = procs.log("world")
    assert "the run stopped at the tick limit 30" in world_log, world_log
    assert "misc-world: the run stopped" not in world_log, world_log  # the log line names its process once
    assert " failed (" not in world_log and " lost (" not in world_log, world_log
    rep = s.wait_report(10)
    assert {r["status"] for r in rep["robots"].values()} == {"running"}, rep["robots"]
    for rid, p in s.agents.items():
        assert p.wait(timeout=30) == 0, procs.log(f"agent-{rid}")
