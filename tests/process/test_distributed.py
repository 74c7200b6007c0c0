"""The distributed system end to end: real processes, real Zenoh on 127.0.0.1, free ports.

Every process is started through the ``procs`` fixture (stopped by pid at teardown, also on failure)
or by misc-sim (which stops its own); every wait is bounded.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import pytest
import zenoh
from conftest import ROOT, module_cmd, processes_with, wait_until

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.keys import Keys
from misc_mapstore.protocol.lattice import Delta
from misc_mapstore.protocol.messages import (
    ActionMsg,
    Announce,
    Observation,
    SpawnReply,
    SpawnRequest,
    Tick,
)
from misc_world.core.spec import Add, Kill
from misc_world.floorplan import load
from misc_world.floorplan.starts import resolve_starts
from misc_world.launch.inprocess import RunConfig, run
from misc_world.launch.sim_args import parse_kill

PILLARS = "pillars"  # 16 x 26 built-in, ~150 ticks with 3 robots
ROOMS = str(ROOT / "tests" / "maps" / "rooms.txt")  # 6 x 10, two robots marked
SMALL = """\
############
#1.........#
#..........#
#....##....#
#....##....#
#..........#
#2........3#
############
"""


# ------------------------------------------------------------------------------------------ helpers


def grid_report(map_spec: str, robots: int, **kw) -> dict:
    plan = load(map_spec)
    return run(RunConfig(plan=plan, starts=resolve_starts(plan, robots), map_name=map_spec, **kw)).report


def same_run(a: dict, b: dict) -> None:
    """Two reports describe the same run (paths and metrics), whatever the engine label and timing."""
    for k in ("coverable_cells", "covered_cells", "complete", "total_moves", "makespan_ticks", "ticks",
              "walled_off_cells", "uncovered", "grid"):
        assert a[k] == b[k], k
    # fallback_moves: an ActionMsg does not carry the planner's fallback flag (yet), so the world
    # cannot count them; everything else, paths included, must be equal
    strip = lambda rep: {r: {k: v for k, v in x.items() if k != "fallback_moves"}  # noqa: E731
                         for r, x in rep["robots"].items()}
    assert strip(a) == strip(b)


def sim(procs, tmp_path: Path, *args: str, name: str = "sim", timeout: float = 150.0):
    report = tmp_path / f"{name}.json"
    cmd = module_cmd("misc_world.launch.sim", *args, "--report", str(report), "--log-dir", str(tmp_path / f"{name}-logs"),
                     "--timeout", str(timeout - 20))
    p = procs.start(name, cmd)
    try:
        rc = p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        procs.stop(p)
        pytest.fail(f"misc-sim did not finish in {timeout}s:\n{procs.log(name)[-3000:]}")
    rep = json.loads(report.read_text()) if report.exists() else None
    return rc, rep


# -------------------------------------------------------------------------------------------- tests


def test_sim_args_parse_kill_add():
    from misc_world.launch.sim_args import parse_add, parse_args, parse_kill

    assert parse_kill("2@150") == Kill("2", 150)
    assert parse_add("4@100") == Add("4", 100, None)
    assert parse_add(" 4 @ 100 = 3 , 7 ") == Add("4", 100, (3, 7))
    for bad in ("2", "@3", "2@", "2@x", "2@3=1", "2@3=1,2,3", "a b@3"):
        with pytest.raises(ValueError):
            parse_add(bad)
    with pytest.raises(ValueError):
        parse_kill("2@3=1,1")
    args = parse_args(["--map", "paper", "--kill", "2@5", "--add", "4@9=1,1", "--engine", "grid"])
    assert args.kill_events == [Kill("2", 5)] and args.add_events == [Add("4", 9, (1, 1))]
    assert (args.map, args.robots, args.policy, args.engine, args.start, args.figure) == ("paper", 3, "rejoin",
                                                                                          "grid", [], None)


def test_sim_bad_input_exits_2(procs, tmp_path):
    p = procs.start("bad", module_cmd("misc_world.launch.sim", "--map", str(tmp_path / "nope.txt"), "--robots", "2"))
    assert p.wait(timeout=60) == 2
    p = procs.start("bad2", module_cmd("misc_world.launch.sim", "--map", "paper", "--kill", "2@x"))
    assert p.wait(timeout=60) == 2


def test_distributed_equals_grid_engine(procs, tmp_path):
    """Same map, same starts: the process-per-robot run (exact grid engine in the world process) gives
    the in-process engine's report, paths included."""
    rc, rep = sim(procs, tmp_path, "--map", PILLARS, "--robots", "3", "--world-engine", "grid")
    assert rc == 0, procs.log("sim")[-3000:]
    assert rep["complete"] and rep["clock"] == "lockstep"
    same_run(rep, grid_report(PILLARS, 3))


def test_distributed_equals_grid_engine_small_ascii(procs, tmp_path):
    m = tmp_path / "small.txt"
    m.write_text(SMALL)
    rc, rep = sim(procs, tmp_path, "--map", str(m), "--robots", "3", "--world-engine", "grid", "--run", "small")
    assert rc == 0, procs.log("sim")[-3000:]
    same_run(rep, grid_report(str(m), 3))
    assert not processes_with("--run small")


