"""The Rerun adapter: a small run logged to .rrd and read back, sinks, throttling, safety."""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from misc_mapstore.protocol.lattice import COVERED, OBSTACLE, PLANNED, Grid
from misc_mapstore.viz.options import Throttle, add_viewer_args, rrd_path, viewer_argv
from misc_mapstore.viz.palette import blocked_outline_segments, robot_colour
from misc_mapstore.viz.stream import (
    Viz,
    last_component,
    last_map,
    last_scalar,
    merge_rrd,
    read_rrd,
    series_style,
)
from misc_world.floorplan.plan import FloorPlan, Geometry, Wall

ROBOT_PARTS = ("disc", "heading", "trajectory", "target", "phase")


def tiny_plan() -> FloorPlan:
    blocked = np.zeros((4, 6), dtype=bool)
    blocked[1:3, 3] = True
    return FloorPlan("tiny", blocked, 10.0, starts={"1": (3, 0), "2": (0, 5)},
                     edge_blocked=frozenset({((0, 1), (0, 2))}))


def parse(*argv: str) -> argparse.Namespace:
    return add_viewer_args(argparse.ArgumentParser()).parse_args(list(argv))


def log_small_run(viz: Viz, plan: FloorPlan) -> tuple[np.ndarray, float]:
    """Log a fake 6-tick run of two robots; return the last grid and the last coverage."""
    s = plan.cell_size
    grid = Grid(plan.rows, plan.cols)
    grid.apply([(r, 3, OBSTACLE) for r in (1, 2)])
    paths = {"1": [(3, c) for c in range(6)], "2": [(0, 5 - c) for c in range(6)]}
    coverage = 0.0
    viz.log_floorplan(plan)
    viz.send_blueprint()
    viz.log_event("join 1", 0)
    viz.log_event("join 2", 0)
    for tick in range(6):
        moves = {}
        for robot, path in paths.items():
            r, c = path[tick]
            grid.raise_cell(r, c, COVERED)
            nxt = path[min(tick + 1, 5)]
            grid.raise_cell(nxt[0], nxt[1], PLANNED)
            viz.log_robot(robot, (c + 0.5) * s, (r + 0.5) * s, 1 if robot == "1" else 3, s / 2,
                          "boundary" if tick < 3 else "online", nxt, tick, tick * 0.5)
            moves[robot] = tick
        viz.log_gates("1", [(2, 2)] if tick >= 2 else [], s, tick)
        coverage = grid.count(COVERED) / 22
        viz.log_map(grid.array, s, tick, tick * 0.5)
        viz.log_scalars(tick, sim_time=tick * 0.5, coverage=coverage, repetition=0.0, moves=moves)
    viz.log_event("done", 5, level="info")
    return grid.array.copy(), coverage


def test_small_run_reads_back(tmp_path):
    plan = tiny_plan()
    args = parse("--rrd", str(tmp_path / "run-{process}.rrd"))
    viz = Viz.from_args(args, recording_id="run-abc", process="world")
    assert viz.enabled and viz.rrd == str(tmp_path / "run-world.rrd")
    grid, coverage = log_small_run(viz, plan)
    viz.close()
    viz.close()  # idempotent

    contents = read_rrd(tmp_path / "run-world.rrd")
    for robot in ("1", "2"):
        for part in ROBOT_PARTS:
            assert f"world/robots/{robot}/{part}" in contents, (robot, part)
        assert last_scalar(contents, f"metrics/moves/{robot}") == 5.0
        # the series is drawn in the robot's colour, named after it (Rerun's own pick is a shade of
        # blue for every robot: the legend said nothing of which robot was which)
        assert series_style(contents, f"metrics/moves/{robot}") == (robot_colour(robot), f"robot {robot}")
    for entity in ("world/plan", "world/map", "world/gates/1", "events", "metrics/coverage",
                   "metrics/repetition", "world/plan/starts"):
        assert entity in contents, entity
    assert last_scalar(contents, "metrics/coverage") == pytest.approx(coverage)
    np.testing.assert_array_equal(last_map(contents), grid)
    # both timelines on the map, the last frame at the last tick
    map_rows = [r for r in contents["world/map"] if r.tick is not None]
    assert [r.tick for r in map_rows] == list(range(6))
    # the map is scaled to world units and carries the 4 classes
    assert last_component(contents["world/map"], "Transform3D:scale")[0][:2] == [10.0, 10.0]
    ctx = last_component(contents["world/map"], "AnnotationContext:context")[0]
    assert [c["class_description"]["info"]["label"] for c in ctx] == ["unknown", "planned", "obstacle", "covered"]
    # the trajectory holds every position logged, in world units
    traj = last_component(contents["world/robots/1/trajectory"], "LineStrips2D:strips")[0]
    assert [tuple(p) for p in traj] == [((c + 0.5) * 10, 35.0) for c in range(6)]
    # the disc is the robot's true size, labelled with its id; phase shown as text
    disc = contents["world/robots/2/disc"][-1].components
    assert disc["Points2D:radii"] == [5.0] and disc["Points2D:labels"] == ["2"]
    assert last_component(contents["world/robots/2/phase"], "Points2D:labels") == ["2: online"]
    # heading 1 = east (x+), 3 = west (x-), y down
    assert last_component(contents["world/robots/1/heading"], "Arrows2D:vectors") == [[5.0, 0.0]]
    assert last_component(contents["world/robots/2/heading"], "Arrows2D:vectors") == [[-5.0, 0.0]]
    texts = [r.components["TextLog:text"][0] for r in contents["events"]]
    assert texts == ["join 1", "join 2", "done"]
    assert contents["events"][-1].components["TextLog:level"] == ["INFO"]
    # the floor plan: outlines of the blocked cells merged into a few strips (not one per cell)
    strips = last_component(contents["world/plan"], "LineStrips2D:strips")
    assert 4 < len(strips) < 20


