"""QA round 5: what a new user meets running the real processes (README and --help only), each a defect
found by trying it, with the behaviour it has now."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time

import pytest
from conftest import MAPS, ROOT, module_cmd

from misc_mapstore.replica import MapClient

PROGRAMS = {  # each program's command, with what it needs besides the endpoint
    "misc-agent": ("misc_agent.agent", ["--robot", "1", "--spawn-timeout", "1"]),
    "misc-ctl status": ("misc_world.launch.ctl", ["status", "--timeout", "1"]),
    "misc-world run": ("misc_world.node.cli", ["run", "--map", "pillars", "--connect-timeout", "1"]),
    "misc-mapstore": ("misc_world.launch.mapstore", ["--map", "pillars"]),
    "misc-ros2": ("misc_world.ros2.node", ["--map", "pillars", "--timeout", "1"]),
}


def test_a_malformed_zenoh_endpoint_is_one_line_and_status_2_in_every_program(procs):
    # before: --connect garbage was a Zenoh traceback (Json5Err ... endpoint.rs:615, status 1) in misc-agent,
    # misc-ctl, misc-world run and misc-ros2 (misc-mapstore: status 2 with Zenoh's raw Json5Err); a port that
    # is no port (tcp/127.0.0.1:74470, :x) had the program wait its whole timeout for a router that cannot be
    cases = [("--connect", "garbage", "expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"),
             ("--listen", "tcp/127.0.0.1:74470", "tcp/ needs HOST:PORT (a port 0-65535)"),
             ("--connect", "tcp/localhost:x", "tcp/ needs HOST:PORT (a port 0-65535)")]
    started = []
    for prog, (module, extra) in PROGRAMS.items():
        for i, (opt, ep, why) in enumerate(cases):
            name = f"{prog.replace(' ', '-')}-{i}"
            started.append((name, prog, opt, ep, why, procs.start(name, module_cmd(module, *extra, opt, ep))))
    for name, prog, opt, ep, why, p in started:
        assert p.wait(timeout=60) == 2, (name, procs.log(name))
        lines = procs.log(name).strip().splitlines()
        assert lines == [f"{prog}: error: argument {opt}: bad endpoint {ep!r}: {why}" +
                         (", e.g. tcp/127.0.0.1:7447" if "HOST:PORT" in why else "") + " (see --help)"], lines



def test_ctl_watch_of_a_bad_key_expression_says_why_without_zenoh_source_paths(procs):
    # before: "... leading and trailing slashes at /root/.cargo/git/checkouts/zenoh-.../borrowed.rs:777."
    p = procs.start("watch", module_cmd("misc_world.launch.ctl", "watch", "misc/demo/**/", "--seconds", "1"))
    assert p.wait(timeout=30) == 2
    assert procs.log("watch").strip().splitlines() == [
        "misc-ctl: error: bad key expression 'misc/demo/**/': Invalid Key Expr `misc/demo/**/`: empty chunks are "
        "forbidden, as well as leading and trailing slashes (see --help)"]


def test_a_zenoh_config_file_that_is_missing_is_one_line_without_zenoh_source_paths(procs, tmp_path):
    # before: "... No such file or directory (os error 2) at /root/.cargo/git/checkouts/zenoh-.../lib.rs:1507."
    missing = tmp_path / "none.json5"
    p = procs.start("agent", module_cmd("misc_agent.agent", "--robot", "1", "--zenoh-config", str(missing)))
    assert p.wait(timeout=30) == 2
    assert procs.log("agent").strip().splitlines() == [
        f"misc-agent: cannot load zenoh config {missing}: No such file or directory (os error 2)"]

def run_with_its_reader_gone(cmd: list[str], timeout: float = 120) -> int:
    """Run ``cmd`` with stdout and stderr a pipe whose reader is gone before the first line (every write
    meets EPIPE, as under ``| head`` once head has ended); its exit status."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    p = subprocess.Popen(cmd, stdout=write_end, stderr=write_end, stdin=subprocess.DEVNULL, cwd=ROOT,
                         start_new_session=True)
    os.close(write_end)
    try:
        return p.wait(timeout=timeout)
    finally:
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.pid, signal.SIGKILL)
            p.wait(timeout=10)


@pytest.mark.parametrize("engine", ["grid", "physics"])
def test_misc_sim_whose_reader_goes_away_still_runs_to_the_end_and_writes_its_report(engine, tmp_path):
    # misc-sim ... | head -1.  Before: the distributed run ended at its next progress line with a
    # BrokenPipeError traceback (every process stopped, status 1, no report); the grid engine at its summary
    # table, in silence (rich's status 1), with no report and no figure
    report, figure = tmp_path / "r.json", tmp_path / "r.png"
    cmd = module_cmd("misc_world.launch.sim", "--map", str(MAPS / "rooms.txt"), "--robots", "2", "--engine", engine,
                     "--report", str(report), "--figure", str(figure), "--progress-every", "0.01",
                     "--log-dir", str(tmp_path / "logs"), "--timeout", "100")
    assert run_with_its_reader_gone(cmd) == 0
    rep = json.loads(report.read_text())
    assert rep["complete"] and rep["covered_cells"] == rep["coverable_cells"], rep
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_misc_bench_whose_reader_goes_away_still_writes_its_json(tmp_path):
    # before: misc-bench team ... | head -1 ended in silence with status 1 and no --json; misc-bench --help | head
    # with a BrokenPipeError traceback
    out = tmp_path / "b.json"
    cmd = module_cmd("misc_world.bench.main", "team", "--quick", "--robots", "1", "--random", "1", "--maps", "none",
                     "--no-offline", "--jobs", "1", "--json", str(out))
    assert run_with_its_reader_gone(cmd) == 0
    assert json.loads(out.read_text())
    assert run_with_its_reader_gone(module_cmd("misc_world.bench.main", "--help")) == 0


