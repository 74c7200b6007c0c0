"""Rerun across the processes of a distributed run: every process logs into one recording.

A real ``misc-sim --world-engine grid --rrd DIR/run-{process}.rrd`` run (mapstore, world and one agent
process per robot over Zenoh on 127.0.0.1) is read back with ``misc_mapstore.viz.stream.read_rrd``: each
process wrote its own file, all with the run id as recording id and the application id ``misc``; the
world's holds every robot's entities and the coverage the report gives; each agent's holds its phase,
GATE cells, route goal and the planner events the world recorded for it; the store's last map image is
the store's grid (its ``--data-dir`` read back after the run) and the world's last map.  Plus the
options misc-sim gives each child, and that a process without a viewer option never imports Rerun.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import ROOT, module_cmd, port_open, wait_until

from misc_mapstore.protocol.lattice import COVERED
from misc_mapstore.store.service import MapStore
from misc_mapstore.viz.options import add_viewer_args, child_viewer_argv
from misc_mapstore.viz.stream import last_component, last_map, last_scalar, read_rrd, recordings

GATES = "gates"  # built-in 19 x 31, four rooms, about 270 ticks with 3 robots: GATE cells set and closed
ROBOT_PARTS = ("disc", "heading", "trajectory", "target", "phase")
PLANNER_EVENTS = ("hand-over", "gate-set", "gate-closed")


def _texts(rows) -> list[tuple[int, str]]:
    return [(r.tick, t) for r in rows for t in r.components.get("TextLog:text", [])]


def _boxes(rows) -> list[tuple[int, set[tuple[int, int]]]]:
    """(tick, cells) of each timed Boxes2D row of a cell overlay logged with cell size ``s``."""
    out = []
    for r in rows:
        if r.tick is None:
            continue
        centres = r.components.get("Boxes2D:centers", [])
        out.append((r.tick, {tuple(c) for c in centres}))
    return out


@pytest.fixture(scope="module")
def distributed_run(tmp_path_factory):
    """One misc-sim run, every process recording to its own .rrd; its files, report and store grid."""
    tmp = tmp_path_factory.mktemp("vizdist")
    run = f"vizd-{int(time.time() * 1000) % 10**9}"
    report = tmp / "report.json"
    data = tmp / "store"
    cmd = module_cmd("misc_world.launch.sim", "--map", GATES, "--robots", "3", "--world-engine", "grid", "--run", run,
                     "--rrd", str(tmp / "run-{process}.rrd"), "--data-dir", str(data), "--report", str(report),
                     "--log-dir", str(tmp / "logs"), "--timeout", "120", "--quiet")
    # misc-sim stops every process it started by pid (also on failure); the timeout bounds it
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    rep = json.loads(report.read_text())
    rows, cols = rep["grid"]["rows"], rep["grid"]["cols"]
    store = MapStore(rows, cols, str(data))  # the store's persisted map, as it acknowledged it
    try:
        grid = store.snapshot().array().copy()
    finally:
        store.close()
    return {"dir": tmp, "run": run, "report": rep, "store_grid": grid}


def test_every_process_wrote_one_recording(distributed_run):
    d, run, rep = distributed_run["dir"], distributed_run["run"], distributed_run["report"]
    names = ["world", "store", *(f"agent-{r}" for r in rep["robots"])]
    assert sorted(p.name for p in d.glob("run-*.rrd")) == sorted(f"run-{n}.rrd" for n in names)
    for n in names:
        assert recordings(d / f"run-{n}.rrd") == [("misc", run)], n


def test_world_recording_has_every_robot_and_the_reports_coverage(distributed_run):
    d, rep = distributed_run["dir"], distributed_run["report"]
    w = read_rrd(d / "run-world.rrd")
    for path in ("world/plan", "world/map", "events", "metrics/coverage", "metrics/repetition"):
        assert w.get(path), path
    for rid in rep["robots"]:
        for part in ROBOT_PARTS:
            assert w.get(f"world/robots/{rid}/{part}"), (rid, part)
        assert w.get(f"metrics/moves/{rid}"), rid
        assert last_scalar(w, f"metrics/moves/{rid}") == rep["robots"][rid]["moves"]
        # the label above the robot: the phase its actions announced (the world has no planner)
        labels = {r.components["Points2D:labels"][0] for r in w[f"world/robots/{rid}/phase"]
                  if "Points2D:labels" in r.components}
        assert f"{rid}: running" not in labels and f"{rid}: boundary" in labels, (rid, sorted(labels))
        # the final trajectory runs through the robot's whole path (cell centres, as corners)
        s = rep["grid"]["cell_size"]
        pts = np.asarray(last_component(w[f"world/robots/{rid}/trajectory"], "LineStrips2D:strips")[0])
        path = rep["robots"][rid]["path"]
        assert tuple(pts[0]) == ((path[0][1] + 0.5) * s, (path[0][0] + 0.5) * s)
        assert tuple(pts[-1]) == ((path[-1][1] + 0.5) * s, (path[-1][0] + 0.5) * s)
    cov = rep["covered_cells"] / rep["coverable_cells"]
    assert last_scalar(w, "metrics/coverage") == pytest.approx(cov, abs=1e-12)
    assert last_scalar(w, "metrics/repetition") == pytest.approx(rep["repetition_rate"], abs=5e-7)  # rounded to 6 digits
    texts = [t for _, t in _texts(w["events"])]
    assert any(t.startswith("gate-set robot") for t in texts), texts


def test_agent_recordings_hold_phase_gates_goal_and_the_planner_events(distributed_run):
    d, rep = distributed_run["dir"], distributed_run["report"]
    s = rep["grid"]["cell_size"]
    for rid, robot in rep["robots"].items():
        a = read_rrd(d / f"run-agent-{rid}.rrd")
        for path in (f"agents/{rid}/phase", f"agents/{rid}/log", f"world/gates/{rid}", f"world/robots/{rid}/goal"):
            assert a.get(path), (rid, path)
        assert not any(k.startswith(("world/robots/" + rid + "/disc", "world/map", "metrics", "events"))
                       for k in a), sorted(a)  # nothing the world logs
        phases = _texts(a[f"agents/{rid}/phase"])
        assert phases[0][0] == 0 and phases[-1][1] == robot["status"] == "done", phases
        assert all(p1 != p2 for (_, p1), (_, p2) in zip(phases, phases[1:], strict=False))  # one row per change
        log = _texts(a[f"agents/{rid}/log"])
        assert log[-1][1].startswith("end: done"), log
        # the planner events this agent logged are the ones the world recorded for it, at the same ticks
        mine = [(t, x) for t, x in log if x.split(" ", 1)[0] in PLANNER_EVENTS]
        world = [(e["tick"], e["event"] + (f" {e['cell'][0]},{e['cell'][1]}" if "cell" in e else ""))
                 for e in rep["events"] if e.get("robot") == rid and e["event"] in PLANNER_EVENTS]
        assert mine == world, (rid, mine, world)
        # every GATE cell it set shows in its overlay from that tick on
        overlays = _boxes(a[f"world/gates/{rid}"])
        assert overlays[0][0] == 0
        for tick, text in world:
            if text.startswith("gate-set"):
                r, c = map(int, text.split(" ")[1].split(","))
                centre = ((c + 0.5) * s, (r + 0.5) * s)
                shown = [cells for t, cells in overlays if t == tick]
                assert shown and centre in shown[-1], (rid, tick, text)


def test_store_map_last_frame_is_the_stores_grid(distributed_run):
    d, rep, grid = distributed_run["dir"], distributed_run["report"], distributed_run["store_grid"]
    st = read_rrd(d / "run-store.rrd")
    assert np.array_equal(last_map(st, "store/map"), grid)
    # ... which is the world's final map too (it syncs with the store before its last frame)
    assert np.array_equal(last_map(read_rrd(d / "run-world.rrd")), grid)
    # and the covered cells are the cells the robots drove through
    driven = {tuple(c) for r in rep["robots"].values() for c in r["path"]}
    assert {tuple(x) for x in np.argwhere(grid == COVERED)} == driven
    assert last_scalar(st, "store/stats/rejected") == 0
    assert last_scalar(st, "store/stats/applied") >= 1
    assert last_scalar(st, "store/stats/received") >= last_scalar(st, "store/stats/applied")


def test_every_process_streams_to_one_viewer(procs, tmp_path, port):
    """``--connect-viewer URL``: the store, the world and every agent stream into one viewer (here a
    headless ``rerun --save FILE`` gRPC server bound to 127.0.0.1), one recording holding them all."""
    from misc_mapstore.viz.stream import _child_env, _rerun_cli

    saved = tmp_path / "viewer.rrd"
    viewer = procs.start("viewer", [*_rerun_cli(), "--bind", "127.0.0.1", "--port", str(port), "--save", str(saved)],
                         env=_child_env())
    wait_until(lambda: port_open(port), 20, what="the viewer's port")
    run = f"vizlive-{int(time.time() * 1000) % 10**9}"
    sim = procs.start("sim", module_cmd("misc_world.launch.sim", "--map", GATES, "--robots", "2", "--world-engine", "grid",
                                        "--run", run, "--connect-viewer", f"rerun+http://127.0.0.1:{port}/proxy",
                                        "--log-dir", str(tmp_path / "logs"), "--timeout", "120", "--quiet"))
    assert sim.wait(timeout=150) == 0, procs.log("sim")
    want = {"world/plan", "world/map", "world/robots/1/disc", "world/robots/2/disc", "metrics/coverage",
            "agents/1/phase", "agents/2/phase", "world/gates/1", "world/gates/2", "store/map"}

    def have():
        try:
            return want <= set(read_rrd(saved))
        except Exception:  # noqa: BLE001 - the file is still being written
            return False

    wait_until(have, 20, interval=0.5, what="every process's entities in the viewer")
    procs.stop(viewer)
    assert {r for r in recordings(saved)} == {("misc", run)}


def _parse(*argv: str) -> argparse.Namespace:
    return add_viewer_args(argparse.ArgumentParser()).parse_args(list(argv))


def test_child_viewer_options():
    """{process} in --rrd: every child writes its own file; without it the world alone; the viewer
    misc-sim spawned or serves (or the user's --connect-viewer) goes to every child; the run id is the
    recording id unless --recording-id says otherwise."""
    url = "rerun+http://127.0.0.1:9877/proxy"
    each = _parse("--rrd", "out/run-{process}.rrd")
    for proc in ("world", "store", "agent-1"):
        assert child_viewer_argv(each, proc, recording_id="r1") == [
            "--rrd", "out/run-{process}.rrd", "--recording-id", "r1"]
    one = _parse("--rrd", "out/run.rrd")
    assert child_viewer_argv(one, "world", recording_id="r1") == ["--rrd", "out/run.rrd", "--recording-id", "r1"]
    assert child_viewer_argv(one, "agent-1", recording_id="r1") == []
    assert child_viewer_argv(one, "store", connect_url=url, recording_id="r1") == [
        "--connect-viewer", url, "--recording-id", "r1"]
    assert child_viewer_argv(_parse("--connect-viewer", url, "--recording-id", "mine"), "agent-2",
                             recording_id="r1") == ["--connect-viewer", url, "--recording-id", "mine"]
    assert child_viewer_argv(_parse(), "agent-1", recording_id="r1") == []


def test_processes_take_the_viewer_options_and_import_rerun_only_with_one():
    """misc-world run, misc-mapstore and misc-agent parse the options; none imports Rerun for it."""
    code = (
        "import sys\n"
        "from misc_world.node.cli import build_parser as world\n"
        "from misc_mapstore.store.service import build_parser as store\n"
        "from misc_agent.agent import build_parser as agent\n"
        "import misc_world.launch.sim, misc_world.node.main\n"
        "opts = ['--connect-viewer', 'rerun+http://127.0.0.1:1/proxy', '--rrd', 'x-{process}.rrd', "
        "'--recording-id', 'r', '--serve-viewer', '9000', '--bind', '127.0.0.1', '--viewer']\n"
        "a = world().parse_args(['run', '--map', 'gates', *opts]); assert a.rrd == 'x-{process}.rrd'\n"
        "a = store().parse_args(['--rows', '2', '--cols', '2', *opts]); assert a.serve_viewer == 9000\n"
        "a = agent().parse_args(['--robot', '1', *opts]); assert a.recording_id == 'r' and a.viewer\n"
        "assert 'rerun' not in sys.modules, 'rerun imported'\n"
    )
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr[-2000:]


@pytest.mark.slow
def test_distributed_viewer_overhead():
    """misc-bench viewer distributed runs end to end and measures the run with every process logging to
    .rrd against without (the ratio is a benchmark figure: this shared machine is too noisy to assert it)."""
    from misc_world.bench.viewer import distributed_overhead, format_distributed

    r = distributed_overhead(GATES, 3, repeat=1, world_engine="grid", warmup=False)  # one run each way
    print(format_distributed(r))
    assert r["complete"] and r["repeat"] == 1 and r["rrd_bytes"] > 0
    assert r["run_ratio"] is not None and r["run_ratio"] > 0, r  # the figure is the benchmark's, not a test's