def test_kill_agents_mid_run(procs, tmp_path):
    """misc-sim --kill: each robot fails exactly at its tick (scheduled in the world), its process is
    SIGKILLed; coverage completes, and the run is the in-process engine's run with the same kills.  Two
    kills of three robots (a run with the first kill alone, once a case of its own, takes the same path)."""
    kills = ("2@30", "3@40")
    args = ["--map", PILLARS, "--robots", "3", "--world-engine", "grid", "--run", f"kill{len(kills)}"]
    for k in kills:
        args += ["--kill", k]
    rc, rep = sim(procs, tmp_path, *args)
    assert rc == 0, procs.log("sim")[-3000:]
    assert rep["complete"]
    events = [parse_kill(k) for k in kills]
    for k in events:
        assert rep["robots"][k.robot]["status"] == "failed"
        assert {"tick": k.tick, "event": "kill", "robot": k.robot} in rep["events"]
    same_run(rep, grid_report(PILLARS, 3, kills=events))
    assert not processes_with(f"--run kill{len(kills)}")


def test_kills_and_adds_at_tick_0_once_all_failed_and_past_the_end(procs, tmp_path):
    """misc-sim --robots 3 --kill 2@0 --add 4@0, then every robot killed at tick 3, --add 5@12 and
    --add 6@100000: robot 2 fails before tick 0 is planned, robot 4 is there at tick 0, the clock goes
    on with no robot live to tick 12, where robot 5 joins and finishes, and robot 6 is named as never
    added: the in-process engine's run.  Before: misc-sim read tick 0 from the progress the world puts
    while it waits for the robots to join, SIGKILLed agent 2 before it had joined (the world then waited
    for it for ever) and started agent 4 at once, which joined as one of the --robots 3; a run whose
    robots had all failed ended there, before a scheduled add."""
    m = tmp_path / "small.txt"
    m.write_text(SMALL)
    kills = [Kill("2", 0), Kill("1", 3), Kill("3", 3), Kill("4", 3)]
    adds = [Add("4", 0), Add("5", 12), Add("6", 100_000)]
    # and robot 7 added at tick 12 on the cell of robot 1's body: refused, the run goes on (before: misc-sim
    # took the refused agent's exit for a crash at start-up and ended the run, status 1, no report)
    body = tuple(grid_report(str(m), 3, kills=kills, adds=adds)["robots"]["1"]["path"][-1])
    adds.append(Add("7", 12, body))
    # and robots 8 and 9 added at tick 12 on one free cell: 8 joins there, 9 is refused (before: both
    # reserved it, each agent was refused for the other's reservation, and neither joined)
    adds += [Add("8", 12, (6, 5)), Add("9", 12, (6, 5))]
    args = [a for k in kills for a in ("--kill", f"{k.robot}@{k.tick}")] + \
           [a for x in adds for a in ("--add", f"{x.robot}@{x.tick}" + (f"={x.cell[0]},{x.cell[1]}" if x.cell else ""))]
    rc, rep = sim(procs, tmp_path, "--map", str(m), "--robots", "3", "--world-engine", "grid", "--run", "tick0",
                  *args, timeout=90)
    assert rc == 0, procs.log("sim")[-3000:]
    assert sorted(rep["robots"]) == ["1", "2", "3", "4", "5", "8"] and rep["complete"]  # 6, 7 and 9 never in
    assert {"tick": 0, "event": "kill", "robot": "2"} in rep["events"]
    assert sorted((e["robot"], e["tick"]) for e in rep["events"] if e["event"] == "add") == [
        ("4", 0), ("5", 12), ("8", 12)]
    assert rep["robots"]["5"]["moves"] > 0
    grid = grid_report(str(m), 3, kills=kills, adds=adds)
    same_run(rep, grid)
    # an add past the end: both engines name it, with the same reason (the summary prints it)
    never = [e for e in rep["events"] if e["event"] == "add-never-joined"]
    assert never == [e for e in grid["events"] if e["event"] == "add-never-joined"] and never[0]["robot"] == "6"
    assert f"robot 6 never joined: scheduled for tick 100000; the run ended at tick {rep['ticks']}" in procs.log("sim")
    refused = [e for e in rep["events"] if e["event"] == "add-refused"]
    assert refused == [e for e in grid["events"] if e["event"] == "add-refused"] == [
        {"tick": 12, "event": "add-refused", "robot": "7", "reason": f"cell {list(body)} blocked or occupied"},
        {"tick": 12, "event": "add-refused", "robot": "9", "reason": "cell [6, 5] blocked or occupied"}]
    assert f"robot 7 was not added: cell {list(body)} blocked or occupied" in procs.log("sim")
    assert not processes_with("--run tick0")