def test_a_store_started_again_without_its_data_dir_on_a_run_under_way_says_its_map_lacks_the_earlier_cells(
        system, procs, tmp_path):
    # README "The parts": a store without --data-dir, SIGKILLed mid-run and started again.  Before: the new
    # store served 679 covered cells of a complete run's 1119 (the robots had deleted the deltas the first
    # store acknowledged; robot 1 was dead), without a word.  Now one warning line names what it lacks;
    # with the first store's --data-dir it lacks nothing and says nothing
    s = system("pillars", robots=1, world_args=("--clock", "realtime", "--rtf", "10"))
    s.start_all()
    s.wait_tick(6, timeout=60)
    # the agent forgets its deltas once the store has acknowledged them, at its re-syncs 1 s and 3 s after it
    # saw the store (MapClient.FOLLOW_UP_S); deltas not yet acknowledged it puts again, and nothing is lost
    time.sleep(sum(MapClient.FOLLOW_UP_S) + 0.5)
    assert s.tick < 200, "the run is nearly over: the test needs it going on"
    os.kill(s.store.pid, signal.SIGKILL)
    s.store.wait(timeout=10)
    s.start_store()
    line = procs.wait_line(s.store, r"misc-mapstore: warning", timeout=30).string
    assert line.startswith(f"misc-mapstore: warning: run {s.run} was under way when this store started with an "
                           "empty map (no --data-dir, or not the first store's): robot 1's deltas 1-"), line
    assert line.endswith("start it again with the same --data-dir"), line
    assert len(procs.log("store2").splitlines()) == 2, procs.log("store2")  # ready, the warning


@pytest.mark.slow  # (about 10 s: it waits out the store's check window; the unit test covers the replay)
def test_a_store_started_again_on_its_data_dir_lacks_nothing_and_warns_of_nothing(system, procs, tmp_path):
    s = system("pillars", robots=1, data_dir=tmp_path / "data", world_args=("--clock", "realtime", "--rtf", "10"))
    s.start_all()
    s.wait_tick(6, timeout=60)
    os.kill(s.store.pid, signal.SIGKILL)
    s.store.wait(timeout=10)
    s.start_store()
    from misc_mapstore.store.service import LOST_HISTORY_S

    s.wait_tick(s.tick + 1, timeout=60)  # the run goes on with the new store
    time.sleep(LOST_HISTORY_S[0] + 1.5)
    assert "warning" not in procs.log("store2"), procs.log("store2")


def test_an_incomplete_run_says_when_its_uncovered_cells_lie_where_no_survivor_can_drive(procs, tmp_path):
    # two rooms no door joins, robot 1 killed in its room at tick 3.  Before: "complete: NO" and the first
    # uncovered cells, which read as the planner's fault; the README says such a run is incomplete
    plan = tmp_path / "two.txt"
    plan.write_text("#########\n#1..#...#\n#...#...#\n#...#..2#\n#########\n")
    p = procs.start("sim", module_cmd("misc_world.launch.sim", "--engine", "grid", "--map", str(plan), "--robots", "2",
                                      "--kill", "1@3"))
    assert p.wait(timeout=60) == 1
    lines = procs.log("sim").splitlines()
    i = next(i for i, line in enumerate(lines) if line.startswith("uncovered cells: "))
    n = int(lines[i].split()[2].rstrip(","))
    assert 0 < n < 9, lines[i]
    assert lines[i + 1] == (f"all {n} lie where no surviving robot can drive: the robots that could reach them failed "
                            "(a region is covered only while one of its robots survives)"), lines
    # cut short by --max-ticks instead, with both robots alive: nothing of the kind is said
    p = procs.start("sim2", module_cmd("misc_world.launch.sim", "--engine", "grid", "--map", str(plan), "--robots",
                                       "2", "--max-ticks", "3"))
    assert p.wait(timeout=60) == 1
    assert "uncovered cells: " in procs.log("sim2") and "surviving" not in procs.log("sim2"), procs.log("sim2")


def test_ctl_on_a_run_with_no_world_names_the_runs_whose_world_is_there(system, procs):
    # a --run typo.  Before: only "misc-ctl: no answer from the world of run 'typo'" (misc-agent names them)
    s = system("pillars", robots=2)  # the world waits for its 2 robots: no agent needed
    s.start_store()
    s.connect()
    s.start_world()
    p = procs.start("ctl-typo", module_cmd("misc_world.launch.ctl", "--connect", s.ep, "--run", "typo", "status"))
    assert p.wait(timeout=30) == 3
    assert procs.log("ctl-typo").strip().splitlines() == [
        f"misc-ctl: no answer from the world of run 'typo': no world on run typo, but this router has the world of "
        f"run {s.run}: check --run"]


def test_misc_ros2_with_no_router_waits_no_longer_than_its_timeout_and_says_so_in_two_lines(procs, port):
    # before: 20 s whatever --timeout, in silence, then "misc-ros2: cannot open a zenoh session: cannot open zenoh
    # session: ..."
    ep = f"tcp/127.0.0.1:{port}"
    p = procs.start("ros2", module_cmd("misc_world.ros2.node", "--connect", ep, "--map", "pillars", "--timeout", "1"))
    assert p.wait(timeout=60) == 1
    lines = procs.log("ros2").strip().splitlines()
    assert lines[0] == f"misc-ros2: no router at {ep} yet; trying for up to 1 s (--timeout)", lines
    assert lines[1].startswith(f"misc-ros2: cannot reach zenoh at {ep}: cannot open zenoh session: "), lines
    assert len(lines) == 2, lines