def test_recording_id_and_app_id(tmp_path):
    import rerun.chunk as rc

    v = Viz.from_args(parse("--rrd", str(tmp_path / "a.rrd")), recording_id="run-1", process="agent-1")
    v.log_event("x", 1)
    v.close()
    entry = rc.RrdReader(str(tmp_path / "a.rrd")).recordings()[0]
    assert (entry.application_id, entry.recording_id) == ("misc", "run-1")
    v = Viz.from_args(parse("--rrd", str(tmp_path / "b.rrd"), "--recording-id", "mine"), recording_id="run-1")
    v.close()
    assert rc.RrdReader(str(tmp_path / "b.rrd")).recordings()[0].recording_id == "mine"


def test_processes_write_their_own_files_and_merge(tmp_path):
    pattern = str(tmp_path / "r-{process}.rrd")
    world = Viz.from_args(parse("--rrd", pattern), recording_id="run-m", process="world")
    agent = Viz.from_args(parse("--rrd", pattern), recording_id="run-m", process="agent-3")
    world.log_map(np.full((2, 3), COVERED, np.uint8), 5.0, 7, 1.0)
    agent.log_gates("3", [(0, 1)], 5.0, 7)
    agent.log_robot("3", 7.5, 2.5, 0.25, 2.5, "detour", None, 7, 1.0)
    world.close()
    agent.close()
    w, a = read_rrd(tmp_path / "r-world.rrd"), read_rrd(tmp_path / "r-agent-3.rrd")
    assert "world/map" in w and "world/gates/3" not in w
    assert "world/gates/3" in a and "world/map" not in a
    merged = tmp_path / "merged.rrd"
    merge_rrd([tmp_path / "r-world.rrd", tmp_path / "r-agent-3.rrd"], merged)
    m = read_rrd(merged)
    assert "world/map" in m and "world/gates/3" in m and "world/robots/3/disc" in m


def test_rrd_path_and_argv():
    assert rrd_path("out/{process}.rrd", "agent-2") == "out/agent-2.rrd"
    assert rrd_path("out/run.rrd", "agent-2") == "out/run.rrd"
    args = parse("--connect-viewer", "rerun+http://127.0.0.1:9877/proxy", "--rrd", "x-{process}.rrd",
                 "--recording-id", "r1")
    assert viewer_argv(args) == ["--connect-viewer", "rerun+http://127.0.0.1:9877/proxy", "--rrd",
                                 "x-{process}.rrd", "--recording-id", "r1"]
    assert parse().bind == "127.0.0.1"


def test_disabled_is_a_noop(tmp_path):
    for viz in (Viz.disabled(), Viz.from_args(parse()), Viz.from_args(argparse.Namespace())):
        assert not viz.enabled
        viz.log_floorplan(tiny_plan())
        viz.log_map(np.zeros((2, 2), np.uint8), 1.0, 0, 0.0)
        viz.log_robot("1", 0, 0, 0, 1, "online", (0, 0), 0, 0.0)
        viz.log_gates("1", [(0, 0)], 1.0, 0)
        viz.log_event("x", 0)
        viz.log_scalars(0, coverage=0.1)
        viz.send_blueprint()
        viz.close()
    assert list(tmp_path.iterdir()) == []


def test_bad_input_never_raises_and_warns_once(tmp_path, caplog):
    viz = Viz.to_file(tmp_path / "bad.rrd", recording_id="r")
    with caplog.at_level(logging.WARNING, logger="misc_mapstore.viz.stream"):
        viz.log_map("not a grid", 1.0, 0, 0.0)
        viz.log_robot("1", "x", None, 0, 1.0)
        viz.log_scalars(0, coverage="many")
    assert len([r for r in caplog.records if "rerun logging failed" in r.message]) == 1
    viz.log_event("still logging", 1)
    viz.close()
    assert "events" in read_rrd(tmp_path / "bad.rrd")