def test_sigkill_agent_noticed_by_liveliness(system, procs):
    """A crash nobody announces: the world sees the token go and fails the robot; the others finish."""
    s = system(PILLARS, robots=3)
    s.start_all()
    s.wait_tick(30)
    os.kill(s.agents["2"].pid, signal.SIGKILL)
    t0 = time.monotonic()
    wait_until(lambda: s.last_tick is not None and "2" in s.last_tick.failed, 5.0, interval=0.01,
               what="the world to fail the killed robot")
    noticed = time.monotonic() - t0
    rep = s.wait_report(120)
    assert rep["complete"] and rep["robots"]["2"]["status"] == "failed"
    assert any(e["event"] == "lost" and e["robot"] == "2" for e in rep["events"])  # by its token, not a deadline
    # the world's log says why in words (it said "robot 2 failed (lost)")
    assert "robot 2 failed (its liveliness token went away) at tick" in procs.log("world"), procs.log("world")[-1500:]
    print(f"killed robot noticed after {noticed:.2f}s")  # about the 1 s lease; bounded above by the wait


def test_add_robot_mid_run(procs, tmp_path):
    """misc-sim --add 4@30: the lockstep clock waits at tick 30 for the new process; it joins with the
    current map, coverage completes, and the run is the in-process engine's run with the same add.  With
    robots 5 and 6 added at the same tick: each gets the in-process engine's cell whatever order their
    agents ask in (before: the first to ask took the first cell, and paths differed from run to run)."""
    rc, rep = sim(procs, tmp_path, "--map", PILLARS, "--robots", "3", "--world-engine", "grid", "--add", "4@30",
                  "--add", "5@30", "--add", "6@30", "--run", "add4")
    assert rc == 0, procs.log("sim")[-3000:]
    assert rep["complete"]
    r4 = rep["robots"]["4"]
    assert r4["moves"] > 0 and r4["status"] in ("done", "stopped")
    added = sorted((e["robot"], e["tick"]) for e in rep["events"] if e["event"] == "add")
    assert added == [("4", 30), ("5", 30), ("6", 30)]  # (recorded in the order the agents asked)
    same_run(rep, grid_report(PILLARS, 3, adds=[Add("4", 30), Add("5", 30), Add("6", 30)]))
    log = (tmp_path / "sim-logs" / "agent-4.log")
    log = log.read_text() if log.exists() else ""
    # it joined with the current map: its replica held other robots' cells before its first plan
    first = [ln for ln in log.splitlines() if "first plan" in ln]
    assert first and int(first[0].split("known cells ")[1].split()[0]) > 0, log[-2000:]
    assert not processes_with("--run add4")


def test_sigstop_agent_is_noticed(system, procs):
    s = system(PILLARS, robots=3, world_args=("--deadline", "10"))  # the lease, not the deadline, must see it
    s.start_all()
    s.wait_tick(30)
    os.kill(s.agents["2"].pid, signal.SIGSTOP)
    t0 = time.monotonic()
    try:
        wait_until(lambda: s.last_tick is not None and "2" in s.last_tick.failed, 6.0, interval=0.02,
                   what="the world to fail the frozen robot")
        noticed = time.monotonic() - t0
    finally:
        os.kill(s.agents["2"].pid, signal.SIGCONT)
    rep = s.wait_report(120)  # noticed within the 6 s wait, under the 10 s deadline: the lease saw it
    assert rep["complete"]
    assert rep["robots"]["2"]["status"] == "failed"
    assert any(e["event"] == "lost" and e["robot"] == "2" for e in rep["events"])
    print(f"frozen robot noticed after {noticed:.2f}s")
    # the thawed agent learns it was failed (4), or finds the world gone (3), and exits
    assert s.agents["2"].wait(timeout=40) in (3, 4)


