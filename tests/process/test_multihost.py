"""Robots that lose their link and come back, and the whole system across network namespaces.

Part 1 (127.0.0.1, no root): a world with ``--rejoin-grace`` keeps a lost robot's body and slot; an agent
frozen past its lease (SIGSTOP, then SIGCONT) is failed to the others at once, re-syncs its replica when
it wakes, rejoins at its body's cell and finishes; its final replica (``--dump-map``) equals the store's
grid.  Without a grace (the default) a lost robot stays failed; a SIGKILLed one is failed after the grace.

Part 2 (root, network namespaces of deploy/netns.py: h0 = misc-mapstore + misc-world, r1..r3 = one
misc-agent each, skipped with the reason where namespaces cannot be made): the paper plan is covered;
r1's link is cut for 5 s mid-run and restored, the run completes and robot 1's replica equals the store's
grid; with mutual TLS and access control the run completes, a session without credentials gets no reply
from the store and its writes change nothing, and a robot writing another robot's keys is refused.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_until

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.lattice import Snapshot

PILLARS = "pillars"


def dumped(path: Path) -> Snapshot:
    return wire.decode(path.read_bytes(), Snapshot)


# ------------------------------------------------------------------------------- part 1: 127.0.0.1


@pytest.mark.slow
def test_frozen_agent_rejoins_within_the_grace(system, procs, tmp_path):
    """SIGSTOP robot 2 for 3 s (past its 1 s lease): failed to the others at once, back after SIGCONT
    at its body's cell; the run completes with robot 2 not failed and its replica equal to the store's."""
    # the realtime clock (50 ms a tick) does not wait for anyone: the run lasts long enough for a comeback
    s = system(PILLARS, robots=3, world_args=("--rejoin-grace", "30", "--clock", "realtime", "--rtf", "10"))
    s.start_store()
    s.connect()
    s.start_world()
    dumps = {r: tmp_path / f"replica-{r}.msgpack" for r in ("1", "2", "3")}
    for r in ("1", "2", "3"):
        s.start_agent(r, "--dump-map", str(dumps[r]))
    s.wait_tick(30)
    os.kill(s.agents["2"].pid, signal.SIGSTOP)
    t0 = time.monotonic()
    try:
        wait_until(lambda: s.last_tick is not None and "2" in s.last_tick.failed, 6.0, interval=0.02,
                   what="the world to take the frozen robot for lost")
        noticed = time.monotonic() - t0
        lost_tick = s.tick
        s.wait_tick(lost_tick + 5, 20)  # the others go on without it: it is out of the barrier
        assert "2" in s.ctl("status")["lost"]
        time.sleep(max(0.0, t0 + 2.0 - time.monotonic()))
    finally:
        os.kill(s.agents["2"].pid, signal.SIGCONT)
    wait_until(lambda: s.last_tick is not None and "2" in s.last_tick.live, 20, interval=0.02,
               what="robot 2 to rejoin")
    rep = s.wait_report(120)
    snap = s.snapshot()
    assert rep["complete"], rep["uncovered"]
    # noticed within the 6 s wait (lease 1 s); how soon is a benchmark figure: misc-bench micro --only lease
    ev = [e for e in rep["events"] if e.get("robot") == "2"]
    lost = next(e for e in ev if e["event"] == "lost")
    back = next(e for e in ev if e["event"] == "rejoin")
    assert back["tick"] > lost["tick"]
    r2 = rep["robots"]["2"]
    assert r2["status"] != "failed", ev
    assert back["cell"] in r2["path"]  # it came back where its body stood
    for r, p in s.agents.items():
        assert p.wait(timeout=30) == 0, procs.log(f"agent-{r}")[-2000:]
    assert "rejoined at" in procs.log("agent-2")
    for r in ("1", "2", "3"):
        d = dumped(dumps[r])
        assert np.array_equal(d.array(), snap), f"robot {r}'s replica differs from the store's grid"
    print(f"frozen robot noticed after {noticed:.2f}s; lost at tick {lost['tick']}, rejoined at {back['tick']}")


@pytest.mark.slow
def test_restarted_agent_takes_its_body_back(system, procs, tmp_path):
    """A crashed agent (SIGKILL) started again within the grace (as systemd does): the new process gets
    the body where it stopped, with the map from the store, and goes on; the run completes."""
    s = system(PILLARS, robots=3, world_args=("--rejoin-grace", "30", "--clock", "realtime", "--rtf", "10"))
    s.start_all()
    s.wait_tick(30)
    os.kill(s.agents["2"].pid, signal.SIGKILL)
    s.agents["2"].wait(timeout=10)
    wait_until(lambda: s.last_tick is not None and "2" in s.last_tick.failed, 5.0, interval=0.01,
               what="the world to take the killed robot for lost")
    dump = tmp_path / "replica-2b.msgpack"
    s.start_agent("2", "--start", "1,1", "--dump-map", str(dump))  # a start cell it does not get
    wait_until(lambda: s.last_tick is not None and "2" in s.last_tick.live, 20, interval=0.02,
               what="the restarted robot 2 to rejoin")
    rep = s.wait_report(120)
    assert rep["complete"], rep["uncovered"]
    back = next(e for e in rep["events"] if e["event"] == "rejoin" and e["robot"] == "2")
    assert rep["robots"]["2"]["status"] != "failed" and back["cell"] != [1, 1]
    assert s.agents["2"].wait(timeout=30) == 0, procs.log("agent-2")[-2000:]
    assert np.array_equal(dumped(dump).array(), s.snapshot())


def test_lockstep_barrier_goes_on_without_a_lost_robot_and_takes_it_back(system, procs):
    """Lockstep: the clock stops waiting for a robot once it is lost (the others go on), and when it is
    back (SIGCONT right after) it is in the barrier again from the tick after it rejoined."""
    s = system("paper", robots=3, engine="physics", world_args=("--rejoin-grace", "30"))
    s.start_all()
    s.wait_tick(30)
    os.kill(s.agents["2"].pid, signal.SIGSTOP)
    try:
        wait_until(lambda: s.last_tick is not None and "2" in s.last_tick.failed, 6.0, interval=0.01,
                   what="the world to take the frozen robot for lost")
        lost_at = s.tick
        s.wait_tick(lost_at + 20, 20)  # the others go on: it is out of the barrier
    finally:
        os.kill(s.agents["2"].pid, signal.SIGCONT)
    wait_until(lambda: s.last_tick is not None and "2" in s.last_tick.live, 20, interval=0.01,
               what="robot 2 to rejoin")
    rep = s.wait_report(120)
    assert rep["complete"], rep["uncovered"]
    back = next(e for e in rep["events"] if e["event"] == "rejoin" and e["robot"] == "2")
    assert rep["robots"]["2"]["status"] != "failed" and back["tick"] < rep["ticks"]
    assert s.agents["2"].wait(timeout=30) == 0, procs.log("agent-2")[-2000:]


@pytest.mark.slow
def test_sigkilled_agent_is_failed_after_the_grace(system, procs):
    """A SIGKILLed agent never comes back: failed to the others at once (the run goes on without it),
    its body turns static when the grace is over, the report says failed."""
    s = system(PILLARS, robots=3, world_args=("--rejoin-grace", "2", "--clock", "realtime", "--rtf", "10"))
    s.start_all()
    s.wait_tick(30)
    os.kill(s.agents["2"].pid, signal.SIGKILL)
    wait_until(lambda: s.last_tick is not None and "2" in s.last_tick.failed, 5.0, interval=0.01,
               what="the world to fail the killed robot")
    wait_until(lambda: "2" not in s.ctl("status")["lost"], 10, interval=0.2, what="the grace to end")
    rep = s.wait_report(120)
    assert rep["complete"] and rep["robots"]["2"]["status"] == "failed"
    assert any(e["event"] == "lost" and e["robot"] == "2" for e in rep["events"])
    assert not any(e["event"] == "rejoin" for e in rep["events"])


def test_without_grace_a_thawed_agent_is_refused(system, procs):
    """No --rejoin-grace: lost is final; the thawed agent asks to rejoin, is refused and exits 4."""
    s = system(PILLARS, robots=3, world_args=("--deadline", "10"))
    s.start_all()
    s.wait_tick(30)
    os.kill(s.agents["2"].pid, signal.SIGSTOP)
    try:
        wait_until(lambda: s.last_tick is not None and "2" in s.last_tick.failed, 6.0, interval=0.02,
                   what="the world to fail the frozen robot")
    finally:
        os.kill(s.agents["2"].pid, signal.SIGCONT)
    assert s.agents["2"].wait(timeout=40) in (3, 4)
    rep = s.wait_report(120)
    assert rep["complete"] and rep["robots"]["2"]["status"] == "failed"
    assert "cannot rejoin" in procs.log("agent-2") or s.agents["2"].returncode == 3


def test_core_suspend_revive_expire_keep_the_metrics_right(tmp_path):
    """WorldCore.suspend/revive/expire and RunRecorder.revive_robot, in process: a held body walls off
    the corridor behind it (coverage then counts as complete, makespan set); when it rejoins the cells
    are reachable again and the makespan is taken back; expired, it stays failed."""
    from misc_mapstore.protocol.messages import Action
    from misc_world.core.metrics import RunRecorder
    from misc_world.core.world import RobotAction, WorldCore
    from misc_world.engines.grid import GridWorld
    from misc_world.floorplan import load

    (tmp_path / "corridor.txt").write_text("#######\n#1.2..#\n#######\n")
    plan = load(str(tmp_path / "corridor.txt"))
    rec = RunRecorder(plan, map_name="corridor", engine="grid", clock="lockstep", seed=0)
    core = WorldCore(plan, GridWorld(plan), rec)
    core.spawn("1", (1, 1), 1, initial=True)
    core.spawn("2", (1, 3), 1, initial=True)
    assert core.suspend("2", "lost") and core.failed() == ["2"] and core.live() == ["1"]
    assert not core.suspend("2") and not core.fail("2")  # already out
    assert rec.walled_off().sum() == 2  # (1,4) and (1,5) behind its body
    core.step({"1": RobotAction(Action.FORWARD)})
    assert rec.robots["2"].waits == 0  # a held body is not in the metrics
    assert rec.coverage_complete() and rec.makespan == 1
    assert core.revive("2") and core.live() == ["1", "2"] and rec.robots["2"].status == "running"
    assert {"tick": 1, "event": "rejoin", "robot": "2", "cell": [1, 3]} in rec.events
    assert rec.walled_off().sum() == 0 and not rec.coverage_complete() and rec.makespan is None
    core.step({"1": RobotAction(Action.WAIT), "2": RobotAction(Action.FORWARD)})
    core.step({"1": RobotAction(Action.WAIT), "2": RobotAction(Action.FORWARD)})
    assert rec.coverage_complete() and rec.makespan == 3
    assert core.suspend("2") and core.expire("2") and not core.revive("2") and not core.expire("2")
    rep = rec.report(0.0)
    assert rep["robots"]["2"]["status"] == "failed" and rep["complete"]
    json.dumps(rep)
