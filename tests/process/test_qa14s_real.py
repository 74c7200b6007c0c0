"""QA session 14 (qa14s), the real mode at scale: real misc-sim runs and parts (store, world,
agents as processes over real Zenoh on 127.0.0.1)."""

from __future__ import annotations

import json
import re
import signal
import sys
from pathlib import Path

import pytest
from conftest import wait_until

BIN = Path(sys.executable).parent


@pytest.mark.timeout(200)
def test_ctrl_c_reports_the_robots_as_they_were_with_the_tick_and_the_summary(procs, tmp_path):
    # before: misc-sim stopped the agents first, so the world, still running, saw every robot's token
    # go and failed them all at the last tick ('lost' events, status 'failed' in the report, the table
    # and the figure), as if the robots had broken; and it printed neither the tick nor the table
    # (the in-process engine prints both: 'interrupted at tick T', robots 'running')
    from misc_world.floorplan import to_ascii
    from misc_world.floorplan.mapgen import office_map

    m = tmp_path / "office.txt"  # 2,300 cells: more than a thousand lockstep ticks for 3 robots
    m.write_text(to_ascii(office_map(60, 60, seed=0), {}) + "\n")
    rep, logs = tmp_path / "r.json", tmp_path / "logs"
    sim = procs.start("sim", [str(BIN / "misc-sim"), "--map", str(m), "--robots", "3", "--report", str(rep),
                              "--world-engine", "grid", "--log-dir", str(logs), "--progress-every", "0"])
    wait_until(lambda: (logs / "world.log").exists() and "starts with 3 robots" in (logs / "world.log").read_text(),
               90, interval=0.1, what="the run to start")
    wait_until(lambda: all((logs / f"agent-{i}.log").exists() and "first plan at tick" in
                           (logs / f"agent-{i}.log").read_text() for i in "123"), 30, interval=0.1,
               what="every robot's first plan")
    sim.send_signal(signal.SIGINT)
    assert sim.wait(60) == 1, procs.log("sim")
    out = procs.log("sim")
    report = json.loads(rep.read_text())
    assert report["interrupted"] is True and report["complete"] is False
    assert {r: v["status"] for r, v in report["robots"].items()} == {"1": "running", "2": "running", "3": "running"}, \
        report["robots"]
    assert not [e for e in report["events"] if e["event"] in ("lost", "failed", "deadline")], report["events"][-5:]
    m = re.search(r"misc-sim: interrupted at tick (\d+); every process stopped, partial report \(incomplete\) in ",
                  out)
    assert m and int(m.group(1)) == report["ticks"], out[-2000:]
    # the summary of what was done, as the in-process engine prints it
    assert re.search(r"│\s+1 │.*│ running\s+│", out) and "complete: NO" in out, out[-3000:]


@pytest.mark.timeout(120)
def test_the_world_says_once_why_it_refused_a_robots_action(system):
    # before: an action the world could not decode (17 planner events, over the codec's limit of 16 then)
    # was only counted; the robot then missed its deadline and the log said no more than that
    import time

    s = system("gates", robots=1, world_args=("--clock", "realtime", "--rtf", "2"))
    s.start_all()
    s.wait_tick(2)
    for _ in range(3):
        s.session.put(s.keys.action("1"), b"\x93\x01\x02")  # a msgpack list where a map belongs
    log = s.procs.log("world")
    end = time.monotonic() + 10
    while "refused" not in log and time.monotonic() < end:
        time.sleep(0.05)
        log = s.procs.log("world")
    lines = [ln for ln in log.splitlines() if "refused" in ln]
    assert len(lines) == 1 and "robot 1: an action on its key was refused (" in lines[0], log[-2000:]
    assert "robot 1 failed" not in log


@pytest.mark.timeout(120)
def test_no_progress_line_older_than_a_kill_line_it_follows(procs, tmp_path):
    # before: the progress line is the world's (put every 0.5 s), so one printed just after 'tick 900: SIGKILL
    # robot 7' could say 'tick 870 ... live 1,3,4,6,7,...': the run seemed to go back, the dead robot live
    from misc_world.floorplan import to_ascii
    from misc_world.floorplan.mapgen import office_map

    m = tmp_path / "office.txt"
    m.write_text(to_ascii(office_map(40, 40, seed=0), {}) + "\n")
    sim = procs.start("sim", [str(BIN / "misc-sim"), "--map", str(m), "--robots", "3", "--world-engine", "grid",
                              "--kill", "1@150", "--kill", "2@300", "--progress-every", "0.02",
                              "--log-dir", str(tmp_path / "logs")])
    assert sim.wait(100) == 0, procs.log("sim")
    out = procs.log("sim").splitlines()
    said = 0
    stale = []
    for ln in out:
        if (k := re.match(r"misc-sim: tick (\d+): SIGKILL robot (\d+)", ln)):
            said = int(k.group(1))
        elif (p := re.match(r"misc-sim: tick (\d+)  covered", ln)) and int(p.group(1)) < said:
            stale.append(ln)
    assert said == 300 and not stale, stale[:5]