def test_ctl_status_kill_add(system, procs, tmp_path):
    # the realtime clock (100 ms a tick, about 20 s for the run) leaves time for commands typed while the run
    # goes on, and for the added agent's interpreter to start: at 50 ms a tick, robots 1 and 2 once finished
    # the map before robot 5 joined (a machine at load 12)
    s = system(PILLARS, robots=2, world_args=("--clock", "realtime", "--rtf", "5"))
    s.start_store()
    s.connect()
    s.start_world()
    p = procs.start("ctl-status", module_cmd("misc_world.launch.ctl", "--connect", s.ep, "--run", s.run, "status"))
    assert p.wait(timeout=30) == 0, procs.log("ctl-status")
    st = json.loads(procs.log("ctl-status"))
    assert st["ok"] and not st["started"] and st["live"] == []
    # misc-ctl status | head -1: its stdout's reader gone before it prints (a BrokenPipeError traceback, 1)
    rfd, wfd = os.pipe()
    p = subprocess.Popen(module_cmd("misc_world.launch.ctl", "--connect", s.ep, "--run", s.run, "status"),
                         stdout=wfd, stderr=subprocess.PIPE)
    os.close(wfd)
    os.close(rfd)
    _, err = p.communicate(timeout=30)
    assert p.returncode == 0 and b"Traceback" not in err and b"BrokenPipe" not in err, err.decode()
    assert s.ctl("kill", "9")["ok"] is False
    assert s.ctl("add", "5", (0, 0))["ok"] is False  # a wall
    s.start_agent("1")
    s.start_agent("2")
    s.wait_tick(5)
    assert s.ctl("add", "1")["ok"] is False  # already in the run
    log = tmp_path / "agent5.log"
    p = procs.start("ctl-add", module_cmd("misc_world.launch.ctl", "--connect", s.ep, "--run", s.run, "add", "5",
                                          "--agent-log", str(log)))
    assert p.wait(timeout=30) == 0, procs.log("ctl-add")
    out = json.loads(procs.log("ctl-add"))
    agent_pid = out["agent_pid"]
    try:
        # the realtime clock does not wait for an added robot: kill 2 only once 5 is in, or a slow start
        # of agent 5 lets robots 1 and 2 finish the map without it (seen on a loaded CI machine)
        wait_until(lambda: s.last_tick is not None and "5" in s.last_tick.live, 60, interval=0.02,
                   what=f"robot 5 to join; its log: {log}")
        assert s.ctl("kill", "2")["ok"]  # fails at once, as a crash would
        assert "2" in s.ctl("status")["failed"]
        assert s.ctl("add", "6")["ok"]  # reserved, and no agent ever asks for robot 6's body
        # added again before its agent asked: was ok (misc-ctl then started a second agent, which exited 2)
        again = s.ctl("add", "6")
        assert again["ok"] is False and "already added" in again["reason"], again
        # before, it said only "start it with misc-agent", though the first add had started one
        assert "the first misc-ctl add started" in again["reason"], again
        rep = s.wait_report(120)
        assert rep["complete"]
        assert rep["robots"]["2"]["status"] == "failed" and rep["robots"]["5"]["moves"] > 0
        add = next(e for e in rep["events"] if e["event"] == "add")
        assert add["robot"] == "5" and add["cell"] == out["cell"] and add["tick"] >= out["tick"]
        # before: a robot added but never joined was left out of the report without a word
        assert "6" not in rep["robots"]
        assert [e["robot"] for e in rep["events"] if e["event"] == "add-never-joined"] == ["6"]
        assert s.agents["2"].wait(timeout=30) == 4  # the agent saw itself failed
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(agent_pid, signal.SIGTERM)
    wait_until(lambda: not _running(agent_pid), 20, what="the added agent to end")


def _running(pid: int) -> bool:
    try:
        return "zombie" not in Path(f"/proc/{pid}/status").read_text().lower()
    except OSError:
        return False


def test_mapstore_killed_and_restarted(system, procs, tmp_path):
    s = system(PILLARS, robots=3, data_dir=tmp_path / "data")
    s.start_all()
    s.wait_tick(40)
    before = s.snapshot()
    assert (before > 0).sum() > 0
    os.kill(s.store.pid, signal.SIGKILL)
    killed_at = s.tick
    s.store.wait(timeout=10)
    time.sleep(0.5)
    s.start_store()
    wait_until(lambda: "replayed" in procs.log(f"store{s.store_n}"), 20, what="the store's replay line")
    after = wait_until(lambda: _try(s.snapshot), 30, interval=0.2, what="a snapshot from the restarted store")[0]
    assert (after >= before).all(), "the restarted store lost cell states"
    rep = s.wait_report(120)
    assert rep["complete"], rep["uncovered"]
    assert killed_at < rep["ticks"] - 20  # the store really died mid-run
    final = s.snapshot()
    assert (final >= before).all()
    assert all(r["status"] != "failed" for r in rep["robots"].values()), rep["events"]  # an outage is no crash
    print(procs.log("world")[-1500:])
    assert all(p.poll() in (None, 0) for p in s.agents.values())


def test_realtime_clock_stops_while_the_store_router_is_down(system, procs, tmp_path):
    """Under the realtime clock too, the world's clock stops while its router (the store) is gone: it ticked
    on with no robot able to act (200 -> 16,093 ticks over 33 minutes, to --max-ticks)."""
    s = system(PILLARS, robots=2, data_dir=tmp_path / "data", world_args=("--clock", "realtime", "--rtf", "10"))
    s.start_all()
    s.wait_tick(20)
    os.kill(s.store.pid, signal.SIGKILL)
    s.store.wait(timeout=10)
    down = wait_until(lambda: re.search(r"router link down at tick (\d+): the clock stops", procs.log("world")), 20,
                      what="the world to see its router gone")
    time.sleep(2.0)  # 40 ticks' time at rtf 10
    s.start_store()
    back = wait_until(lambda: re.search(r"router link back: the clock goes on at tick (\d+)", procs.log("world")),
                      30, what="the world to see its router back")
    assert back.group(1) == down.group(1), procs.log("world")[-2000:]  # not one tick while it was down
    # one line each (the realtime clock said both again in its own words: QA round 7)
    world_log = procs.log("world")
    assert world_log.count("router link down") == 1 and world_log.count("router link back") == 1, world_log[-2000:]
    rep = s.wait_report(120)
    assert rep["complete"], rep["uncovered"]
    assert all(r["status"] != "failed" for r in rep["robots"].values()), rep["events"]


def _try(f):
    try:
        return (f(),)
    except (AssertionError, zenoh.ZError):
        return None


GARBAGE_LEAVES = ("delta", "action", "obs", "gates", "spawn", "x")


