"""The figure of a finished run: size, cell colours, trajectories, GATE marks, determinism."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from misc_mapstore.protocol.lattice import COVERED, OBSTACLE, PLANNED, UNKNOWN
from misc_mapstore.viz.palette import STATE_COLOURS, robot_colour
from misc_world.floorplan.plan import FloorPlan
from misc_world.viz.figure import MARGIN, PANEL_W, TITLE_H, cell_origin, render_figure, summary_lines

ROWS, COLS, S = 8, 10, 20


def fake_run():
    blocked = np.zeros((ROWS, COLS), bool)
    blocked[3:5, 4:6] = True
    plan = FloorPlan("tiny", blocked, 20.0, starts={"1": (7, 0), "2": (0, 9)},
                     edge_blocked=frozenset({((0, 2), (0, 3))}))
    grid = np.full((ROWS, COLS), COVERED, np.uint8)
    grid[blocked] = OBSTACLE
    grid[6, 2] = PLANNED
    grid[6, 3] = UNKNOWN
    p1 = [[7, c] for c in range(COLS)] + [[r, 9] for r in range(6, 3, -1)]
    p2 = [[0, c] for c in range(9, -1, -1)] + [[r, 0] for r in range(1, 5)]
    report = {"schema": "misc-report/1", "map": "tiny", "coverable_cells": 76, "covered_cells": 74,
              "walled_off_cells": 0, "complete": False, "total_moves": 26, "repetition_rate": 0.0526,
              "makespan_ticks": 40, "lower_bound_moves": 37,
              "robots": {"2": {"start": [0, 9], "moves": len(p2) - 1, "status": "stopped", "path": p2},
                         "1": {"start": [7, 0], "moves": len(p1) - 1, "status": "done", "path": p1}}}
    gates = {"2": [(5, 7), (5, 8)]}
    return plan, grid, report, gates


def pixel(img: Image.Image, cell, dx: int, dy: int):
    x, y = cell_origin(cell, S)
    return img.getpixel((x + dx, y + dy))


def region_count(img: Image.Image, cell, colour) -> int:
    x, y = cell_origin(cell, S)
    arr = np.asarray(img.crop((x, y, x + S, y + S)))
    return int(np.all(arr == np.array(colour, np.uint8), axis=-1).sum())


def test_figure_size_cells_and_trajectories(tmp_path):
    plan, grid, report, gates = fake_run()
    out = tmp_path / "fig" / "run.png"
    size = render_figure(out, plan, grid, report, gates=gates, scale=S)
    assert out.is_file()
    img = Image.open(out).convert("RGB")
    assert img.size == size
    assert size[0] == MARGIN + COLS * S + MARGIN + PANEL_W
    assert size[1] >= MARGIN + TITLE_H + ROWS * S + MARGIN
    # covered cells away from the paths show the covered colour (checked off the grid lines)
    for cell in [(2, 2), (5, 3), (6, 6), (1, 7)]:
        assert pixel(img, cell, 4, 4) == STATE_COLOURS[COVERED], cell
        assert region_count(img, cell, STATE_COLOURS[COVERED]) > S * S // 2
    assert pixel(img, (6, 2), 4, 4) == STATE_COLOURS[PLANNED]
    assert pixel(img, (6, 3), 4, 4) == STATE_COLOURS[UNKNOWN]
    assert pixel(img, (3, 4), 6, 6) == STATE_COLOURS[OBSTACLE]
    # robot 1 (solid) crosses the bottom row through the cell centres (offset by its lane)
    c1 = robot_colour("1")
    for col in range(1, 9):
        assert region_count(img, (7, col), c1) >= S // 2, col
    # robot 2 (dashed) along the top row: drawn, but with gaps
    c2 = robot_colour("2")
    counts = [region_count(img, (0, col), c2) for col in range(1, 9)]
    assert sum(counts) > 2 * S
    assert sum(counts) < sum(region_count(img, (7, col), c1) for col in range(1, 9))
    # GATE cells are marked in their robot's colour; a plain covered cell has no such pixels
    for cell in gates["2"]:
        assert region_count(img, cell, c2) > S
    assert region_count(img, (2, 2), c2) == 0
    # the legend shows both robots' line samples in the margin
    margin = np.asarray(img.crop((MARGIN + COLS * S + MARGIN, 0, size[0], size[1])))
    for colour in (c1, c2):
        assert np.all(margin == np.array(colour, np.uint8), axis=-1).sum() > 20


def test_a_failed_robots_gate_cells_are_not_drawn(tmp_path):
    """The GATE cells a failed robot had open died with it: not outlined (the in-process engine's
    figure drew them, the distributed one, which has no planners, did not; the viewer clears them)."""
    plan, grid, report, gates = fake_run()
    report["robots"]["2"]["status"] = "failed"
    out = tmp_path / "failed.png"
    render_figure(out, plan, grid, report, gates=gates, scale=S)
    img = Image.open(out).convert("RGB")
    for cell in gates["2"]:
        assert region_count(img, cell, robot_colour("2")) == 0, cell
        assert pixel(img, cell, 4, 4) == STATE_COLOURS[COVERED]


def test_figure_is_deterministic_and_defaults(tmp_path):
    plan, grid, report, gates = fake_run()
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    render_figure(a, plan, grid, report, gates=gates)
    render_figure(b, plan, grid, report, gates=gates)
    assert a.read_bytes() == b.read_bytes()
    size = render_figure(tmp_path / "c.png", plan, grid, {"robots": {}})  # bare report, no gates
    assert Image.open(tmp_path / "c.png").size == size


def test_summary_numbers_and_bad_grid(tmp_path):
    plan, grid, report, _ = fake_run()
    lines = summary_lines(report)
    assert "repetition rate: 5.26% of moves" in lines and "coverable cells: 76" in lines
    assert "makespan: 40 ticks" in lines and "covered cells: 74" in lines
    with pytest.raises(ValueError):
        render_figure(tmp_path / "x.png", plan, grid[:, :5], report)


def test_figure_cli_from_report(tmp_path):
    import json

    from misc_world.viz.figure import grid_from_report, main

    (tmp_path / "m.txt").write_text("1..#\n....\n...2\n")
    report = {"map": "m", "grid": {"rows": 3, "cols": 4, "cell_size": 10.0}, "coverable_cells": 11,
              "robots": {"1": {"path": [[0, 0], [0, 1], [1, 1]], "moves": 2},
                         "2": {"path": [[2, 3], [2, 2]], "moves": 1}}}
    (tmp_path / "r.json").write_text(json.dumps(report))
    out = tmp_path / "f.png"
    assert main(["--map", str(tmp_path / "m.txt"), "--report", str(tmp_path / "r.json"), "--out", str(out),
                 "--scale", "20"]) == 0
    img = Image.open(out).convert("RGB")
    assert img.size[0] == MARGIN + 4 * 20 + MARGIN + PANEL_W
    from misc_world.floorplan import load

    g = grid_from_report(load(str(tmp_path / "m.txt")), report)
    assert g[0, 3] == OBSTACLE and g[1, 1] == COVERED and g[1, 3] == UNKNOWN
    x, y = cell_origin((1, 0), 20)
    assert img.getpixel((x + 3, y + 3)) == STATE_COLOURS[UNKNOWN]


def test_a_move_the_geometry_closes_is_drawn_dashed_with_a_legend_line_not_as_a_wall(tmp_path):
    # tests/maps/thin_wall.json: a wall stub at x = 40, y 33-38 closes the move between cells (1, 1) and (1, 2)
    # (border x = 40, y 20-40).  Before: that border was drawn solid black over its whole length, a wall where
    # there is none (across a door, through a round obstacle on other plans), and the legend did not say it
    from conftest import MAPS

    from misc_world.floorplan import load
    from misc_world.viz.figure import EDGE_BLOCKED, WALL

    plan = load(str(MAPS / "thin_wall.json"))
    assert ((1, 1), (1, 2)) in plan.edge_blocked
    grid = np.where(plan.blocked, OBSTACLE, COVERED).astype(np.uint8)
    report = {"robots": {}, "map": "thin_wall"}
    out = tmp_path / "t.png"
    render_figure(out, plan, grid, report, scale=S)
    img = np.asarray(Image.open(out).convert("RGB"))
    x = MARGIN + 2 * S  # the border between columns 1 and 2
    column = [tuple(img[MARGIN + TITLE_H + y, x]) for y in range(S + 1, 2 * S - 1)]  # row 1's side
    dark = [c for c in column if c in (tuple(EDGE_BLOCKED), tuple(WALL))]
    assert 0 < len(dark) < len(column) - 2, column  # dashed: on and off along the border
    legend = img[:, MARGIN + plan.cols * S + MARGIN:]
    assert np.all(legend == np.array(EDGE_BLOCKED, np.uint8), axis=-1).sum() > 0  # its legend sample
    # an ASCII-like plan (no geometry): its thin walls between free cells are the walls, drawn solid
    plan2, grid2, report2, _ = fake_run()
    render_figure(tmp_path / "a.png", plan2, grid2, report2, scale=S)
    img2 = np.asarray(Image.open(tmp_path / "a.png").convert("RGB"))
    x2 = MARGIN + 3 * S
    column2 = [tuple(img2[MARGIN + TITLE_H + y, x2]) for y in range(2, S - 2)]
    assert all(c == tuple(WALL) for c in column2), column2


def test_a_wide_blocked_margin_is_cropped(tmp_path):
    """A plan whose free cells sit inside a wide blocked border (a ROS map's unknown margin) is drawn
    cropped to them and one cell around, at the scale of that window (before, the whole 96 x 96 cells of
    turtlebot3_world at 7 pixels a cell: its free part a small patch in a grey square)."""
    from misc_world.viz.figure import default_scale, map_window

    rows, cols = 60, 80
    blocked = np.ones((rows, cols), bool)
    blocked[20:26, 30:40] = False  # free cells: rows 20..25, cols 30..39
    plan = FloorPlan("margin", blocked, 20.0, starts={"1": (20, 30)})
    assert map_window(blocked) == (19, 27, 29, 41)
    assert map_window(np.ones((3, 4), bool)) == (0, 3, 0, 4)  # nothing free: the whole map
    grid = np.where(blocked, OBSTACLE, COVERED).astype(np.uint8)
    grid[22, 33] = PLANNED
    path = [[20, c] for c in range(30, 40)] + [[r, 39] for r in range(21, 26)]
    report = {"map": "margin", "robots": {"1": {"start": [20, 30], "moves": len(path) - 1, "status": "done",
                                                "path": path}}}
    out = tmp_path / "m.png"
    w, h = render_figure(out, plan, grid, report, gates={"1": [(25, 30)]})
    s = default_scale(8, 12)
    assert s == 32 and w == MARGIN + 12 * s + MARGIN + PANEL_W
    img = Image.open(out).convert("RGB")

    def at(r, c):  # cell (r, c) is drawn at window cell (r - 19, c - 29)
        x, y = cell_origin((r - 19, c - 29), s)
        return img.getpixel((x + 4, y + 4))

    assert at(22, 33) == STATE_COLOURS[PLANNED]
    assert at(24, 35) == STATE_COLOURS[COVERED]
    assert at(19, 29) == STATE_COLOURS[OBSTACLE]
    x, y = cell_origin((25 - 19, 30 - 29), s)  # the GATE cell, outlined in robot 1's colour
    arr = np.asarray(img.crop((x, y, x + s, y + s)))
    assert np.all(arr == np.array(robot_colour("1"), np.uint8), axis=-1).sum() > s
    # the path along row 20 runs through the window's row 1
    x, y = cell_origin((1, 5), s)
    arr = np.asarray(img.crop((x, y, x + s, y + s)))
    assert np.all(arr == np.array(robot_colour("1"), np.uint8), axis=-1).sum() >= s // 2
