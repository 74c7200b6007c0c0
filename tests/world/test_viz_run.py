"""Rerun logging of the in-process grid run (misc_world.viz.run), ``misc-sim --engine grid --rrd/--figure``
and the viewer-overhead benchmark: real runs, recordings read back with rerun.chunk.RrdReader."""

from __future__ import annotations

import json

import numpy as np
import pytest
import rerun.chunk as rc
from PIL import Image

from misc_mapstore.protocol.lattice import COVERED
from misc_mapstore.viz.options import Throttle
from misc_mapstore.viz.palette import STATE_COLOURS, robot_colour
from misc_mapstore.viz.stream import (
    Viz,
    last_component,
    last_map,
    last_scalar,
    read_rrd,
    series_style,
)
from misc_world.core.spec import Add, Kill
from misc_world.floorplan import load
from misc_world.floorplan.starts import resolve_starts
from misc_world.launch.inprocess import RunConfig, run, status_of
from misc_world.launch.sim import main as sim_main
from misc_world.launch.sim_args import parse_args
from misc_world.viz.figure import MARGIN, PANEL_W, TITLE_H, cell_origin, default_scale
from misc_world.viz.run import RunLogger, corners, default_recording_id, event_text, has_viewer_options

ROBOT_PARTS = ("disc", "heading", "trajectory", "phase", "target")


def config(map_name: str, robots: int, **kw) -> RunConfig:
    plan = load(map_name, None)
    return RunConfig(plan=plan, starts=resolve_starts(plan, robots, {}), map_name=map_name, **kw)


def texts(contents: dict) -> list[tuple[int, str]]:
    return [(r.tick, r.components["TextLog:text"][0]) for r in contents["events"]]


def path_centres(path: list, s: float) -> np.ndarray:
    return (np.asarray(path, dtype=np.float64)[:, ::-1] + 0.5) * s


def expand(strip: np.ndarray, s: float) -> np.ndarray:
    """A strip of axis-parallel segments back to the centres of the cells it passes, one per cell."""
    out = [strip[0]]
    for a, b in zip(strip[:-1], strip[1:], strict=True):
        n = int(round(np.abs(b - a).max() / s))
        out += [a + (b - a) * k / n for k in range(1, n + 1)]
    return np.asarray(out)


def test_corners():
    pts = np.array([[0, 0], [0, 1], [0, 2], [1, 2], [1, 2], [2, 2], [2, 1], [2, 0], [2, 1]], float)
    np.testing.assert_array_equal(corners(pts), [[0, 0], [0, 2], [2, 2], [2, 0], [2, 1]])
    assert len(corners(pts[:2])) == 2 and len(corners(pts[:1])) == 1
    np.testing.assert_array_equal(expand(corners(pts) * 20, 20.0), np.delete(pts, 4, axis=0) * 20)


def check_recording(contents: dict, report: dict, grid: np.ndarray, plan) -> None:
    """Every robot's entities, the scalars, the final map and trajectories against the run."""
    s = plan.cell_size
    assert "world/plan" in contents and "world/map" in contents
    for rid, r in report["robots"].items():
        for part in ROBOT_PARTS:
            assert f"world/robots/{rid}/{part}" in contents, (rid, part)
        assert f"world/gates/{rid}" in contents, rid
        assert last_scalar(contents, f"metrics/moves/{rid}") == r["moves"]
        # the trajectory drawn at the end is the robot's whole path, cell centre by cell centre
        strip = np.asarray(last_component(contents[f"world/robots/{rid}/trajectory"], "LineStrips2D:strips")[0])
        np.testing.assert_allclose(expand(strip, s), path_centres(r["path"], s))
        assert len(strip) <= len(r["path"])
        disc = last_component(contents[f"world/robots/{rid}/disc"], "Points2D:positions")[0]
        np.testing.assert_allclose(disc, path_centres(r["path"][-1:], s)[0])
        assert last_component(contents[f"world/robots/{rid}/disc"], "Points2D:radii")[0] == pytest.approx(0.45 * s)
        phase = last_component(contents[f"world/robots/{rid}/phase"], "Points2D:labels")[0]
        if r["status"] != "running":  # an ended robot shows its status, a running one its planner phase
            assert phase == f"{rid}: {r['status']}"
        else:
            assert phase.startswith(f"{rid}: ") and phase != f"{rid}: failed"
    assert last_scalar(contents, "metrics/coverage") == report["covered_cells"] / report["coverable_cells"]
    assert last_scalar(contents, "metrics/repetition") == pytest.approx(report["repetition_rate"], abs=1e-6)
    # the scalars have one point per tick, on both timelines
    ticks = [r.tick for r in contents["metrics/coverage"]]
    assert ticks == list(range(1, report["ticks"] + 1))
    np.testing.assert_array_equal(last_map(contents), grid)


