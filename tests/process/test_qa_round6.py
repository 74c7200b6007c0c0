"""QA round 6 of the real, distributed mode: the parts started by hand as a new user would, with the faults
earlier rounds did not try.  Real processes over real Zenoh on 127.0.0.1."""

from __future__ import annotations

import time

from conftest import module_cmd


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
