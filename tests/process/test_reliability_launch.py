"""Issue 11, the launcher and its children: real misc-sim runs (store, world, agents as processes over
real Zenoh on 127.0.0.1).  Item 7: a second misc-agent for a live robot id is refused with one line
(status 2) and the run goes on; item 5: after SIGKILL of misc-sim every child ends (none is left
holding the port)."""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import free_port, pids_of, port_open, processes_with, wait_until

BIN = Path(sys.executable).parent


def pids_with(marker: str) -> list[int]:
    """Live (not zombie) processes whose command line mentions ``marker``."""
    return pids_of(processes_with(marker))


def kill_all(pids: list[int]) -> None:
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.timeout(180)
def test_duplicate_agent_refused_and_children_end_when_misc_sim_is_sigkilled(procs, tmp_path):
    run = f"orphan{os.getpid()}x{free_port()}"
    logs = tmp_path / "logs"
    # realtime at rtf 2 (a tick every 0.25 s): the run lasts minutes, robot 1 is surely live meanwhile
    sim = procs.start("sim", [str(BIN / "misc-sim"), "--map", "paper", "--robots", "2", "--run", run,
                              "--clock", "realtime", "--rtf", "2",
                              "--log-dir", str(logs), "--timeout", "150"])
    try:
        # the run is under way: store, world and both agents are up
        wait_until(lambda: len(pids_with(run)) >= 4 and "has a body" in (logs / "agent-2.log").read_text()
                   if (logs / "agent-2.log").exists() else False, 90, interval=0.2, what="the run to start")
        m = re.search(r"listen=tcp/127\.0\.0\.1:(\d+)", (logs / "mapstore.log").read_text())
        assert m, (logs / "mapstore.log").read_text()
        port = int(m.group(1))
        children = [p for p in pids_with(run) if p != sim.pid]
        assert len(children) >= 4, children
        # item 7: robot 1 is live; a second agent for it is refused, naming why
        dup = subprocess.run([str(BIN / "misc-agent"), "--connect", f"tcp/127.0.0.1:{port}", "--run", run,
                              "--robot", "1"], capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
        assert dup.returncode == 2, dup.stdout + dup.stderr
        err = [ln for ln in dup.stderr.splitlines() if ln.startswith("misc-agent")]
        assert len(err) == 1 and "robot 1 is already running" in err[0], dup.stderr
        assert sim.poll() is None and "robot 1 failed" not in (logs / "world.log").read_text()
        os.kill(sim.pid, signal.SIGKILL)
        sim.wait(10)
        wait_until(lambda: not pids_with(run), 30, interval=0.2, what="every child of the killed misc-sim to end")
        assert not port_open(port), "the store still holds the port"
    finally:
        kill_all(pids_with(run))


def _stored_grid(data_dir: Path, rows: int, cols: int):
    """The map a store would start from on ``data_dir``: its snapshot, then every logged delta."""
    from misc_mapstore.protocol.lattice import Grid
    from misc_mapstore.store.persist import recover

    rec = recover(str(data_dir), rows, cols)
    grid = Grid(rows, cols, rec.snapshot.cells if rec.snapshot is not None else None)
    for d in rec.deltas:
        grid.apply(d.cells)
    return grid


@pytest.mark.timeout(180)
def test_a_store_sigkilled_mid_run_is_started_again_and_no_cell_is_lost(procs, tmp_path):
    # before: misc-sim went on with its store dead (the router inside it gone): the robots stalled, the
    # progress line froze and the run ended only on --timeout
    from misc_mapstore.protocol.lattice import COVERED

    run = f"storekill{os.getpid()}x{free_port()}"
    logs, data = tmp_path / "logs", tmp_path / "data"
    report = tmp_path / "r.json"
    # (the grid engine in the world process: the store does not care, and the run starts sooner)
    sim = procs.start("sim", [str(BIN / "misc-sim"), "--map", "paper", "--robots", "3", "--run", run,
                              "--world-engine", "grid", "--log-dir", str(logs), "--data-dir", str(data),
                              "--report", str(report), "--timeout", "150"])
    try:
        def bodies() -> bool:
            return all((logs / f"agent-{i}.log").exists() and "has a body" in (logs / f"agent-{i}.log").read_text()
                       for i in "123")
        wait_until(bodies, 90, interval=0.05, what="the three robots to have bodies")
        store = [p for p in pids_with(run) if "misc_world.launch.mapstore" in Path(f"/proc/{p}/cmdline").read_text()]
        assert len(store) == 1, processes_with(run)
        time.sleep(0.5)  # some ticks in: the store holds deltas, and more are to come
        os.kill(store[0], signal.SIGKILL)
        assert sim.wait(150) == 0, procs.log("sim")
        out = procs.log("sim")
        assert "the store exited (-9) at tick" in out and "the store is back" in out, out
        rep = json.loads(report.read_text())
        assert rep["complete"]
        # no cell lost: every cell a robot entered is COVERED in what the store kept
        grid = _stored_grid(data, rep["grid"]["rows"], rep["grid"]["cols"])
        entered = {tuple(c) for r in rep["robots"].values() for c in r["path"]}
        lost = [c for c in entered if grid.get(*c) != COVERED]
        assert not lost, lost[:10]
    finally:
        kill_all(pids_with(run))


def test_ctrl_c_on_the_grid_engine_ends_with_one_line_and_a_partial_report(procs, tmp_path):
    # before: a KeyboardInterrupt traceback, status 130 and no report; and no progress line on a run
    # that takes minutes.  An office-like map (rooms and doors: robots that feel walls and meet, several
    # seconds of run); an open map is covered in well under a second since runs straight on are
    # advanced at once (FastForward, Planner.fast_run), before the first progress line
    from misc_world.floorplan import to_ascii
    from misc_world.floorplan.mapgen import office_map

    m = tmp_path / "office.txt"
    m.write_text(to_ascii(office_map(200, 200, seed=0), {}) + "\n")
    report = tmp_path / "r.json"
    sim = procs.start("sim", [str(BIN / "misc-sim"), "--engine", "grid", "--map", str(m), "--robots", "4",
                              "--report", str(report), "--progress-every", "0.5"])
    procs.wait_line(sim, r"misc-sim: tick \d+  covered \d+/\d+", timeout=60)  # a progress line
    os.kill(sim.pid, signal.SIGINT)
    assert sim.wait(30) == 1
    out = procs.log("sim")
    assert "Traceback" not in out and "KeyboardInterrupt" not in out, out[-2000:]
    assert re.search(r"misc-sim: interrupted at tick \d+; partial report \(incomplete\) in ", out), out[-2000:]
    rep = json.loads(report.read_text())
    assert rep["interrupted"] and not rep["complete"] and 0 < rep["covered_cells"] < rep["coverable_cells"]


def test_a_data_dir_holding_an_earlier_runs_map_is_refused(tmp_path):
    # before: the store started from the earlier run's map, the robot found every cell covered and
    # stopped at once: 0 moves, 'coverage incomplete', status 1, nothing said about why
    m = tmp_path / "m.txt"
    m.write_text("#####\n#1..#\n#...#\n#####\n")
    data = tmp_path / "data"
    cmd = [str(BIN / "misc-sim"), "--map", str(m), "--robots", "1", "--world-engine", "grid", "--data-dir",
           str(data), "--quiet"]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert first.returncode == 0, first.stderr
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert again.returncode == 2, again.stdout + again.stderr
    assert again.stderr.strip().startswith(f"misc-sim: --data-dir {data} holds a store's map already ("), again.stderr
    assert len(again.stderr.strip().splitlines()) == 1


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def test_ctrl_c_while_a_large_plan_loads_is_one_line(procs, tmp_path):
    # before: a KeyboardInterrupt traceback out of the ground truth's numpy code, status 130
    # (the paper plan with robots of 0.2: 3150 x 4050 cells, about 7 s of CPU of ground truth before any run;
    # robots of 1, 630 x 810 cells, took tens of seconds before the ground truth measured each wall only
    # near it, and now under 3 s, so the Ctrl-C came after the run had started)
    sim = procs.start("sim", [str(BIN / "misc-sim"), "--engine", "grid", "--map", "paper", "--robot-diameter", "0.2",
                              "--robots", "2"])
    wait_until(lambda: _cpu_seconds(sim.pid) > 3.0, 60, interval=0.1, what="misc-sim to be loading the plan")
    os.kill(sim.pid, signal.SIGINT)
    assert sim.wait(30) == 1
    out = procs.log("sim")
    assert out.strip() == "misc-sim: interrupted while loading paper", out[-2000:]


def test_misc_sim_says_where_misc_ctl_finds_its_run(procs, tmp_path):
    # before: misc-sim printed neither its run id nor its store's endpoint, so misc-ctl could not be
    # pointed at a running misc-sim unless --listen and --run had been given
    sim = procs.start("sim", [str(BIN / "misc-sim"), "--map", "gates", "--robots", "2", "--world-engine", "grid",
                              "--clock", "realtime", "--rtf", "1", "--progress-every", "0"])
    line = procs.wait_line(sim, r"misc-sim: run \S+, store and router at tcp/127\.0\.0\.1:\d+ ", timeout=60).string
    m = re.search(r"misc-ctl --connect (\S+) --run (\S+) status", line)
    assert m, line
    def status():  # the line comes once the store is up; the world may still be starting (status 3)
        return subprocess.run([str(BIN / "misc-ctl"), "--connect", m.group(1), "--run", m.group(2), "--timeout",
                               "2", "status"], capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)

    ctl = status()
    end = time.monotonic() + 30
    while ctl.returncode == 3 and time.monotonic() < end:
        ctl = status()
    assert ctl.returncode == 0, ctl.stdout + ctl.stderr
    assert json.loads(ctl.stdout)["ok"]
    os.kill(sim.pid, signal.SIGINT)
    assert sim.wait(30) == 1
