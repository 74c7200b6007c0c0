"""Geometric floor plans (``.json``): walls and polygons in world units, rasterised to robot-sized cells.

Format (world coordinates: x right, y down, origin top-left, in the same units as the robot diameter)::

    {
      "size": [900, 700],
      "walls": [{"from": [0, 300], "to": [400, 300], "thickness": 10}],
      "obstacles": [[[500, 450], [650, 600], [420, 600]]],
      "starts": {"1": [10, 690]},
      "name": "optional", "description": "optional"
    }

``size`` is the ``[width, height]`` of the floor; everything outside it is blocked, and the grid has
``floor(width / d)`` columns and ``floor(height / d)`` rows for robot diameter ``d`` (default 20).
A wall is every point within ``thickness / 2`` of the segment ``from``-``to`` (a capsule, what a
``pymunk.Segment`` with radius ``thickness / 2`` is); ``thickness`` may be 0 (a thin wall).  An
obstacle is a simple polygon (3 or more distinct vertices in order around it, any winding; one whose
edges cross or touch is an error; the physics may need to split a non-convex one).  A key given twice
in one object is an error.  ``starts`` maps robot ids to world points; a start is the cell containing its point.
The floor's outer edge is not part of the geometry: the physics bounds the world by
``[0, width] x [0, height]`` itself.

The ground truth (``robot_truth``): the robot's body is a disc of ``BODY_FRACTION`` (0.9) of a cell,
so ``--robot-diameter`` D gives cells of D / 0.9 (default D = 18: cells of 20).  A cell is blocked where
the body centred on the cell overlaps geometry, touching included (within a tiny epsilon).
``edge_blocked`` holds the pairs of free 4-adjacent cells between which the swept body (the stadium from
one centre to the other) would touch geometry, e.g. a short wall stub beside the line between the two
centres.  For every blocked move, the distance the body drives before it touches geometry decides
whether a robot at rest feels it (``felt``) or finds it by a bump.  The physics world and the grid
engine both use this one table.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from misc_mapstore.protocol.cells import STEPS, Cell
from misc_world.floorplan.errors import MapError, read_map_text
from misc_world.floorplan.plan import (
    BODY_FRACTION,
    BUMPER_TRAVEL,
    DEFAULT_CELL_SIZE,
    TOUCH_EPS,
    FloorPlan,
    Geometry,
    Point,
    Wall,
    cell_size_of,
    robot_diameter_for,
)

DEFAULT_ROBOT_DIAMETER = 18.0
KNOWN_KEYS = {"size", "walls", "obstacles", "starts", "name", "description"}
MAX_CELLS = 16_000_000  # 4000 x 4000: beyond that the rasteriser's arrays get too large


# ---- vectorised geometry -------------------------------------------------------------------------

def closest_on_segments(px, py, ax, ay, bx, by) -> tuple[np.ndarray, np.ndarray]:
    """The points of segments ``a``-``b`` nearest to points ``(px, py)`` (numpy broadcasting)."""
    dx, dy = bx - ax, by - ay
    den = dx * dx + dy * dy
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(den > 0, ((px - ax) * dx + (py - ay) * dy) / np.where(den > 0, den, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    return ax + t * dx, ay + t * dy


def point_segment_distance(px, py, ax, ay, bx, by) -> np.ndarray:
    """Distance from points ``(px, py)`` to segments ``a``-``b`` (numpy broadcasting)."""
    qx, qy = closest_on_segments(px, py, ax, ay, bx, by)
    return np.hypot(px - qx, py - qy)


def segment_segment_distance(p0x, p0y, p1x, p1y, q0x, q0y, q1x, q1y) -> np.ndarray:
    """Distance between segments ``p0``-``p1`` and ``q0``-``q1`` (0 where they cross)."""
    d = np.minimum(
        np.minimum(point_segment_distance(p0x, p0y, q0x, q0y, q1x, q1y),
                   point_segment_distance(p1x, p1y, q0x, q0y, q1x, q1y)),
        np.minimum(point_segment_distance(q0x, q0y, p0x, p0y, p1x, p1y),
                   point_segment_distance(q1x, q1y, p0x, p0y, p1x, p1y)))

    def cross(ax, ay, bx, by, cx, cy):
        return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)

    o1 = cross(p0x, p0y, p1x, p1y, q0x, q0y)
    o2 = cross(p0x, p0y, p1x, p1y, q1x, q1y)
    o3 = cross(q0x, q0y, q1x, q1y, p0x, p0y)
    o4 = cross(q0x, q0y, q1x, q1y, p1x, p1y)
    crossing = (o1 * o2 < 0) & (o3 * o4 < 0)
    return np.where(crossing, 0.0, d)


def point_in_polygon(px, py, polygon: tuple[Point, ...]) -> np.ndarray:
    """Even-odd rule: True for points strictly inside (boundary points may go either way)."""
    inside = np.zeros(np.broadcast(px, py).shape, dtype=bool)
    n = len(polygon)
    for i in range(n):
        (x1, y1), (x2, y2) = polygon[i], polygon[(i + 1) % n]
        if y1 == y2:
            continue
        straddles = (y1 > py) != (y2 > py)
        x_at = x1 + (py - y1) * (x2 - x1) / (y2 - y1)
        inside ^= straddles & (px < x_at)
    return inside


def polygon_edges(polygon: tuple[Point, ...]):
    n = len(polygon)
    for i in range(n):
        yield polygon[i], polygon[(i + 1) % n]


# ---- the ground truth for the robot's body ----------------------------------------------------

def grid_shape(geometry: Geometry, cell_size: float) -> tuple[int, int]:
    rows = int(math.floor(geometry.height / cell_size + 1e-9))
    cols = int(math.floor(geometry.width / cell_size + 1e-9))
    return rows, cols


def wall_radius(wall: Wall, cell_size: float) -> float:
    """The half-thickness a wall has for every engine (a thin wall is 1e-3 of a cell thick, as in the
    physics world, where a segment needs some radius)."""
    return max(wall.thickness / 2.0, 1e-3 * cell_size)


def _primitives(geometry: Geometry, rows: int, cols: int, s: float) -> np.ndarray:
    """The fixed geometry's boundary as capsules, one row ``(ax, ay, bx, by, radius)`` each: the walls,
    the polygons' edges (radius 0) and the frame the physics world puts around the grid."""
    rows_ = [(w.a[0], w.a[1], w.b[0], w.b[1], wall_radius(w, s)) for w in geometry.walls]
    w, h = cols * s, rows * s
    for poly in geometry.polygons:
        rows_ += [(x1, y1, x2, y2, 0.0) for (x1, y1), (x2, y2) in polygon_edges(poly)]
    rows_ += [(0.0, 0.0, w, 0.0, 0.0), (w, 0.0, w, h, 0.0), (w, h, 0.0, h, 0.0), (0.0, h, 0.0, 0.0, 0.0)]
    return np.array(rows_, dtype=np.float64).reshape(-1, 5)