def test_misc_sim_grid_rrd_and_figure(tmp_path):
    """``misc-sim --engine grid --rrd FILE --figure FILE.png``; the recording
    read back equals a re-run of the same (deterministic) configuration."""
    rrd, report_file, fig = tmp_path / "run-{process}.rrd", tmp_path / "report.json", tmp_path / "fig.png"
    argv = ["--engine", "grid", "--map", "gates", "--robots", "3", "--quiet", "--max-ticks", "3000",
            "--rrd", str(rrd), "--report", str(report_file), "--figure", str(fig)]
    assert has_viewer_options(parse_args(argv))
    status = sim_main(argv)
    report = json.loads(report_file.read_text())
    assert status == status_of(report)
    res = run(config("gates", 3, max_ticks=3000))
    assert res.report["covered_cells"] == report["covered_cells"] and res.report["ticks"] == report["ticks"]
    grid = res.grid.array

    path = tmp_path / "run-grid.rrd"  # {process} = grid
    assert path.is_file()
    (rec,) = rc.RrdReader(str(path)).recordings()
    assert (rec.application_id, rec.recording_id) == ("misc", default_recording_id("gates")) == ("misc", "misc-grid-gates")
    contents = read_rrd(path)
    check_recording(contents, report, grid, load("gates", None))
    for rid in report["robots"]:  # moves per robot: each series in its robot's colour
        assert series_style(contents, f"metrics/moves/{rid}") == (robot_colour(rid), f"robot {rid}")
    lines = texts(contents)
    kinds = [t.split(" ", 1)[0] for _, t in lines]
    assert kinds.count("join") == 3 and kinds[-1] == "end:", kinds
    assert len(lines) == 3 + len(report["events"]) + 1
    # each recorder event at its own tick
    for e in report["events"]:
        assert (e["tick"], event_text(e)) in lines, e
    # GATE overlays: one row per change, every gate-set of a robot visible at its tick
    for e in report["events"]:
        if e["event"] == "gate-set":
            rows = [r for r in contents[f"world/gates/{e['robot']}"] if r.tick is not None and r.tick <= e["tick"] + 1]
            centres = np.asarray(rows[-1].components["Boxes2D:centers"]).reshape(-1, 2)
            assert path_centres([e["cell"]], 20.0)[0].tolist() in centres.tolist(), e

    # the figure: expected size, covered cells shaded
    plan = load("gates", None)
    img = Image.open(fig).convert("RGB")
    s = default_scale(plan.rows, plan.cols)
    assert img.size[0] == MARGIN + plan.cols * s + MARGIN + PANEL_W
    assert img.size[1] >= MARGIN + TITLE_H + plan.rows * s + MARGIN
    # every covered cell shows the covered shade at a quarter of its side (off the grid lines and
    # the trajectories), except GATE cells (hatched) and the start / end marks of the paths
    marked = {tuple(c) for cells in res.gates.values() for c in cells}
    marked |= {tuple(r["path"][i]) for r in report["robots"].values() for i in (0, -1)}
    covered = [tuple(c) for c in np.argwhere(grid == COVERED) if tuple(c) not in marked]
    assert len(covered) >= report["covered_cells"] - len(marked) > 0
    off = s // 4
    shaded = sum(img.getpixel((cell_origin(c, s)[0] + off, cell_origin(c, s)[1] + off)) == STATE_COLOURS[COVERED]
                 for c in covered)
    assert shaded == len(covered)
    for c in map(tuple, np.argwhere(plan.blocked)):
        x, y = cell_origin(c, s)
        assert img.getpixel((x + off, y + off)) != STATE_COLOURS[COVERED], c


def test_logger_kill_add_frames(tmp_path):
    """RunLogger on run() directly, a frame every 25 ticks, a kill and an add: the final map equals
    RunResult.grid, the failed robot shows as failed, the added one has its entities and joins late."""
    cfg = config("pillars", 3, kills=[Kill("2", 60)], adds=[Add("4", 40)], max_ticks=3000)
    path = tmp_path / "k.rrd"
    viz = Viz.to_file(path, recording_id="kill-add", process="grid")
    with RunLogger(viz, cfg.plan, throttle=Throttle(min_interval_s=None, every_ticks=25)) as logger:
        res = run(cfg, on_tick=logger)
        logger.finish(res)
        frames = logger.frames
    report = res.report
    assert report["robots"]["2"]["status"] == "failed"
    assert frames >= report["ticks"] // 25
    contents = read_rrd(path)
    check_recording(contents, report, res.grid.array, cfg.plan)
    disc = contents["world/robots/2/disc"]
    assert [r.tick for r in disc if r.tick is not None][0] == 25  # a frame every 25 ticks
    lines = [t for _, t in texts(contents)]
    assert "kill robot 2" in lines and any(t.startswith("add robot 4") for t in lines)
    assert sum(t.startswith("join") for t in lines) == 3  # the added robot does not "join" at tick 0
    moves4 = [r.tick for r in contents["metrics/moves/4"] if r.tick is not None]  # after its static style
    assert moves4[0] == 41 and moves4[-1] == report["ticks"]


