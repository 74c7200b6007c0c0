"""QA round 6 of the real, distributed mode: the parts started by hand as a new user would, with the faults
earlier rounds did not try.  Real processes over real Zenoh on 127.0.0.1."""

from __future__ import annotations

import time

from conftest import module_cmd, wait_until


def _store(procs, ep: str, run: str, map_spec: str = "tee1", name: str = "store"):
    p = procs.start(name, module_cmd("misc_world.launch.mapstore", "--listen", ep, "--run", run, "--map", map_spec))
    procs.wait_line(p, r"misc-mapstore: ready", timeout=60)
    return p


def test_a_second_world_started_while_the_first_looks_for_its_store_is_refused(procs, port, tmp_path):
    # a router with no store on the run (the store of another run here): the first world waits up to 2 s for
    # a store's token before it declares its own; before, a second world started in that time found no world
    # token either, and both ran the run, giving robot 1 a body each (one world reported it done, the other
    # lost, one run complete and the other not)
    ep, run = f"tcp/127.0.0.1:{port}", f"w{port}"
    _store(procs, ep, f"other{port}")
    world = ["misc_world.node.cli", "run", "--map", "tee1", "--robots", "1", "--connect", ep, "--run", run,
             "--engine", "grid"]
    w1 = procs.start("world1", module_cmd(*world, "--report", str(tmp_path / "r1.json")))
    time.sleep(1.0)  # the first is in its wait for the store (STORE_WAIT_S, 2 s)
    w2 = procs.start("world2", module_cmd(*world, "--report", str(tmp_path / "r2.json")))
    assert w2.wait(timeout=20) == 2, procs.log("world2")
    assert f"run {run} already has a world (liveliness token misc/{run}/world is up)" in procs.log("world2")
    assert w1.poll() is None, procs.log("world1")


def test_an_agent_no_world_answers_says_so_while_it_waits_not_only_at_its_spawn_timeout(procs, port):
    # README's parts, an agent started after the run was over (or on a --run with no world): before, it said
    # nothing for the whole --spawn-timeout (30 s by default), then one line; a user saw a hang
    ep, run = f"tcp/127.0.0.1:{port}", f"late{port}"
    _store(procs, ep, run)
    a = procs.start("agent", module_cmd("misc_agent.agent", "--connect", ep, "--run", run, "--robot", "1",
                                        "--spawn-timeout", "4"))
    assert a.wait(timeout=60) == 3, procs.log("agent")
    lines = procs.log("agent").strip().splitlines()
    assert len(lines) == 2, lines
    assert lines[0] == (f"misc-agent 1: no world has answered the spawn request yet; asking for up to 4 s "
                        f"(--spawn-timeout); no world on run {run} (start misc-world run --run {run})"), lines
    assert lines[1].startswith("misc-agent 1: the world did not answer the spawn request within 4 s"), lines


def test_an_agent_that_dies_before_the_run_starts_may_join_again_and_is_not_counted_until_then(system, procs):
    # --robots 2, robot 1's agent SIGKILLed while the world waits for robot 2, then started again (by hand, or
    # by systemd's Restart=on-failure): before, robot 1 was failed for good at tick 0 and still counted as
    # joined, its new agent refused ("already joined this run (status failed) and cannot rejoin", exit 4, which
    # systemd does not restart), and the run started without it as soon as robot 2 came
    s = system("tee1", robots=2)
    s.start_store()
    s.connect()
    s.start_world()
    first = s.start_agent("1")
    procs.wait_line(s.world, r"robot 1 joined at", timeout=60)
    first.kill()
    first.wait(timeout=10)
    procs.wait_line(s.world, r"robot 1 (failed|lost) \(its liveliness token went away\)", timeout=60)
    s.start_agent("2")
    procs.wait_line(s.world, r"robot 2 joined at", timeout=60)
    assert s.ctl("status")["started"] is False  # robot 1 is not in: the run waits for it
    again = s.procs.start("agent-1b", module_cmd("misc_agent.agent", "--connect", s.ep, "--run", s.run,
                                                 "--robot", "1"))
    assert again.wait(timeout=120) == 0, procs.log("agent-1b")
    assert s.world.wait(timeout=60) == 0, procs.log("world")
    report = s.wait_report(10)
    assert report["complete"] is True
    assert report["robots"]["1"]["status"] == "done" and report["robots"]["1"]["moves"] > 0, report["robots"]


def test_an_agent_frozen_before_the_run_starts_and_thawed_is_in_the_run(system, procs):
    # the other side of the test above: robot 1's agent SIGSTOPped past its lease while the world waits for
    # robot 2, then SIGCONT: its token comes back and it is in the run (a frozen agent asks for nothing
    # until a tick says it failed: were it held out of the K, the run would wait for it for ever)
    import os
    import signal

    s = system("tee1", robots=2)
    s.start_store()
    s.connect()
    s.start_world()
    first = s.start_agent("1")
    procs.wait_line(s.world, r"robot 1 joined at", timeout=60)
    os.kill(first.pid, signal.SIGSTOP)
    procs.wait_line(s.world, r"robot 1 (failed|lost) \(its liveliness token went away\)", timeout=60)
    os.kill(first.pid, signal.SIGCONT)
    procs.wait_line(s.world, r"robot 1 rejoined at", timeout=60)
    s.start_agent("2")
    assert s.world.wait(timeout=120) == 0, procs.log("world")
    assert first.wait(timeout=60) == 0, procs.log("agent-1")
    report = s.wait_report(10)
    assert report["complete"] is True and report["robots"]["1"]["status"] == "done", report["robots"]


def test_misc_sim_stops_when_an_agent_dies_with_its_body_before_the_run_starts(system, procs, tmp_path):
    # the world holds a robot lost before the start out of --robots K until its agent is back (above): misc-sim,
    # which starts no agent again, would wait for it until --timeout (600 s); it stops at once instead, as for
    # an agent that dies before its body (misc_world.launch.sim.Processes.died_at_startup)
    import os
    import signal
    import sys
    from pathlib import Path

    from misc_world.launch.sim import Processes

    s = system("tee1", robots=2)
    s.start_store()
    s.connect()
    s.start_world()
    kids = Processes(tmp_path)
    agent = kids.start("agent-1", [str(Path(sys.executable).parent / "misc-agent"), "--connect", s.ep, "--run", s.run,
                                   "--robot", "1"])
    try:
        wait_until(lambda: "has a body" in (tmp_path / "agent-1.log").read_text(errors="replace"), 60,
                   what="robot 1's body")
        assert kids.died_at_startup(killed=set()) is None  # alive, waiting for the start
        os.kill(agent.pid, signal.SIGKILL)
        agent.wait(timeout=10)
        why = kids.died_at_startup(killed=set())
        assert why is not None and why.startswith("robot 1's misc-agent exited (-9) with its body, before its "
                                                  "first plan: "), why
        assert kids.died_at_startup(killed={"agent-1"}) is None  # a scheduled --kill is no death at start-up
        assert kids.died_at_startup(killed=set(), started=True) is None  # once the run is under way: failed
    finally:
        if agent.poll() is None:
            agent.kill()
            agent.wait(timeout=10)