class _Near:
    """For segments starting at ``(ox, oy)`` and at most ``length`` long, the primitives that may come
    within ``within`` of them: the others are farther than ``within`` from every such segment (their
    distance to the start, less ``length``, is), so a test ``clearance <= within`` never needs them.
    ``clearance`` then gives, per segment, the distance to the geometry (0 where the segment crosses it;
    a segment's first point is never inside a polygon, so crossing into one crosses an edge) where it is
    at most ``within``, and a number above ``within`` elsewhere: from the few primitives near each
    segment rather than all of them (a plan's ground truth is computed several times faster)."""

    def __init__(self, prims: np.ndarray, ox: np.ndarray, oy: np.ndarray, length: float, within: float,
                 chunk: int = 256) -> None:
        slack = 1e-6 * max(length, within, 1.0)  # rounding: one primitive too many changes no minimum
        # each primitive's box, widened by how near a segment's start must come to it: a chunk of starts
        # (a few rows of cells: the starts come row by row) needs only the primitives whose box meets the
        # chunk's, the same ones in the same order as testing them all (before, every start against every
        # primitive: 14 s and 850 MB for one 5,000-point polygon on a 100 x 100 grid)
        reach = prims[:, 4] + length + within + 2.0 * slack
        lo_x = np.minimum(prims[:, 0], prims[:, 2]) - reach
        hi_x = np.maximum(prims[:, 0], prims[:, 2]) + reach
        lo_y = np.minimum(prims[:, 1], prims[:, 3]) - reach
        hi_y = np.maximum(prims[:, 1], prims[:, 3]) + reach
        seg, prim = [], []
        for i in range(0, ox.size, chunk):
            j = slice(i, i + chunk)
            cx, cy = ox[j], oy[j]
            sel = np.flatnonzero((lo_x <= cx.max()) & (hi_x >= cx.min()) & (lo_y <= cy.max()) & (hi_y >= cy.min()))
            if sel.size == 0:
                continue
            ax, ay, bx, by, rad = (prims[sel, k][None, :] for k in range(5))
            d0 = point_segment_distance(cx[:, None], cy[:, None], ax, ay, bx, by) - rad
            s_, p_ = np.nonzero(d0 - length <= within + slack)
            seg.append(s_ + i)
            prim.append(sel[p_])
        self.n = ox.size
        self.seg = np.concatenate(seg) if seg else np.zeros(0, dtype=np.intp)  # sorted by segment
        self.prim = np.concatenate(prim) if prim else np.zeros(0, dtype=np.intp)
        self.within = within
        self.pr = prims[self.prim]

    def clearance(self, p0x, p0y, p1x, p1y) -> np.ndarray:
        out = np.full(self.n, self.within + 1.0)
        if self.seg.size:
            k, pr = self.seg, self.pr
            d = segment_segment_distance(p0x[k], p0y[k], p1x[k], p1y[k], pr[:, 0], pr[:, 1], pr[:, 2], pr[:, 3])
            np.minimum.at(out, k, d - pr[:, 4])
        return out


