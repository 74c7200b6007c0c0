"""Direct links (``misc-sim --direct-links``): the world a Zenoh peer listening on a 127.0.0.1 port of
its own and linked to the store's router, agents peers linked to both, so a tick's observations, Tick and
actions need not pass the router; a robot started by hand with only ``--connect ROUTER`` (a client) is in
the same run.  Real processes over real Zenoh on 127.0.0.1."""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

import pytest
from conftest import free_port, pids_of, processes_with, wait_until

BIN = Path(sys.executable).parent


@pytest.mark.timeout(150)
def test_direct_links_with_a_router_client_robot_survive_the_store_router_killed_and_restarted(system, procs, tmp_path):
    # before: a peer world never watched its router (only a client did), so with the store's router gone it
    # ticked on, and a peer agent linked to the world took that link for its router's and never re-synced
    wep = f"tcp/127.0.0.1:{free_port()}"
    s = system("pillars", robots=3, data_dir=tmp_path / "data", world_args=("--mode", "peer", "--listen", wep))
    s.start_store()
    s.connect()
    s.start_world()
    s.start_agent("1", "--mode", "peer", "--connect", wep)
    s.start_agent("2", "--mode", "peer", "--connect", wep)
    s.start_agent("3")  # a client of the router only, as a robot started by hand on another machine
    s.wait_tick(40)
    before = s.snapshot()
    os.kill(s.store.pid, signal.SIGKILL)
    s.store.wait(timeout=10)
    wait_until(lambda: "router link down at tick" in procs.log("world"), 20, what="the world to see its router gone")
    for rid in ("1", "2"):
        wait_until(lambda rid=rid: "router link down" in procs.log(f"agent-{rid}"), 20,
                   what=f"agent {rid} to see its router gone")
    time.sleep(0.3)
    s.start_store()
    for rid in ("1", "2"):
        wait_until(lambda rid=rid: "link back, re-syncing" in procs.log(f"agent-{rid}"), 30,
                   what=f"agent {rid} to re-sync with the restarted store")
    rep = s.wait_report(120)
    assert rep["complete"], rep["uncovered"]
    assert all(r["status"] != "failed" for r in rep["robots"].values()), rep["events"]
    assert (s.snapshot() >= before).all()
    assert all(p.poll() in (None, 0) for p in s.agents.values())


def _cmdlines(marker: str, what: str) -> list[str]:
    """The whole command lines of the live processes that mention both ``marker`` and ``what``."""
    out = []
    for pid in pids_of(processes_with(marker)):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if what in cmd:
            out.append(cmd)
    return out


@pytest.mark.timeout(120)
def test_misc_sim_links_world_and_agents_directly_when_told_to(procs, tmp_path):
    reports = {}
    for flag in ("--direct-links", ""):
        run = f"direct{os.getpid()}x{free_port()}"
        report = tmp_path / f"r{flag}.json"
        sim = procs.start(f"sim{flag}", [str(BIN / "misc-sim"), "--map", "paper", "--robots", "2", "--run", run,
                                         "--world-engine", "grid", "--report", str(report), "--quiet",
                                         *([flag] if flag else [])])
        # (the lockstep paper run lasts a few seconds: its processes are there to look at)
        agents = wait_until(lambda run=run: len(_cmdlines(run, "misc_agent")) == 2 and _cmdlines(run, "misc_agent"),
                            60, interval=0.02, what="two agent processes")
        world = wait_until(lambda run=run: _cmdlines(run, "misc_world.node.cli"), 30, interval=0.02,
                           what="the world process")
        if not flag:
            assert "--mode peer" not in world[0] and all("--mode peer" not in a for a in agents), (world, agents)
        else:
            assert "--mode peer --listen tcp/127.0.0.1:" in world[0], world
            wep = world[0].split("--listen ", 1)[1].split()[0]
            assert all(f"--mode peer --connect {wep} --connect tcp/127.0.0.1:" in a for a in agents), (wep, agents)
        assert sim.wait(90) == 0, procs.log(f"sim{flag}")
        reports[flag] = json.loads(report.read_text())
    a, b = reports["--direct-links"], reports[""]
    assert a["complete"] and b["complete"]  # and the same decisions (lockstep): the links change no path
    assert {r: v["path"] for r, v in a["robots"].items()} == {r: v["path"] for r, v in b["robots"].items()}