def test_start_marks_are_where_the_robots_started(tmp_path):
    """world/plan/starts marks each robot's real start: a --start away from the map's mark, a robot
    started on a free cell, an added robot from its add's tick on.  Before, the plan's marks (static):
    'start 1' on the map's mark while robot 1 started elsewhere, no mark for robots 4 and 5."""
    plan = load("pillars", None)
    assert sorted(plan.starts) == ["1", "2", "3"]  # the map marks three starts: robot 4 gets a free cell
    moved = (3, 3)
    assert tuple(plan.starts["1"]) != moved and not plan.blocked[moved]
    starts = resolve_starts(plan, 4, {"1": moved})
    cfg = RunConfig(plan=plan, starts=starts, map_name="pillars", adds=[Add("5", 30)], max_ticks=3000)
    path = tmp_path / "s.rrd"
    viz = Viz.to_file(path, recording_id="starts", process="grid")
    with RunLogger(viz, cfg.plan, throttle=Throttle(min_interval_s=None, every_ticks=25)) as logger:
        res = run(cfg, on_tick=logger)
        logger.finish(res)
    rows = read_rrd(path)["world/plan/starts"]
    assert all(r.tick is not None for r in rows), "no static marks: static would hide the run's own"
    s = plan.cell_size
    want = {rid: (np.asarray(r["start"][::-1], dtype=np.float64) + 0.5) * s for rid, r in res.report["robots"].items()}
    assert tuple(res.report["robots"]["1"]["start"]) == moved and set(want) == {"1", "2", "3", "4", "5"}
    by_tick = {r.tick: r for r in rows}
    assert sorted(by_tick) == [0, 30]
    for tick, ids in ((0, ["1", "2", "3", "4"]), (30, ["1", "2", "3", "4", "5"])):
        labels = by_tick[tick].components["Boxes2D:labels"]
        assert labels == [f"start {i}" for i in ids], (tick, labels)
        np.testing.assert_allclose(by_tick[tick].components["Boxes2D:centers"], [want[i] for i in ids])


def test_a_killed_robots_gate_cells_are_cleared(tmp_path):
    """A robot killed with a GATE cell open: its overlay is cleared at the kill's tick (before, its last
    GATE box stayed on the map to the end of the run, though nothing will ever close it)."""
    cfg = config("pillars", 3, kills=[Kill("2", 110)], max_ticks=3000)
    path = tmp_path / "g.rrd"
    viz = Viz.to_file(path, recording_id="gates", process="grid")
    with RunLogger(viz, cfg.plan, throttle=Throttle(min_interval_s=None, every_ticks=25)) as logger:
        res = run(cfg, on_tick=logger)
        logger.finish(res)
    events = res.report["events"]
    assert {"tick": 104, "event": "gate-set", "robot": "2", "cell": [7, 16]} in events  # open at the kill
    assert not any(e["event"] == "gate-closed" and e.get("robot") == "2" for e in events)
    rows = sorted((r for r in read_rrd(path)["world/gates/2"] if r.tick is not None), key=lambda r: r.tick)
    assert any(r.tick < 110 and len(r.components["Boxes2D:centers"]) == 1 for r in rows)
    assert rows[-1].tick == 110 and len(rows[-1].components.get("Boxes2D:centers", [])) == 0
    # the others' overlays are untouched: robot 1's last row is its last GATE change, not the kill
    assert max(r.tick for r in read_rrd(path)["world/gates/1"] if r.tick is not None) != 110


