"""A PNG picture of a finished run, in the spirit of the paper's Figure 4 (Pillow only).

Cells are shaded by their final state (unknown, planned, covered; obstacles grey), each robot's
trajectory (``report["robots"][id]["path"]``, cells ``[row, col]``) is drawn through the cell centres
in its own colour and line style (solid, dashed, dotted, dash-dot, ...), GATE cells are outlined and
hatched in their robot's colour, and a margin on the right holds the legend and the summary numbers
(coverable, covered, repetition rate, makespan, moves per robot).  The output depends only on the
inputs: the same run gives the same bytes.

Layout (``scale`` pixels per cell): the map starts at ``(MARGIN, MARGIN + TITLE_H)``; cell ``(r, c)``
covers pixels ``x in [x0 + c*scale, x0 + (c+1)*scale)``, ``y in [y0 + r*scale, y0 + (r+1)*scale)``
(:func:`cell_origin`), which the tests use to check pixels.  A plan whose free cells sit inside a wide
blocked border (a ROS map: its unknown margin is blocked) is drawn cropped to them and one cell around
(:func:`map_window`): cell ``(r, c)`` then starts at ``cell_origin((r - r0, c - c0), scale)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from misc_mapstore.protocol.cells import Cell, robot_order
from misc_mapstore.protocol.lattice import COVERED, OBSTACLE, PLANNED, UNKNOWN
from misc_mapstore.viz.palette import STATE_COLOURS, blocked_outline_segments, map_window, robot_colour

MARGIN = 16
TITLE_H = 28
PANEL_W = 300
BACKGROUND = (255, 255, 255)
GRID_LINE = (215, 215, 215)
WALL = (25, 25, 25)
EDGE_BLOCKED = (25, 25, 26)  # on a geometric plan: a move between two free cells the geometry closes (dashed)
TEXT = (20, 20, 20)
# a true obstacle no robot ever bumped (blocked in the plan, unknown in the map): darker than sensed
UNSENSED_OBSTACLE = (150, 150, 150)
LINE_STYLES = ("solid", "dashed", "dotted", "dash-dot")


def default_scale(rows: int, cols: int) -> int:
    """Pixels per cell: about 900 x 700 pixels for the map, between 6 and 32 per cell."""
    return int(max(6, min(32, 900 // max(cols, 1), 700 // max(rows, 1))))


def cell_origin(cell: Cell, scale: int) -> tuple[int, int]:
    """Top-left pixel of a cell in the figure."""
    return (MARGIN + cell[1] * scale, MARGIN + TITLE_H + cell[0] * scale)


def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError, ImportError):  # old Pillow or no FreeType: the bitmap font
        return ImageFont.load_default()


def _centre(cell: Sequence[int], scale: int, offset: float, at: tuple[int, int] = (0, 0)) -> tuple[float, float]:
    x0, y0 = cell_origin((int(cell[0]) - at[0], int(cell[1]) - at[1]), scale)
    return (x0 + scale / 2.0 + offset, y0 + scale / 2.0 + offset)


def _pattern(style: str, width: int, scale: int) -> list[float] | None:
    """On/off lengths in pixels for a line style (None: solid)."""
    if style == "dashed":
        return [max(scale * 0.55, 3.0 * width), max(scale * 0.3, 2.0 * width)]
    if style == "dotted":
        return [float(width), max(scale * 0.22, 2.0 * width)]
    if style == "dash-dot":
        gap = max(scale * 0.22, 2.0 * width)
        return [max(scale * 0.55, 3.0 * width), gap, float(width), gap]
    return None


def _draw_polyline(draw: ImageDraw.ImageDraw, pts: list[tuple[float, float]], colour, width: int,
                   style: str, scale: int) -> None:
    if len(pts) < 2:
        return
    pattern = _pattern(style, width, scale)
    if pattern is None:
        draw.line(pts, fill=colour, width=width, joint="curve")
        return
    # walk the polyline, carrying the dash phase across vertices
    idx, left, on = 0, pattern[0], True
    for (ax, ay), (bx, by) in zip(pts, pts[1:], strict=False):
        seg = math.hypot(bx - ax, by - ay)
        pos = 0.0
        while pos < seg - 1e-9:
            step = min(left, seg - pos)
            if on:
                t0, t1 = pos / seg, (pos + step) / seg
                p0 = (ax + (bx - ax) * t0, ay + (by - ay) * t0)
                p1 = (ax + (bx - ax) * t1, ay + (by - ay) * t1)
                if style == "dotted" or (style == "dash-dot" and idx == 2):
                    r = width / 2.0 + 0.5
                    draw.ellipse([p0[0] - r, p0[1] - r, p0[0] + r, p0[1] + r], fill=colour)
                else:
                    draw.line([p0, p1], fill=colour, width=width)
            pos += step
            left -= step
            if left <= 1e-9:
                idx = (idx + 1) % len(pattern)
                left, on = pattern[idx], idx % 2 == 0


def _cell_fill(state: int, blocked: bool) -> tuple[int, int, int]:
    if state == UNKNOWN and blocked:
        return UNSENSED_OBSTACLE
    return STATE_COLOURS[state]


def _fmt_rate(x: Any) -> str:
    return "-" if x is None else f"{100.0 * float(x):.2f}%"


def summary_lines(report: dict) -> list[str]:
    """The summary numbers printed in the margin."""
    lines = [
        f"coverable cells: {report.get('coverable_cells', '-')}",
        f"covered cells: {report.get('covered_cells', '-')}",
    ]
    if report.get("walled_off_cells"):
        lines.append(f"walled off: {report['walled_off_cells']}")
    lines += [
        f"complete: {'yes' if report.get('complete') else 'no'}",
        f"total moves: {report.get('total_moves', '-')}",
        f"repetition rate: {_fmt_rate(report.get('repetition_rate'))} of moves",
        f"paper's (moves - N) / N: {_fmt_rate(report.get('paper_repetition_rate'))}",
        "makespan: " + (f"{report['makespan_ticks']} ticks" if report.get("makespan_ticks") is not None
                        else "- (not all covered)"),
    ]
    if report.get("lower_bound_moves") is not None:
        lines.append(f"lower bound: {report['lower_bound_moves']} moves")
    return lines


def render_figure(path: str | Path, plan: Any, final_grid: np.ndarray, report: dict,
                  gates: dict[str, list[Cell]] | None = None, scale: int | None = None) -> tuple[int, int]:
    """Write the figure of a finished run to ``path`` (PNG); return its (width, height) in pixels.

    ``plan`` is the FloorPlan (for the blocked cells, thin walls and geometry), ``final_grid`` the
    store's final (rows, cols) grid of cell states (or a Grid), ``report`` the run report
    (misc-report/1), ``gates`` each robot's GATE cells at the end.
    """
    grid = np.asarray(getattr(final_grid, "array", final_grid), dtype=np.uint8)
    blocked = np.asarray(plan.blocked, dtype=bool)
    if blocked.shape != grid.shape:
        raise ValueError(f"grid {grid.shape} does not match the plan {blocked.shape}")
    # the drawn window: a ROS map's wide blocked margin is left out (before, its free part filled a
    # tenth of the picture, 7 pixels a cell); cell (r, c) is drawn at window cell (r - r0, c - c0)
    rows, cols = blocked.shape  # a geometric plan's walls and frame are drawn whole: no window
    wr0, wr1, wc0, wc1 = map_window(blocked) if getattr(plan, "geometry", None) is None else (0, rows, 0, cols)
    at = (wr0, wc0)
    rows, cols = wr1 - wr0, wc1 - wc0
    s = int(scale) if scale else default_scale(rows, cols)
    robots: dict[str, dict] = dict(sorted((report.get("robots") or {}).items(), key=lambda kv: robot_order(str(kv[0]))))
    # a failed robot's GATE cells died with it (as the viewer clears them): not drawn
    gates = {str(k): list(v) for k, v in sorted((gates or {}).items(), key=lambda kv: robot_order(str(kv[0])))
             if (robots.get(str(k)) or {}).get("status") != "failed"}

    font = _font(13)
    small = _font(11)
    title_font = _font(16)
    line_h = 18
    # on a geometric plan the walls are the true geometry, drawn black; a move it closes between two free cells
    # (a wall's round end, a corner) is drawn on the cells' border in its own colour, with a legend line
    # (before: black too, as a wall where there is none, e.g. across a door or through a round obstacle)
    closed_moves = sorted(getattr(plan, "edge_blocked", ()) or ())
    edge_colour = EDGE_BLOCKED if getattr(plan, "geometry", None) is not None else WALL
    legend_lines = 4 + 1 + 1 + 2 * len(robots) + 1 + len(summary_lines(report)) + 2 + \
        (1 if closed_moves and edge_colour == EDGE_BLOCKED else 0)
    map_w, map_h = cols * s, rows * s
    width = MARGIN + map_w + MARGIN + PANEL_W
    height = max(MARGIN + TITLE_H + map_h + MARGIN, MARGIN + TITLE_H + legend_lines * line_h + MARGIN)
    img = Image.new("RGB", (width, height), BACKGROUND)
    draw = ImageDraw.Draw(img)
    x0, y0 = MARGIN, MARGIN + TITLE_H
    wx0, wy0 = x0 - wc0 * s, y0 - wr0 * s  # where cell (0, 0) of the whole map would be: world drawing

    # title
    title = f"MISC - {report.get('map', getattr(plan, 'name', ''))}, {len(robots)} robots"
    draw.text((MARGIN, MARGIN), title, fill=TEXT, font=title_font)

    # cells
    for r in range(rows):
        for c in range(cols):
            px, py = x0 + c * s, y0 + r * s
            draw.rectangle([px, py, px + s - 1, py + s - 1],
                           fill=_cell_fill(int(grid[wr0 + r, wc0 + c]), bool(blocked[wr0 + r, wc0 + c])))
    if s >= 8:
        for r in range(rows + 1):
            draw.line([(x0, y0 + r * s), (x0 + map_w, y0 + r * s)], fill=GRID_LINE, width=1)
        for c in range(cols + 1):
            draw.line([(x0 + c * s, y0), (x0 + c * s, y0 + map_h)], fill=GRID_LINE, width=1)

    # GATE cells: outline and hatch in the robot's colour
    gw = max(1, s // 10)
    for robot, gate_cells in gates.items():
        col = robot_colour(robot)
        for cell in gate_cells:
            if not (wr0 <= int(cell[0]) < wr1 and wc0 <= int(cell[1]) < wc1):
                continue
            px, py = cell_origin((int(cell[0]) - wr0, int(cell[1]) - wc0), s)
            draw.rectangle([px + 1, py + 1, px + s - 2, py + s - 2], outline=col, width=gw)
            for k in range(s // 4, 2 * s, max(4, s // 3)):
                a = (px + max(0, k - s), py + min(k, s) - 1)
                b = (px + min(k, s) - 1, py + max(0, k - s))
                draw.line([a, b], fill=col, width=1)

    # walls: true geometry, or the outlines of blocked cells, plus thin walls between free cells
    wall_w = max(2, s // 8)
    geom = getattr(plan, "geometry", None)
    k = s / float(plan.cell_size)
    if geom is not None:
        for w in geom.walls:
            draw.line([(wx0 + w.a[0] * k, wy0 + w.a[1] * k), (wx0 + w.b[0] * k, wy0 + w.b[1] * k)], fill=WALL,
                      width=max(wall_w, int(round(w.thickness * k))))
        for poly in geom.polygons:
            pts = [(wx0 + px * k, wy0 + py * k) for px, py in poly]
            draw.line([*pts, pts[0]], fill=WALL, width=wall_w)
    # with a true geometry the rasterised outline is secondary: thin and grey
    out_colour, out_w = ((80, 80, 80), 1) if geom is not None else (WALL, wall_w)
    for seg in blocked_outline_segments(blocked, s):
        draw.line([(wx0 + seg[0][0], wy0 + seg[0][1]), (wx0 + seg[1][0], wy0 + seg[1][1])], fill=out_colour,
                  width=out_w)
    edge_w = wall_w if edge_colour == WALL else max(2, wall_w // 2)
    for a, b in closed_moves:
        (r0, c0), (r1, c1) = a, b
        if r0 == r1:
            xx = wx0 + max(c0, c1) * s
            seg = [(xx, wy0 + r0 * s), (xx, wy0 + (r0 + 1) * s)]
        else:
            yy = wy0 + max(r0, r1) * s
            seg = [(wx0 + c0 * s, yy), (wx0 + (c0 + 1) * s, yy)]
        if edge_colour == WALL:
            draw.line(seg, fill=WALL, width=edge_w)
        else:
            _draw_polyline(draw, seg, edge_colour, edge_w, "dashed", max(4, s // 3))

    # trajectories, each robot slightly offset so overlapping paths stay visible
    lw = max(2, s // 7)
    n = len(robots)
    styles: dict[str, str] = {}
    for i, (robot, info) in enumerate(robots.items()):
        colour = robot_colour(robot)
        style = LINE_STYLES[i % len(LINE_STYLES)]
        styles[robot] = style
        offset = (i - (n - 1) / 2.0) * max(1.0, s * 0.1)
        cells = [tuple(p) for p in (info.get("path") or [])]
        pts = [_centre(p, s, offset, at) for p in cells]
        _draw_polyline(draw, pts, colour, lw, style, s)
        if pts:
            rr_ = max(3.0, s * 0.22)
            sx, sy = pts[0]
            draw.ellipse([sx - rr_, sy - rr_, sx + rr_, sy + rr_], fill=colour, outline=TEXT)
            ex, ey = pts[-1]
            draw.rectangle([ex - rr_, ey - rr_, ex + rr_, ey + rr_], outline=colour, width=max(2, lw))

    # legend and summary in the right margin
    lx = MARGIN + map_w + MARGIN
    ly = y0
    draw.text((lx, ly), "cells", fill=TEXT, font=font)
    ly += line_h
    sw = 14
    for label, colour in (("unknown", STATE_COLOURS[UNKNOWN]), ("planned", STATE_COLOURS[PLANNED]),
                          ("obstacle", STATE_COLOURS[OBSTACLE]), ("covered", STATE_COLOURS[COVERED])):
        draw.rectangle([lx, ly + 1, lx + sw, ly + 1 + sw], fill=colour, outline=GRID_LINE)
        draw.text((lx + sw + 8, ly), label, fill=TEXT, font=small)
        ly += line_h
    draw.rectangle([lx, ly + 1, lx + sw, ly + 1 + sw], outline=TEXT, width=2)
    draw.line([(lx + 3, ly + sw - 2), (lx + sw - 2, ly + 3)], fill=TEXT, width=1)
    draw.text((lx + sw + 8, ly), "GATE cell (robot's colour)", fill=TEXT, font=small)
    ly += line_h
    if closed_moves and edge_colour == EDGE_BLOCKED:
        _draw_polyline(draw, [(lx, ly + 8), (lx + sw + 6, ly + 8)], EDGE_BLOCKED, edge_w, "dashed", 12)
        draw.text((lx + sw + 8, ly), "move the geometry closes (not a wall)", fill=TEXT, font=small)
        ly += line_h
    ly += 6
    draw.text((lx, ly), "robots (o start, [] end)", fill=TEXT, font=font)
    ly += line_h
    for robot, info in robots.items():
        colour = robot_colour(robot)
        _draw_polyline(draw, [(lx, ly + 8), (lx + 40, ly + 8)], colour, lw, styles[robot], max(s, 12))
        status = info.get("status", "")
        draw.text((lx + 48, ly), f"robot {robot}: {info.get('moves', len(info.get('path') or []) - 1)} moves",
                  fill=TEXT, font=small)
        ly += line_h
        detail = f"{styles[robot]}, {status}" + (f", new cells {info['new_cells']}" if "new_cells" in info else "")
        draw.text((lx + 48, ly - 3), detail, fill=(90, 90, 90), font=small)
        ly += line_h
    ly += 6
    draw.text((lx, ly), "summary", fill=TEXT, font=font)
    ly += line_h
    for line in summary_lines(report):
        draw.text((lx, ly), line, fill=TEXT, font=small)
        ly += line_h

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    img.save(out, format="PNG", optimize=False)
    return img.size


def grid_from_report(plan: Any, report: dict) -> np.ndarray:
    """An approximate final grid when the store's is not at hand: every cell on a robot's path
    COVERED, the plan's blocked cells OBSTACLE, the rest UNKNOWN."""
    grid = np.where(np.asarray(plan.blocked, dtype=bool), OBSTACLE, UNKNOWN).astype(np.uint8)
    for info in (report.get("robots") or {}).values():
        for r, c in info.get("path") or ():
            if 0 <= r < grid.shape[0] and 0 <= c < grid.shape[1]:
                grid[r, c] = COVERED
    return grid


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m misc_world.viz.figure --map paper --report run.json --out run.png``"""
    import argparse
    import json

    from misc_world.floorplan import load

    ap = argparse.ArgumentParser(prog="python -m misc_world.viz.figure", description=main.__doc__)
    ap.add_argument("--map", required=True, help="the run's map (built-in name or file)")
    ap.add_argument("--report", required=True, help="the run's report (misc-report/1 JSON)")
    ap.add_argument("--out", required=True, help="PNG file to write")
    ap.add_argument("--scale", type=int, default=None, help="pixels per cell")
    args = ap.parse_args(argv)
    report = json.loads(Path(args.report).read_text())
    cell = (report.get("grid") or {}).get("cell_size")
    plan = load(args.map, cell)
    w, h = render_figure(args.out, plan, grid_from_report(plan, report), report, scale=args.scale)
    print(f"wrote {args.out} ({w}x{h})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