def test_two_recordings_coexist_in_one_process(tmp_path):
    a = Viz.to_file(tmp_path / "a.rrd", recording_id="ra")
    b = Viz.to_file(tmp_path / "b.rrd", recording_id="rb")
    a.log_scalars(1, coverage=0.25)
    b.log_scalars(1, coverage=0.75)
    a.close()
    b.close()
    assert last_scalar(read_rrd(tmp_path / "a.rrd"), "metrics/coverage") == 0.25
    assert last_scalar(read_rrd(tmp_path / "b.rrd"), "metrics/coverage") == 0.75


def test_geometric_plan_and_gate_clear(tmp_path):
    geom = Geometry(60.0, 40.0, walls=(Wall((30.0, 0.0), (30.0, 25.0), 4.0),),
                    polygons=(((5.0, 5.0), (15.0, 5.0), (15.0, 15.0)),))
    plan = FloorPlan("geo", np.zeros((2, 3), bool), 20.0, geometry=geom)
    viz = Viz.to_file(tmp_path / "g.rrd", recording_id="g")
    viz.log_floorplan(plan)
    viz.log_gates("1", [(0, 0)], None, 1)
    viz.log_gates("1", [], None, 2)
    viz.close()
    c = read_rrd(tmp_path / "g.rrd")
    strips = last_component(c["world/plan"], "LineStrips2D:strips")
    assert [[30.0, 0.0], [30.0, 25.0]] in strips and len(strips) == 3  # wall, polygon, outline
    assert last_component(c["world/plan"], "LineStrips2D:radii")[0] == 2.0
    gate_rows = [r for r in c["world/gates/1"] if r.tick is not None]
    assert gate_rows[0].components["Boxes2D:centers"] == [[10.0, 10.0]]
    assert "Clear:is_recursive" in gate_rows[-1].components


def test_blocked_outline_segments_merge_runs():
    free = np.zeros((2, 3), bool)
    segs = blocked_outline_segments(free, 1.0)
    assert len(segs) == 4  # the outer rectangle, one segment per side
    one = np.zeros((3, 3), bool)
    one[1, 1] = True
    assert len(blocked_outline_segments(one, 2.0)) == 8  # outer 4 + the blocked cell's 4


def test_throttle():
    now = [0.0]
    t = Throttle(min_interval_s=0.2, clock=lambda: now[0])
    assert t.should_log(0)
    assert not t.should_log(1)
    now[0] = 0.25
    assert t.should_log(2)
    assert not t.should_log(3)
    assert t.should_log(4, force=True)
    ticks = Throttle(min_interval_s=None, every_ticks=5)
    assert [k for k in range(12) if ticks.should_log(k)] == [0, 5, 10]
    always = Throttle(min_interval_s=None)
    assert all(always.should_log(k) for k in range(3))


NETNS_SCRIPT = textwrap.dedent("""
    import argparse, os, signal, subprocess, sys
    from misc_mapstore.viz.options import add_viewer_args
    from misc_mapstore.viz.stream import Viz
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(1))
    p = add_viewer_args(argparse.ArgumentParser())
    os.environ.pop("DISPLAY", None); os.environ.pop("WAYLAND_DISPLAY", None)
    served = Viz.from_args(p.parse_args(["--serve-viewer", "19090"]), recording_id="n", process="world")
    try:
        print("URL", served.connect_url, flush=True)
        agent = Viz.from_args(p.parse_args(["--connect-viewer", served.connect_url]), recording_id="n",
                              process="agent-1")
        again = Viz.from_args(p.parse_args(["--serve-viewer", "19090"]), recording_id="n", process="agent-2")
        agent.log_event("hello", 1); again.log_event("hi", 1)
        print("AGAIN_OWNS_SERVER", again.server.proc is not None, flush=True)
        print(subprocess.run(["ss", "-ltnH"], capture_output=True, text=True).stdout, flush=True)
        novis = Viz.from_args(p.parse_args(["--viewer"]), recording_id="n", process="agent-3")
        print("VIEWER_ENABLED", novis.enabled, flush=True)
        agent.close(); again.close(); novis.close()
    finally:
        served.close()
""")


@pytest.mark.skipif(not (shutil.which("unshare") and shutil.which("ss") and shutil.which("ip")),
                    reason="needs unshare, ip and ss")