def test_line_widths_follow_the_cell_size_on_a_ros_map(tmp_path):
    """A ROS map's cells are 0.2 m: the plan's outline, the trajectories, targets and GATE boxes are
    drawn a small fraction of a cell wide (before, absolute floors of 0.3 and 0.5 world units drew
    turtlebot3_world's walls and paths 3 to 5 cells wide: the map was buried under blobs of colour)."""
    cfg = config("tests/maps/turtlebot3_world.yaml", 3, max_ticks=3000)
    s = cfg.plan.cell_size
    assert s == pytest.approx(0.2)
    path = tmp_path / "ros.rrd"
    viz = Viz.to_file(path, recording_id="ros", process="grid")
    with RunLogger(viz, cfg.plan, throttle=Throttle(min_interval_s=None, every_ticks=50)) as logger:
        res = run(cfg, on_tick=logger)
        logger.finish(res)
    contents = read_rrd(path)
    radii = {"world/plan": last_component(contents["world/plan"], "LineStrips2D:radii")}
    for rid in res.report["robots"]:
        radii[f"traj {rid}"] = last_component(contents[f"world/robots/{rid}/trajectory"], "LineStrips2D:radii")
        radii[f"target {rid}"] = [x for r in contents[f"world/robots/{rid}/target"]
                                  for x in r.components.get("Boxes2D:radii") or []]
        radii[f"gates {rid}"] = [x for r in contents.get(f"world/gates/{rid}", []) for x in r.components.get("Boxes2D:radii") or []]
    assert radii["world/plan"] and any(radii[f"gates {rid}"] for rid in res.report["robots"])
    for name, values in radii.items():
        assert all(0 < v <= 0.1 * s for v in values), (name, sorted(set(values))[-3:])


def test_phase_label_is_the_robots_announced_phase_without_planners(tmp_path):
    """The world process has no planners (they live in the agents): the label above each robot is the
    phase its last action announced, as README says the world shows, not the slot's status (every
    robot of a misc-sim run read "1: running" from start to end in the web viewer)."""
    cfg = config("tee1", 2, max_ticks=3000)
    path = tmp_path / "w.rrd"
    viz = Viz.to_file(path, recording_id="phases", process="world")
    with RunLogger(viz, cfg.plan, throttle=Throttle(min_interval_s=None, every_ticks=5)) as logger:
        res = run(cfg, on_tick=lambda tick, core, grid, planners: logger(tick, core, grid, {}))
        logger.finish(res)
    contents = read_rrd(path)
    for rid, info in res.report["robots"].items():
        labels = {r.components["Points2D:labels"][0] for r in contents[f"world/robots/{rid}/phase"]
                  if "Points2D:labels" in r.components}
        assert f"{rid}: boundary" in labels and f"{rid}: running" not in labels, (rid, sorted(labels))
        assert f"{rid}: {info['status']}" in labels or info["status"] == "running", (rid, sorted(labels))


def test_no_viewer_option_no_logger(tmp_path):
    argv = ["--engine", "grid", "--map", "tests/maps/rooms.txt", "--robots", "2", "--quiet", "--max-ticks", "3000"]
    assert not has_viewer_options(parse_args(argv))
    assert sim_main(argv) == 0
    assert list(tmp_path.iterdir()) == []
    # a disabled Viz: the logger is a no-op
    cfg = config("tests/maps/rooms.txt", 2, max_ticks=3000)
    logger = RunLogger(Viz.disabled("grid"), cfg.plan)
    res = run(cfg, on_tick=logger)
    logger.finish(res)
    logger.close()
    assert logger.frames == 0 and res.report["ticks"] > 0


def test_viewer_overhead_small():
    from misc_world.bench.viewer import format_result, main, viewer_overhead

    r = viewer_overhead("tests/maps/rooms.txt", 2, repeat=1)
    assert r["plain_s"] > 0 and r["logged_s"] > 0 and r["rrd_bytes"] > 0 and r["frames"] >= 1
    assert r["ratio"] == pytest.approx(r["logged_s"] / r["plain_s"], rel=0.05)
    assert "ratio" in format_result(r)
    assert main(["viewer", "--map", "tests/maps/rooms.txt", "--robots", "1", "--repeat", "1", "--json"]) in (0, 1)


def big_room(path, rows: int = 50, cols: int = 70) -> str:
    """An open room with a few pillars (a run of about 1000 ticks)."""
    lines = ["".join("#" if r in (0, rows - 1) or c in (0, cols - 1) or (r % 10 == 5 and c % 12 in (5, 6)) else "."
                     for c in range(cols)) for r in range(rows)]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def test_logging_failure_never_breaks_the_run(tmp_path, caplog):
    """A frame that raises is warned about once; the run and its report are those of a plain run."""

    class Broken(RunLogger):
        def _frame(self, tick):
            raise RuntimeError("boom")

    cfg = config("tests/maps/rooms.txt", 2, max_ticks=3000)
    plain = run(cfg).report
    viz = Viz.to_file(tmp_path / "b.rrd", recording_id="broken", process="grid")
    with Broken(viz, cfg.plan, throttle=Throttle(min_interval_s=None, every_ticks=2)) as logger:
        res = run(cfg, on_tick=logger)
        logger.finish(res)
    assert {k: v for k, v in res.report.items() if k != "wall_time_s"} == \
        {k: v for k, v in plain.items() if k != "wall_time_s"}
    assert sum("rerun logging of the run failed" in r.getMessage() for r in caplog.records) == 1