def _garbage(keys: Keys, rows: int, cols: int, rnd: random.Random) -> list[tuple[str, bytes]]:
    ann = Announce("1", (1, 1), (1, 1), None, 0, "boundary")
    msgs = [
        rnd.randbytes(rnd.randint(1, 64)),
        msgpack.packb({"schema": "misc-delta", "v": 1, "writer": "1"}),
        msgpack.packb({"schema": "misc-nope", "v": 9}),
        msgpack.packb([1, 2, 3]),
        msgpack.packb({"schema": "misc-delta", "v": 1, "writer": "1", "seq": 1, "cells": [[rows + 5, 0, 3]]}),
        msgpack.packb({"schema": "misc-delta", "v": 1, "writer": "1", "seq": 1, "cells": [[0, 0, 9]]}),
        wire.encode(Delta("2", 1, ((1, 1, 3),))),  # a writer claiming another robot's id (sent on 9's key)
        b"\x00" * (5 * 1024 * 1024),  # oversized
        wire.encode(ActionMsg("2", 0, "forward", 0, ann)),  # robot 1's key, robot 2's action
        wire.encode(Observation("1", 10**6, (0, 0), 0, frozenset())),
        msgpack.packb({"schema": "misc-tick", "v": 1, "tick": -1}),
    ]
    out = []
    for m in msgs:
        for rid in ("1", "9"):
            for leaf in GARBAGE_LEAVES:
                out.append((keys.robot_key(rid, leaf), m))
        for k in (keys.tick, keys.progress, keys.report, keys.ctl, keys.sync, keys.world_token, keys.store_token,
                  f"{keys.root}/zzz", f"{keys.root}/map/x"):
            out.append((k, m))
    return out