def robot_truth(geometry: Geometry, cell_size: float, body_fraction: float = BODY_FRACTION):
    """The one ground truth of a geometric plan for a robot body of ``body_fraction`` cells.

    Returns ``(blocked, edge_blocked, felt, bump_travel, bump_proofs)`` as ``FloorPlan`` holds them: a cell is
    blocked where the body centred on it touches geometry (touching within ``TOUCH_EPS`` counts); a pair
    of free 4-adjacent cells is edge-blocked where the body swept from one centre to the other touches
    geometry; for every blocked move of a free cell (towards a blocked cell, across a blocked edge or off
    the grid), ``bump_travel`` is how far the body drives before it first touches geometry (bisection on
    the swept segment's clearance, which only falls as the segment grows) and ``felt`` has the move's
    direction bit set where that is at most ``BUMPER_TRAVEL`` of a cell; ``bump_proofs`` has the moves found
    by a bump whose point of contact (the geometry nearest to the body where it first touches) lies inside
    the body's disc at the destination, which is therefore blocked: the robot, knowing where its bumper
    was pressed and how far it drove, knows the cell is blocked (elsewhere the contact may be geometry
    between the two cells, and the destination may be free).
    """
    rows, cols = grid_shape(geometry, cell_size)
    s = float(cell_size)
    reach = body_fraction * s / 2.0 + TOUCH_EPS * s  # the body's radius, touching counts as overlap
    prims = _primitives(geometry, rows, cols, s)
    cy, cx = np.mgrid[0:rows, 0:cols].astype(np.float64)
    cx = (cx + 0.5) * s
    cy = (cy + 0.5) * s
    blocked = np.zeros((rows, cols), dtype=bool)
    for ax, ay, bx, by, rad in prims.tolist():
        # only the cells whose centres lie in the primitive's box widened by its reach, and one cell more
        # (the others are farther: before, every primitive was measured against the whole grid)
        r = rad + reach
        c0 = max(0, int(np.floor(min(ax, bx) - r) // s) - 1)
        c1 = min(cols, int(np.floor(max(ax, bx) + r) // s) + 2)
        r0 = max(0, int(np.floor(min(ay, by) - r) // s) - 1)
        r1 = min(rows, int(np.floor(max(ay, by) + r) // s) + 2)
        if c0 >= c1 or r0 >= r1:
            continue
        win = (slice(r0, r1), slice(c0, c1))
        blocked[win] |= point_segment_distance(cx[win], cy[win], ax, ay, bx, by) - rad <= reach
    for poly in geometry.polygons:
        blocked |= point_in_polygon(cx, cy, poly)

    pairs: list[tuple[Cell, Cell]] = []
    free = ~blocked
    for dr, dc in ((0, 1), (1, 0)):
        both = free[: rows - dr, : cols - dc] & free[dr:, dc:]
        rr, cc = np.nonzero(both)
        if rr.size == 0:
            continue
        ax, ay = (cc + 0.5) * s, (rr + 0.5) * s
        hit = _Near(prims, ax, ay, s, reach).clearance(ax, ay, ax + dc * s, ay + dr * s) <= reach
        for r, c in zip(rr[hit].tolist(), cc[hit].tolist(), strict=True):
            pairs.append(((r, c), (r + dr, c + dc)))
    edges = frozenset(pairs)

    # every blocked move of a free cell, and where the body first touches geometry on it
    felt = np.zeros((rows, cols), dtype=np.uint8)
    travel: dict[tuple[Cell, int], float] = {}
    proofs: set[tuple[Cell, int]] = set()
    pad = np.ones((rows + 2, cols + 2), dtype=bool)
    pad[1:-1, 1:-1] = blocked
    moves = []
    for d, (dr, dc) in enumerate(STEPS):
        nb = pad[1 + dr: 1 + dr + rows, 1 + dc: 1 + dc + cols]
        rr, cc = np.nonzero(free & nb)
        moves += [(r, c, d) for r, c in zip(rr.tolist(), cc.tolist(), strict=True)]
    for a, b in edges:
        d = 1 if b[1] == a[1] + 1 else 2
        moves += [(a[0], a[1], d), (b[0], b[1], (d + 2) % 4)]
    if moves:
        mr, mc, md = (np.array(x) for x in zip(*moves, strict=True))
        ux = np.array([0.0, 1.0, 0.0, -1.0])[md]
        uy = np.array([-1.0, 0.0, 1.0, 0.0])[md]
        ox, oy = (mc + 0.5) * s, (mr + 0.5) * s
        lo, hi = np.zeros(mr.shape), np.full(mr.shape, s)
        near = _Near(prims, ox, oy, s, reach)  # the few primitives each move may touch
        for _ in range(24):  # to 6e-8 of a cell
            mid = (lo + hi) / 2
            touch = near.clearance(ox, oy, ox + ux * mid, oy + uy * mid) <= reach
            hi = np.where(touch, mid, hi)
            lo = np.where(touch, lo, mid)
        bump = BUMPER_TRAVEL * s
        px, py = _contact_points(prims, ox + ux * hi, oy + uy * hi)
        # the contact point lies inside the body's disc at the destination: the destination is blocked,
        # and a robot that bumps there knows it (where on its bumper, how far it drove); clearly inside
        # only (numbers at the border count as outside: the cell stays a suspect)
        inside = np.hypot(px - (ox + ux * s), py - (oy + uy * s)) <= reach - PROOF_MARGIN * s
        for r, c, d, t, k in zip(mr.tolist(), mc.tolist(), md.tolist(), hi.tolist(), inside.tolist(), strict=True):
            travel[((r, c), d)] = t
            if t <= bump:
                felt[r, c] |= 1 << d
            elif k:
                dr, dc = STEPS[d]
                if not (0 <= r + dr < rows and 0 <= c + dc < cols) or blocked[r + dr, c + dc]:
                    proofs.add(((r, c), d))
    return blocked, edges, felt, travel, frozenset(proofs)


PROOF_MARGIN = 1e-3  # in cells: a contact point this far inside the destination's disc proves it blocked


def _contact_points(prims: np.ndarray, bx: np.ndarray, by: np.ndarray, chunk: int = 2048):
    """For bodies centred at ``(bx, by)`` (each touching the geometry), the point of the geometry nearest
    to each centre: where the bumper is pressed."""
    px, py = np.empty(bx.shape), np.empty(by.shape)
    ax, ay, ex, ey, rad = (prims[:, i][None, :] for i in range(5))
    for i in range(0, bx.size, chunk):
        j = slice(i, i + chunk)
        cx, cy = bx[j, None], by[j, None]
        qx, qy = closest_on_segments(cx, cy, ax, ay, ex, ey)
        dist = np.hypot(cx - qx, cy - qy)
        k = np.argmin(dist - rad, axis=1)
        rows_ = np.arange(k.size)
        qx, qy, dk, rk = qx[rows_, k], qy[rows_, k], dist[rows_, k], rad[0, k]
        with np.errstate(invalid="ignore", divide="ignore"):
            f = np.where(dk > 0, rk / np.where(dk > 0, dk, 1.0), 0.0)
        px[j] = qx + (cx[:, 0] - qx) * f
        py[j] = qy + (cy[:, 0] - qy) * f
    return px, py


def rasterise(geometry: Geometry, cell_size: float) -> tuple[np.ndarray, frozenset[tuple[Cell, Cell]]]:
    """Blocked cells and edge-blocked pairs of free cells for the robot's body (see ``robot_truth``)."""
    blocked, edges, _, _ = robot_truth(geometry, cell_size)
    return blocked, edges


def build_plan(geometry: Geometry, cell_size: float, starts_world: dict[str, Point] | None = None,
               name: str = "geometric", source: str = "<geometry>", snap_starts: bool = False) -> FloorPlan:
    """Rasterise geometry into a FloorPlan; starts are world points, each in the cell containing it.

    ``snap_starts``: a start whose cell the body does not fit in goes to the free cell whose centre is
    nearest to its point instead (a built-in's "robot in the corner" at any robot diameter); without
    it, that is an error naming the start."""
    if not cell_size > 0:
        raise MapError(source, f"robot diameter must be positive, got {cell_size}")
    rows, cols = grid_shape(geometry, cell_size)
    if rows < 1 or cols < 1:
        # the diameter that fits, said (before: 'smaller than one cell of 777.7777777777777', nothing more)
        most = robot_diameter_for(min(geometry.width, geometry.height))
        raise MapError(source, f"floor {geometry.width:g} x {geometry.height:g} is smaller than one cell of "
                       f"{cell_size:g} (robot diameter {robot_diameter_for(cell_size):g}): use --robot-diameter "
                       f"{most:g} or less")
    if rows * cols > MAX_CELLS:
        raise MapError(source, f"floor {geometry.width:g} x {geometry.height:g} at cell size {cell_size:g} "
                       f"is more than {MAX_CELLS} cells; use a larger robot diameter")
    blocked, edges, felt, travel, proofs = robot_truth(geometry, cell_size)
    if blocked.all():
        raise MapError(source, "map has no free cell at this robot diameter")
    starts: dict[str, Cell] = {}
    for rid, (x, y) in (starts_world or {}).items():
        cell = (int(math.floor(y / cell_size)), int(math.floor(x / cell_size)))
        inside = 0 <= cell[0] < rows and 0 <= cell[1] < cols
        if snap_starts and (not inside or blocked[cell]):
            # (a point in the floor's last partial row or column, dropped from the grid, snaps too)
            cell = nearest_free_cell(blocked, cell_size, (x, y), set(starts.values()))
        elif not inside:
            on_floor = 0 <= x <= geometry.width and 0 <= y <= geometry.height
            why = (f"is on the {geometry.width:g} x {geometry.height:g} floor but past its last whole cell: the "
                   f"{rows} x {cols} grid of cells of {cell_size:g} (robot diameter {robot_diameter_for(cell_size):g}) "
                   f"covers x 0..{cols * cell_size:g}, y 0..{rows * cell_size:g} (a partial cell at the floor's edge "
                   "is dropped)") if on_floor else (
                   f"is outside the {geometry.width:g} x {geometry.height:g} floor (x 0..{geometry.width:g}, "
                   f"y 0..{geometry.height:g}, y down)")
            raise MapError(source, f"start {rid} at ({x:g}, {y:g}) {why}")
        elif blocked[cell]:
            raise MapError(source, f"start {rid} at ({x:g}, {y:g}) is in cell {list(cell)} (0-based row, col), "
                           f"where a robot of diameter {robot_diameter_for(cell_size):g} (cells of "
                           f"{cell_size:g}) does not fit; move the start away from the obstacle")
        if cell in starts.values():
            other = next(k for k, v in starts.items() if v == cell)
            raise MapError(source, f"starts {other} and {rid} are in the same cell {list(cell)}")
        starts[rid] = cell
    return FloorPlan(name=name, blocked=blocked, cell_size=float(cell_size), starts=dict(sorted(starts.items())),
                     edge_blocked=edges, geometry=geometry, source=source, felt=felt, bump_travel=travel,
                     bump_proofs=proofs)


def nearest_free_cell(blocked: np.ndarray, cell_size: float, point: Point, taken: set[Cell]) -> Cell:
    """The free cell not in ``taken`` whose centre is nearest to ``point`` (ties: lowest row, col)."""
    rows, cols = np.nonzero(~blocked)
    d2 = ((cols + 0.5) * cell_size - point[0]) ** 2 + ((rows + 0.5) * cell_size - point[1]) ** 2
    for i in np.lexsort((cols, rows, d2)):
        cell = (int(rows[i]), int(cols[i]))
        if cell not in taken:
            return cell
    raise ValueError("no free cell left for a start")


# ---- JSON ----------------------------------------------------------------------------------------

MAX_COORD = 1e12  # |coordinate|, size and thickness: beyond it the geometry's squares lose all precision (at
# 1e154 they overflow: a wall of thickness 1e308 covering the floor blocked nothing, with numpy warnings)


def _is_num(x: object) -> bool:
    # abs(x) <= MAX_COORD first: it is False for NaN and infinities, and compares an integer of any size
    # exactly (before: math.isfinite of a 400-digit integer raised OverflowError, a traceback)
    return isinstance(x, int | float) and not isinstance(x, bool) and abs(x) <= MAX_COORD and math.isfinite(x)


def _point(source: str, what: str, value: object) -> Point:
    if not (isinstance(value, list) and len(value) == 2 and all(_is_num(v) for v in value)):
        raise MapError(source, f"{what} must be a point [x, y] of two numbers (at most {MAX_COORD:g} in size), "
                       f"got {json.dumps(value)[:60]}")
    return (float(value[0]), float(value[1]))


def polygon_self_contact(polygon: tuple[Point, ...]) -> tuple[int, int] | None:
    """The first two edges of a closed polygon that cross or touch though they are not neighbours, as
    the indices of their first points (edge ``i`` runs from point ``i`` to the next), or None for a
    simple polygon.  Repeated consecutive points (a closing point equal to the first, as GeoJSON writes
    it) are not edges.  A polygon whose points are not in order around it (a figure-eight, a star drawn
    in one stroke) is not one region: the even-odd rule would leave holes where its edges cross."""
    idx = [i for i in range(len(polygon)) if polygon[i] != polygon[(i + 1) % len(polygon)]]
    n = len(idx)
    if n < 4:
        return None
    a = np.array([polygon[i] for i in idx], dtype=np.float64)
    b = np.roll(a, -1, axis=0)
    scale = float(np.abs(a).max()) or 1.0
    # edges whose boxes (widened by twice the tolerance) do not meet are farther apart than it: only the
    # others are measured (before, every pair: 5 s for a 5,000-point polygon)
    tol = 2e-9 * scale
    lo, hi = np.minimum(a, b) - tol, np.maximum(a, b) + tol
    for k in range(n - 2):
        js = np.arange(k + 2, n if k > 0 else n - 1)  # not itself, not its neighbours (n - 1 is 0's)
        js = js[(lo[js, 0] <= hi[k, 0]) & (hi[js, 0] >= lo[k, 0]) & (lo[js, 1] <= hi[k, 1]) & (hi[js, 1] >= lo[k, 1])]
        if js.size == 0:
            continue
        d = segment_segment_distance(a[k, 0], a[k, 1], b[k, 0], b[k, 1], a[js, 0], a[js, 1], b[js, 0], b[js, 1])
        hit = np.flatnonzero(d <= 1e-9 * scale)
        if hit.size:
            return idx[k], idx[int(js[hit[0]])]
    return None


def _inside_floor(source: str, what: str, points: tuple[Point, ...], size: list, margin: float) -> None:
    """An obstacle or wall wholly outside the floor (0..W, 0..H) is a mistake in its coordinates (it
    would block nothing): say so rather than drop it.  Partly outside is fine: the floor cuts it."""
    xs, ys = [p[0] for p in points], [p[1] for p in points]
    w, h = float(size[0]), float(size[1])
    if max(xs) + margin < 0 or min(xs) - margin > w or max(ys) + margin < 0 or min(ys) - margin > h:
        raise MapError(source, f"{what} lies wholly outside the {w:g} x {h:g} floor (x 0..{w:g}, y 0..{h:g}, "
                       "y down): check its coordinates")


def parse_geometry(doc: object, source: str) -> tuple[Geometry, dict[str, Point], str | None]:
    """Validate a decoded JSON document into Geometry, world-coordinate starts and an optional name."""
    if not isinstance(doc, dict):
        raise MapError(source, "geometric plan must be a JSON object")
    unknown = sorted(set(doc) - KNOWN_KEYS)
    if unknown:
        raise MapError(source, f"unknown key {unknown[0]!r} (known: {', '.join(sorted(KNOWN_KEYS))})")
    if "size" not in doc:
        raise MapError(source, "missing key 'size' ([width, height])")
    size = doc["size"]
    if not (isinstance(size, list) and len(size) == 2 and all(_is_num(v) and v > 0 for v in size)):
        raise MapError(source, f"size must be [width, height] of two positive numbers (at most {MAX_COORD:g}), "
                       f"got {json.dumps(size)[:60]}")
    walls: list[Wall] = []
    raw_walls = doc.get("walls", [])
    if not isinstance(raw_walls, list):
        raise MapError(source, "walls must be a list")
    for i, w in enumerate(raw_walls):
        if not isinstance(w, dict) or not {"from", "to"} <= set(w) or set(w) - {"from", "to", "thickness"}:
            raise MapError(source, f"walls[{i}] must be an object with 'from', 'to' and optional 'thickness'")
        a = _point(source, f"walls[{i}].from", w["from"])
        b = _point(source, f"walls[{i}].to", w["to"])
        t = w.get("thickness", 0)
        if not (_is_num(t) and t >= 0):
            raise MapError(source, f"walls[{i}].thickness must be a number >= 0 (at most {MAX_COORD:g}), "
                           f"got {json.dumps(t)[:60]}")
        walls.append(Wall(a, b, float(t)))
        _inside_floor(source, f"walls[{i}]", (a, b), size, float(t) / 2)
    polygons: list[tuple[Point, ...]] = []
    raw_obstacles = doc.get("obstacles", [])
    if not isinstance(raw_obstacles, list):
        raise MapError(source, "obstacles must be a list of polygons")
    for i, poly in enumerate(raw_obstacles):
        if not isinstance(poly, list) or len(poly) < 3:
            raise MapError(source, f"obstacles[{i}] must be a polygon of at least 3 points [x, y]")
        polygons.append(tuple(_point(source, f"obstacles[{i}][{j}]", p) for j, p in enumerate(poly)))
        if len(set(polygons[-1])) < 3:
            raise MapError(source, f"obstacles[{i}] must be a polygon of at least 3 distinct points [x, y]")
        contact = polygon_self_contact(polygons[-1])
        if contact is not None:
            e1, e2 = contact
            m = len(polygons[-1])
            raise MapError(source, f"obstacles[{i}] crosses or touches itself: its edge from point {e1} to "
                           f"{(e1 + 1) % m} meets its edge from point {e2} to {(e2 + 1) % m} (0-based); list a "
                           "polygon's points in order around it, and split a figure-eight into two obstacles")
        _inside_floor(source, f"obstacles[{i}]", polygons[-1], size, 0.0)
    raw_starts = doc.get("starts", {})
    if not isinstance(raw_starts, dict):
        raise MapError(source, "starts must be an object mapping robot ids to points [x, y]")
    starts: dict[str, Point] = {}
    for rid, p in raw_starts.items():
        # ASCII digits: str.isdigit() takes '²', which int() refuses (a traceback before)
        if not (rid.isascii() and rid.isdigit() and int(rid) >= 1 and str(int(rid)) == rid):
            raise MapError(source, f"start id {rid!r} must be a positive integer like \"1\"")
        starts[rid] = _point(source, f"starts[{rid!r}]", p)
    name = doc.get("name")
    if name is not None and not isinstance(name, str):
        raise MapError(source, "name must be a string")
    geometry = Geometry(width=float(size[0]), height=float(size[1]), walls=tuple(walls), polygons=tuple(polygons))
    return geometry, starts, name


class _DuplicateKey(ValueError):
    def __init__(self, key: str) -> None:
        super().__init__(key)
        self.key = key
        self.pos: int | None = None


def _unique_keys(pairs: list[tuple[str, object]]) -> dict:
    seen: set[str] = set()
    for k, _ in pairs:
        if k in seen:
            raise _DuplicateKey(k)
        seen.add(k)
    return dict(pairs)


def _duplicate_key_position(text: str) -> int | None:
    """Where the (innermost) object holding a duplicate key opens: parsed again with the pure-Python
    scanner, which tells each object's position (only on that error: the C scanner is faster)."""
    import json.decoder
    import json.scanner

    dec = json.JSONDecoder(object_pairs_hook=_unique_keys)

    def parse_object(s_and_end, *args, **kw):
        try:
            return json.decoder.JSONObject(s_and_end, *args, **kw)
        except _DuplicateKey as dup:
            if dup.pos is None:
                dup.pos = s_and_end[1] - 1
            raise

    dec.parse_object = parse_object
    dec.scan_once = json.scanner.py_make_scanner(dec)
    try:
        dec.decode(text)
    except _DuplicateKey as dup:
        return dup.pos
    except (ValueError, RecursionError):
        return None
    return None


def parse_json_text(text: str, source: str = "<json>", cell_size: float = DEFAULT_CELL_SIZE,
                    name: str | None = None) -> FloorPlan:
    try:
        doc = json.loads(text, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as exc:
        raise MapError(source, f"bad JSON: {exc.msg}", row=exc.lineno, col=exc.colno) from None
    except RecursionError:  # before: a traceback for arrays or objects nested some thousands deep
        raise MapError(source, "bad JSON: nested too deep (a plan is a few levels: points in lists in "
                       "an object)") from None
    except _DuplicateKey as dup:
        # before: the last one won without a word ("starts" twice: the first robots' starts dropped)
        pos = _duplicate_key_position(text)
        row = col = None
        if pos is not None:
            row = text.count("\n", 0, pos) + 1
            col = pos - text.rfind("\n", 0, pos)
        raise MapError(source, f"duplicate key {dup.key!r} in one object (a key may appear once: JSON readers "
                       "differ on which one counts)", row=row, col=col) from None
    except ValueError:  # Python's limit on an integer's digits (4300); before: a traceback
        raise MapError(source, "bad JSON: a number of thousands of digits (every number of a plan is at "
                       f"most {MAX_COORD:g} in size)") from None
    geometry, starts, doc_name = parse_geometry(doc, source)
    return build_plan(geometry, cell_size, starts, name=name or doc_name or Path(source).stem, source=source)


def load_geometric(path: str | Path, robot_diameter: float | None = None) -> FloorPlan:
    """Load a geometric JSON plan for a robot of ``robot_diameter`` (default 18: cells of 20)."""
    source = str(path)
    text = read_map_text(path, "JSON")
    size = cell_size_of(robot_diameter)
    return parse_json_text(text, source, size)