def test_serve_viewer_binds_loopback_only():
    """--serve-viewer in a private network namespace: every listener is on 127.0.0.1."""
    probe = subprocess.run(["unshare", "-rn", "true"], capture_output=True, timeout=10)
    if probe.returncode != 0:
        pytest.skip("cannot create a network namespace here")
    cmd = ["unshare", "-rn", "sh", "-c", 'ip link set lo up && exec "$0" -c "$1"', sys.executable, NETNS_SCRIPT]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    assert proc.returncode == 0, err
    assert "URL rerun+http://127.0.0.1:19091/proxy" in out
    assert "AGAIN_OWNS_SERVER False" in out  # the second process found the server and connected
    assert "VIEWER_ENABLED False" in out and "no display" in err
    listeners = [line.split()[3] for line in out.splitlines() if line.startswith("LISTEN")]
    assert {"127.0.0.1:19090", "127.0.0.1:19091"} <= set(listeners), out
    assert all(a.startswith("127.0.0.1:") for a in listeners), listeners
    assert "Rerun web viewer: http://127.0.0.1:19090/" in err


def test_readme_gives_the_web_viewers_url_that_misc_sim_prints():
    """The bare http://127.0.0.1:9090 is Rerun's welcome page, with no data (seen in headless Chromium):
    README must give the URL with the run's gRPC stream, the one ViewerServer.web_url prints."""
    from conftest import ROOT

    from misc_mapstore.viz.stream import ViewerServer

    readme = (ROOT / "README.md").read_text()
    line = next(x for x in readme.splitlines() if "--serve-viewer 9090" in x)
    nxt = readme.splitlines()[readme.splitlines().index(line) + 1]
    url = ViewerServer(None, "127.0.0.1", 9090, 9091).web_url
    assert url in line + nxt, (line, nxt, url)



def test_serve_viewer_whose_grpc_port_another_program_holds_says_so_and_streams_nowhere(tmp_path):
    # misc-sim --serve-viewer P with P + 1 held by another program (here a bare TCP listener): before, every
    # process streamed into that program (Rust "h2 protocol error" lines at each flush, no viewer), and where it
    # never answers, as here, the recording's close waited for ever.  In a child process: bounded
    import socket

    from conftest import free_port

    web = free_port()
    code = textwrap.dedent(f"""
        import argparse
        from misc_mapstore.viz.stream import Viz
        ns = argparse.Namespace(serve_viewer={web}, bind="127.0.0.1", rrd={str(tmp_path / "run.rrd")!r})
        viz = Viz.from_args(ns, recording_id="r", process="sim")
        assert viz.enabled and viz.server is None and viz.connect_url is None  # the .rrd only
        viz.close()
    """)
    with socket.socket() as other:
        other.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        other.bind(("127.0.0.1", web + 1))  # (free_port's port + 1: free a moment ago, as a rule)
        other.listen(4)
        try:
            out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
        except subprocess.TimeoutExpired:
            pytest.fail("the recording's close hung on the other program's port")
    assert out.returncode == 0, out.stderr
    assert out.stderr.strip().splitlines() == [
        f"misc: [sim] --serve-viewer: port {web + 1} (--serve-viewer {web} + 1, the viewer's gRPC proxy) is in "
        f"use by another program, and no Rerun web viewer answers on {web}; continuing without the viewer "
        "(choose another PORT)"], out.stderr
    assert (tmp_path / "run.rrd").stat().st_size > 0


def _view_bounds(path) -> list[dict]:
    import rerun.chunk as rc

    reader = rc.RrdReader(str(path))
    out = []
    for chunk in reader.store(store=reader.blueprints()[0]).stream().to_chunks():
        if str(chunk.entity_path).endswith("VisualBounds2D"):
            out += [row[0] for row in chunk.to_record_batch().column("VisualBounds2D:range").to_pylist()]
    return out


def test_the_views_open_on_the_free_cells_of_a_map_with_a_wide_blocked_margin(tmp_path):
    """A ROS map's unknown margin is blocked: the 2D views open on its free cells and one cell around
    (before, on the whole image: turtlebot3_world's free part was a small patch in the middle)."""
    blocked = np.ones((40, 50), dtype=bool)
    blocked[10:15, 20:30] = False
    for plan, want in ((FloorPlan("margin", blocked, 10.0), ([190.0, 310.0], [90.0, 160.0])),
                       (tiny_plan(), ([0.0, 60.0], [0.0, 40.0]))):  # no margin: the whole plan, as before
        path = tmp_path / f"{plan.name}.rrd"
        viz = Viz.to_file(path, recording_id="bounds", process="world")
        viz.log_floorplan(plan)
        viz.send_blueprint()
        viz.close()
        bounds = _view_bounds(path)
        assert len(bounds) == 2, bounds  # floor plan and store map
        for b in bounds:
            np.testing.assert_allclose(b["x_range"], want[0])
            np.testing.assert_allclose(b["y_range"], want[1])