def test_garbage_on_every_key(system, procs):
    s = system(PILLARS, robots=3)
    s.start_store()
    s.connect()
    s.start_world()
    rnd = random.Random(7)
    bad = _garbage(s.keys, s.plan.rows, s.plan.cols, rnd)
    for key, m in bad:
        s.session.put(key, m)
    for _key, m in bad[:: max(1, len(bad) // 60)]:  # queries with garbage on the queryables
        for q in (s.keys.ctl, s.keys.sync, s.keys.spawn("1"), s.keys.spawn("9"), s.keys.report):
            list(s.session.get(q, payload=m[:4096], timeout=1.0))
    time.sleep(0.5)
    st = s.ctl("status")
    assert st["rejected"] > 0 and not st["started"]
    assert (s.snapshot() == 0).all(), "garbage changed the map"
    assert s.store.poll() is None and s.world.poll() is None
    # now the run, with garbage flying all the time
    for i in range(1, 4):
        s.start_agent(str(i))
    stop = threading.Event()

    def spray():
        r = random.Random(11)
        small = [(k, m) for k, m in bad if len(m) < 100_000]
        while not stop.is_set():
            k, m = r.choice(small)
            s.session.put(k, m)
            time.sleep(0.002)

    th = threading.Thread(target=spray, daemon=True)
    th.start()
    try:
        rep = s.wait_report(120)
    finally:
        stop.set()
        th.join(5)
    assert rep["complete"]
    same_run(rep, grid_report(PILLARS, 3))  # nothing the garbage did changed the run
    assert rep["rejected_messages"] > 0
    assert s.store.poll() is None
    assert all(p.wait(timeout=20) == 0 for p in s.agents.values())


def test_realtime_clock_three_agents(procs, tmp_path):
    """Agents act asynchronously (50 ms a tick): map merges race; coverage still completes.  On gates
    (four rooms, 1- to 3-cell doors: GATE cells set and closed while the others write), about 250 ticks
    with 3 robots: the paper plan's 600 at 50 ms a tick checked nothing more and took 30 s of the suite,
    and the same run on the 8 x 12 SMALL map (once a test of its own) checked nothing this one does not."""
    rc, rep = sim(procs, tmp_path, "--map", "gates", "--robots", "3", "--world-engine", "grid", "--clock",
                  "realtime", "--rtf", "10", "--run", "rtgates", timeout=200)
    assert rep is not None, procs.log("sim")[-3000:]
    assert rep["clock"] == "realtime"
    assert rc == 0 and rep["complete"], rep["uncovered"]
    assert not processes_with("--run rtgates")


def test_physics_ascii_map_equals_grid_engine(procs, tmp_path):
    rc, rep = sim(procs, tmp_path, "--map", PILLARS, "--robots", "3", "--run", "phys")
    assert rc == 0, procs.log("sim")[-3000:]
    assert rep["engine"] == "physics" and rep["complete"]
    same_run(rep, grid_report(PILLARS, 3))  # pymunk bodies over Zenoh == exact grid in process


@pytest.mark.slow
def test_paper_plan_three_agents_physics(procs, tmp_path):
    """The main command (pymunk world, three agent processes) takes the grid engine's paths."""
    rc, rep = sim(procs, tmp_path, "--map", "paper", "--robots", "3", "--run", "paper", timeout=280)
    assert rep is not None, procs.log("sim")[-3000:]
    assert rep["engine"] == "physics"
    assert rc == 0 and rep["complete"], rep["uncovered"]
    same_run(rep, grid_report("paper", 3))


def test_agent_exits_cleanly_on_sigterm(system, procs):
    s = system(ROOMS, robots=3)  # the run never starts: 3 robots expected, 1 joins
    s.start_store()
    s.connect()
    s.start_world()
    a = s.start_agent("1")
    wait_until(lambda: "1" in s.ctl("status")["robots"], 30, interval=0.2, what="robot 1 to join")
    # a spawn request for an occupied or a blocked cell is refused with the reason
    cell = s.plan.starts["1"]
    # (a body is only for a holder of the robot's liveliness token: the test holds 7's and 8's)
    tokens = [s.session.liveliness().declare_token(s.keys.robot_token(r)) for r in ("7", "8")]
    for rid, c, why in (("7", cell, "occupied"), ("8", (0, 0), "blocked")):
        end = time.monotonic() + 10
        while True:  # the token just declared may not have reached the world yet: ask again, as an agent does
            replies = list(s.session.get(s.keys.spawn(rid), payload=wire.encode(SpawnRequest(rid, c)), timeout=3.0))
            rep = wire.decode(replies[0].ok.payload.to_bytes(), SpawnReply)
            if "holds no liveliness token" not in rep.reason or time.monotonic() > end:
                break
            time.sleep(0.1)
        assert not rep.ok and why in rep.reason, rep
    for t in tokens:
        t.undeclare()
    t0 = time.monotonic()
    a.send_signal(signal.SIGTERM)
    assert a.wait(timeout=10) == 0  # a clean exit, bounded by the wait
    print(f"the agent exited {time.monotonic() - t0:.2f} s after SIGTERM")
    s.world.send_signal(signal.SIGTERM)
    assert s.world.wait(timeout=15) in (0, 1)


def test_world_records_rerun(system, procs, tmp_path):
    """The world logs plan, map, robots, events and metrics to Rerun (here an .rrd file) when asked."""
    from misc_mapstore.viz.stream import read_rrd

    s = system(ROOMS, robots=2)
    s.start_store()
    s.connect()
    code = (
        "import sys; from misc_world.node.cli import main; "
        f"sys.exit(main(['run', '--map', {ROOMS!r}, '--connect', {s.ep!r}, '--run', {s.run!r}, '--robots', '2', "
        f"'--max-ticks', '1000', '--engine', 'grid', '--rrd', {str(tmp_path / '{process}.rrd')!r}, "
        f"'--recording-id', {s.run!r}]))")
    s.world = procs.start("world", [sys.executable, "-c", code])
    wait_until(lambda: s.alive(s.keys.world_token), 30, what="the world's token")
    for rid in ("1", "2"):
        s.start_agent(rid)
    rep = s.wait_report(60)
    assert rep["complete"]
    assert s.world.wait(timeout=30) == 0
    rows = read_rrd(tmp_path / "world.rrd")
    for path in ("world/plan", "world/map", "world/robots/1/disc", "world/robots/2/disc", "events",
                 "metrics/coverage"):
        assert rows.get(path), path


def test_silent_robot_fails_at_the_deadline(system, procs):
    """A robot (here the test itself, speaking the protocol) that holds its token but stops acting is
    failed after --deadline seconds; the run then ends with no live robot."""
    s = system(ROOMS, robots=1, world_args=("--deadline", "1"))
    s.start_store()
    s.connect()
    s.start_world()
    rows, cols = s.plan.rows, s.plan.cols
    obs_seen: list[Observation] = []
    sub = s.session.declare_subscriber(s.keys.obs("9"), lambda smp: obs_seen.append(
        wire.decode(smp.payload.to_bytes(), Observation, rows=rows, cols=cols)))
    token = s.session.liveliness().declare_token(s.keys.robot_token("9"))
    try:
        replies = list(s.session.get(s.keys.spawn("9"), payload=wire.encode(SpawnRequest("9", None)), timeout=3.0))
        rep = wire.decode(replies[0].ok.payload.to_bytes(), SpawnReply)
        assert rep.ok and (rep.rows, rep.cols) == (rows, cols)
        wait_until(lambda: any(o.tick == 0 for o in obs_seen), 10, what="the first observation")
        o = obs_seen[0]
        ann = Announce("9", rep.cell, o.cell, None, o.heading, "boundary")
        s.session.put(s.keys.action("9"), wire.encode(ActionMsg("9", 0, "wait", 0, ann)))
        wait_until(lambda: any(o.tick == 1 for o in obs_seen), 10, what="the observation of tick 1")
        t1 = time.monotonic()
        report = s.wait_report(20)  # silent from now on
        waited = time.monotonic() - t1
    finally:
        token.undeclare()
        sub.undeclare()
    assert report["robots"]["9"]["status"] == "failed"
    assert {"tick": 1, "event": "deadline", "robot": "9"} in report["events"]  # by the deadline, at tick 1
    print(f"the report came {waited:.2f} s after the observation of tick 1 (--deadline 1)")


def test_a_frozen_store_or_world_blames_no_robot(system, procs):
    """The store (the run's router), then the world, frozen for four deadlines each, then thawed: every
    robot's action was held up in it, so nobody is failed, and the run completes.  Before: the world's
    link stayed up (the router's lease is 10 s) and the deadline failed every robot; a thawed world read
    its own freeze as the robots' silence and failed them all: the run ended incomplete.  On a map of some
    hundred ticks: on the 29 cells of ROOMS the run could end (tick 35) between the store's thaw and the
    world's freeze, and the world, frozen after its run, had nothing to say (a flaky line check)."""
    s = system(PILLARS, robots=2, world_args=("--deadline", "1"))
    s.start_all()
    s.wait_tick(10)
    for p in (s.store, s.world):
        os.kill(p.pid, signal.SIGSTOP)
        try:
            time.sleep(4.0)  # the fault: four deadlines long (the lockstep clock stands still meanwhile)
        finally:
            os.kill(p.pid, signal.SIGCONT)
        if p is s.store:
            s.wait_tick(s.tick + 2)
    rep = s.wait_report(120)
    assert rep["complete"], rep["events"]
    assert all(r["status"] != "failed" for r in rep["robots"].values()), rep["events"]
    assert "the router does not answer" in procs.log("world"), procs.log("world")[-3000:]
    assert "the world was held up" in procs.log("world"), procs.log("world")[-3000:]


def test_distributed_run_writes_the_figure_from_the_store_grid(procs, tmp_path):
    """misc-sim --figure on the distributed path: the PNG is drawn from the store's final grid (every
    covered cell shaded covered), as on the grid engine."""
    from PIL import Image

    png = tmp_path / "run.png"
    rc, rep = sim(procs, tmp_path, "--map", PILLARS, "--robots", "2", "--world-engine", "grid", "--run", "fig",
                  "--figure", str(png))
    assert rc == 0 and rep["complete"], procs.log("sim")[-3000:]
    img = Image.open(png)
    assert img.size[0] > 200 and img.size[1] > 100
    assert len(img.convert("RGB").getcolors(maxcolors=1 << 16) or ()) > 5  # a picture, not a blank


def test_store_down_longer_than_world_gone_agents_wait_for_the_world_at_link_back(system, procs, tmp_path):
    """Fault-injection trial 37 (issue 11), made deterministic: the store (the run's only router) is
    SIGKILLed mid-run and stays down longer than the agents' ``WORLD_GONE_S``; the world comes back after
    the agents (it is SIGSTOPped meanwhile, as a loaded machine may schedule it).  The time the agents'
    link was down does not count against the world: at link-back they wait for its token, and the run
    completes.  Before the fix both agents gave up at link-back ("the world's token is gone", exit 3)."""
    from misc_agent.agent import EXIT_NO_WORLD, WORLD_GONE_S

    s = system(PILLARS, robots=2, data_dir=tmp_path / "data")
    s.start_all()
    s.wait_tick(10)
    os.kill(s.store.pid, signal.SIGKILL)
    s.store.wait(timeout=10)
    killed_at = s.tick
    procs.wait_line(s.world, "router link down", 30)
    os.kill(s.world.pid, signal.SIGSTOP)  # the world reconnects after the agents
    try:
        time.sleep(WORLD_GONE_S + 1.0)  # down longer than the agents wait for a gone world
        s.start_store()
        for rid in s.agents:
            wait_until(lambda r=rid: "link back" in procs.log(f"agent-{r}") or s.agents[r].poll() is not None,
                       60, what=f"agent {rid}'s link back")
        time.sleep(1.0)  # their loops went round after link-back (before the fix they gave up in the same round)
        gave_up = {rid: p.poll() for rid, p in s.agents.items()
                   if p.poll() is not None or "giving up" in procs.log(f"agent-{rid}")}
    finally:
        os.kill(s.world.pid, signal.SIGCONT)
    assert gave_up == {}, (f"agents exited at link-back: {gave_up} (EXIT_NO_WORLD={EXIT_NO_WORLD})\n"
                           + "\n".join(procs.log(f"agent-{r}")[-1500:] for r in gave_up))
    rep = s.wait_report(120)
    assert rep["complete"], rep["uncovered"]
    assert killed_at < rep["ticks"] - 10  # the store really died mid-run
    for rid, p in s.agents.items():
        assert p.wait(timeout=60) == 0, procs.log(f"agent-{rid}")[-2000:]
        assert "giving up" not in procs.log(f"agent-{rid}")


def test_world_refuses_a_store_of_another_map_or_holding_an_earlier_runs(procs, port, tmp_path):
    """The parts started by hand, the store with one --map and the world with another: the world says so
    (one line, status 2).  Before: the run completed while the store took the robots' deltas of the
    other grid without a word (its map, the viewer's and the persisted one, wrong)."""
    ep = f"tcp/127.0.0.1:{port}"
    store = procs.start("store", module_cmd("misc_world.launch.mapstore", "--listen", ep, "--run", "mix",
                                            "--rows", "4", "--cols", "5"))
    procs.wait_line(store, "misc-mapstore: ready", timeout=30)
    world = procs.start("world", module_cmd("misc_world.node.cli", "run", "--map", "tee1", "--robots", "1",
                                            "--connect", ep, "--run", "mix", "--engine", "grid"))
    assert world.wait(timeout=60) == 2, procs.log("world")
    rows, cols = load("tee1").rows, load("tee1").cols
    assert procs.log("world").strip().splitlines()[-1] == (
        f"misc-world: the store of run mix holds a 4 x 5 grid but tee1 is {rows} x {cols}: start the store with "
        "the same --map (and --robot-diameter)")
    # a store holding an earlier run's map (a robot's delta, as a store kept running or replayed from its
    # data dir has): refused too.  Before: the robots found the cells covered, stopped, the run incomplete
    from misc_mapstore.zenoh_cfg import open_session

    s = open_session("client", connect=[ep])
    try:
        s.put(Keys("mix").delta("7"), wire.encode(Delta("7", 1, ((1, 1, 3),))))
        wait_until(lambda: any(r.ok is not None and json.loads(r.ok.payload.to_bytes())["versions"]
                               for r in s.get(Keys("mix").map, timeout=5.0)), 30, what="the store to take the delta")
    finally:
        s.close()
    m = tmp_path / "m.txt"
    m.write_text("#####\n#1..#\n#...#\n#####\n")  # 4 x 5, the store's size
    world2 = procs.start("world2", module_cmd("misc_world.node.cli", "run", "--map", str(m), "--robots", "1",
                                              "--connect", ep, "--run", "mix", "--engine", "grid"))
    assert world2.wait(timeout=60) == 2, procs.log("world2")
    assert procs.log("world2").strip().splitlines()[-1] == (
        "misc-world: the store of run mix holds an earlier run's map (written by 7; the store kept running, or "
        "replayed it from its --data-dir): a new world needs a new run id (--run), or a new store on an empty "
        "--data-dir")


def test_lockstep_puts_the_observations_before_the_tick(system, procs):
    """At each lockstep tick the world puts the observations first and the Tick after them (an agent
    holds its observation without waking and wakes once, for the Tick; docs/protocol.md "The clock"):
    a subscriber to both sees the first observation for t before the first Tick t.  Before, the Tick
    went first (session 11), and each agent woke twice a tick."""
    s = system(ROOMS, robots=2)
    order: list[tuple[str, int]] = []
    lock = threading.Lock()
    s.start_store()
    s.connect()
    rows, cols = s.plan.rows, s.plan.cols

    obs_key, tick_key = s.keys.obs("1"), s.keys.tick

    def on_sample(smp):  # one subscriber for both keys: one callback thread, samples in arrival order
        key = str(smp.key_expr)
        if key not in (obs_key, tick_key):
            return
        data = smp.payload.to_bytes()
        try:
            t = (wire.decode(data, Observation, rows=rows, cols=cols) if key == obs_key
                 else wire.decode(data, Tick, rows=rows, cols=cols)).tick
        except wire.WireError:
            return
        with lock:
            order.append(("obs" if key == obs_key else "tick", t))

    subs = [s.session.declare_subscriber(f"misc/{s.run}/**", on_sample)]
    try:
        s.start_world()
        s.start_agent("1")
        s.start_agent("2")
        rep = s.wait_report(120)
    finally:
        for x in subs:
            x.undeclare()
    assert rep["complete"]
    with lock:
        seen = list(order)
    first: dict[tuple[str, int], int] = {}
    for i, k in enumerate(seen):
        first.setdefault(k, i)
    ticks = sorted(t for kind, t in first if kind == "tick" and t >= 2 and ("obs", t) in first)
    assert len(ticks) > 10, seen[:40]
    late = [t for t in ticks if first[("tick", t)] < first[("obs", t)]]
    assert not late, f"a Tick before its observations at ticks {late[:10]} (of {len(ticks)})"


def test_agent_holds_an_observation_until_the_tick_unless_it_waits_for_one(system, procs):
    """An agent's observation callback (``Agent._on_obs``, a real Zenoh subscription of the agent's
    session) holds the observation without waking the main thread while that thread waits for a Tick
    (``_obs_wake`` false: the lockstep world puts the Tick after the observations, which wakes it once
    for both), and queues a wake-up too while it waits for an observation.  Before, every observation
    was queued, one wake-up of its own."""
    from misc_agent.agent import Agent
    from misc_mapstore.zenoh_cfg import session_config

    s = system(ROOMS, robots=1)
    s.start_store()
    s.connect()
    agent_session = zenoh.open(session_config("client", connect=[s.ep]))
    agent = Agent(agent_session, s.keys, "1", start=None, policy="rejoin")
    agent.rows, agent.cols = s.plan.rows, s.plan.cols  # as its spawn reply sets them
    try:
        agent.declare()
        pub = s.session.declare_publisher(s.keys.obs("1"))
        obs = wire.encode(Observation("1", 5, (1, 1), 1, frozenset(), False, False))
        agent._obs_wake = False
        wait_until(lambda: (pub.put(obs), agent._obs_held)[1], 10, interval=0.2, what="the held observation")
        time.sleep(0.3)  # a wake-up, were one put, would be queued by now
        assert agent.inbox.empty(), "an observation woke the main thread while it waited for a Tick"
        agent._obs_held.clear()
        agent._obs_wake = True
        pub.put(obs)
        kind, data = agent.inbox.get(timeout=10)
        assert (kind, data) == ("obs", None)
        assert list(agent._obs_held) == [obs]
        assert agent._held_obs() is None and not agent._obs_held  # taken in: decoded, kept for its Tick
        assert list(agent.obs_by_tick) == [5]
        pub.undeclare()
    finally:
        agent.close()
        agent_session.close()
