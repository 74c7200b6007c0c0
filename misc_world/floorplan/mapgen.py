"""Seeded random floor plans for tests and benchmarks.

``random_map(seed, kind)`` draws one map of a kind in ``KINDS``:

- ``rooms``: a floor split recursively into rooms by one-cell walls, each wall with a 1-3 cell door;
- ``maze``: a maze of one-cell corridors (with a few loops);
- ``corridors``: rectangular rooms joined by 1-2 cell wide corridors;
- ``pillars``: an open room with 1x1 and 2x2 pillars;
- ``tees``: a room with T-shaped protrusions (1-3 cells wide, 1-5 deep) on its sides;
- ``cave``: an irregular cave grown by a cellular automaton;
- ``mix``: rooms with pillars and protrusions;
- ``office`` (not drawn by ``kind=None``): bands of rooms along 2-cell corridors, a one-cell wall
  between rooms, each room's 1-2 cell door onto a corridor, corridors joined at both ends;
- ``warehouse`` (not drawn by ``kind=None``): a hall of storage racks (1-2 cells thick, broken by
  cross-aisles) separated by aisles 1-3 cells wide, a free aisle round the edge.

``TEAM_KINDS`` are the kinds of ``misc-bench team``'s random maps (office, cave, maze, warehouse).

Every map has one connected free region (smaller pockets are filled in) and no start marks; use
``misc_world.floorplan.starts.resolve_starts``.  Sizes default to 10..40 cells a side.  The same seed and
arguments always give the same map.
"""

from __future__ import annotations

import numpy as np

from misc_mapstore.protocol.cells import STEPS
from misc_world.floorplan.groundtruth import largest_region
from misc_world.floorplan.plan import FloorPlan

KINDS: tuple[str, ...] = ("rooms", "maze", "corridors", "pillars", "tees", "cave", "mix")
# kinds that ``kind=None`` never draws (so that the maps of existing seeds stay the same)
EXTRA_KINDS: tuple[str, ...] = ("office", "warehouse")
TEAM_KINDS: tuple[str, ...] = ("office", "cave", "maze", "warehouse")
CELL_SIZE = 20.0
MIN_SIDE = 5


def open_map(rows: int, cols: int, cell_size: float = CELL_SIZE) -> FloorPlan:
    """An open rectangle of free cells."""
    return FloorPlan(name=f"open-{rows}x{cols}", blocked=np.zeros((rows, cols), dtype=bool),
                     cell_size=cell_size, source="mapgen")


def _rooms(rng: np.random.Generator, rows: int, cols: int, min_room: int = 3) -> np.ndarray:
    blocked = np.zeros((rows, cols), dtype=bool)
    doors: set[tuple[int, int]] = set()

    def split(r0: int, c0: int, r1: int, c1: int, depth: int) -> None:
        h, w = r1 - r0 + 1, c1 - c0 + 1
        if depth > 0 and rng.random() < 0.15:
            return
        horizontal = h > w if h != w else bool(rng.random() < 0.5)
        span = h if horizontal else w
        lo, hi = (r0, r1) if horizontal else (c0, c1)
        options = list(range(lo + min_room, hi - min_room + 1))
        if horizontal:
            options = [p for p in options if (p, c0 - 1) not in doors and (p, c1 + 1) not in doors]
        else:
            options = [p for p in options if (r0 - 1, p) not in doors and (r1 + 1, p) not in doors]
        if span < 2 * min_room + 1 or not options:
            return
        p = int(rng.choice(options))
        length = w if horizontal else h
        width = int(rng.integers(1, min(3, length - 1) + 1))
        start = int(rng.integers(0, length - width + 1))
        for i in range(length):
            cell = (p, c0 + i) if horizontal else (r0 + i, p)
            if start <= i < start + width:
                doors.add(cell)
            else:
                blocked[cell] = True
        if horizontal:
            split(r0, c0, p - 1, c1, depth + 1)
            split(p + 1, c0, r1, c1, depth + 1)
        else:
            split(r0, c0, r1, p - 1, depth + 1)
            split(r0, p + 1, r1, c1, depth + 1)

    split(0, 0, rows - 1, cols - 1, 0)
    return blocked


def _maze(rng: np.random.Generator, rows: int, cols: int) -> np.ndarray:
    blocked = np.ones((rows, cols), dtype=bool)
    nr, nc = (rows - 1) // 2, (cols - 1) // 2
    nr, nc = max(nr, 1), max(nc, 1)
    seen = np.zeros((nr, nc), dtype=bool)
    stack = [(int(rng.integers(nr)), int(rng.integers(nc)))]
    seen[stack[0]] = True
    blocked[2 * stack[0][0] + 1, 2 * stack[0][1] + 1] = False
    while stack:
        r, c = stack[-1]
        nbrs = [(r + dr, c + dc) for dr, dc in STEPS
                if 0 <= r + dr < nr and 0 <= c + dc < nc and not seen[r + dr, c + dc]]
        if not nbrs:
            stack.pop()
            continue
        nr_, nc_ = nbrs[int(rng.integers(len(nbrs)))]
        seen[nr_, nc_] = True
        blocked[2 * nr_ + 1, 2 * nc_ + 1] = False
        blocked[r + nr_ + 1, c + nc_ + 1] = False
        stack.append((nr_, nc_))
    # A few loops: knock out walls between two corridor cells.
    for r in range(1, rows - 1):
        for c in range(1, cols - 1):
            if blocked[r, c] and rng.random() < 0.06:
                horiz = not blocked[r, c - 1] and not blocked[r, c + 1] and blocked[r - 1, c] and blocked[r + 1, c]
                vert = not blocked[r - 1, c] and not blocked[r + 1, c] and blocked[r, c - 1] and blocked[r, c + 1]
                if horiz or vert:
                    blocked[r, c] = False
    return blocked


def _corridors(rng: np.random.Generator, rows: int, cols: int) -> np.ndarray:
    blocked = np.ones((rows, cols), dtype=bool)
    centres = []
    for _ in range(int(rng.integers(3, 7))):
        h = int(rng.integers(3, max(4, rows // 3) + 1))
        w = int(rng.integers(3, max(4, cols // 3) + 1))
        h, w = min(h, rows - 2), min(w, cols - 2)
        r0 = int(rng.integers(1, rows - h))
        c0 = int(rng.integers(1, cols - w))
        blocked[r0:r0 + h, c0:c0 + w] = False
        centres.append((r0 + h // 2, c0 + w // 2))
    for (ra, ca), (rb, cb) in zip(centres, centres[1:], strict=False):
        width = int(rng.integers(1, 3))
        if rng.random() < 0.5:
            blocked[ra:ra + width, min(ca, cb):max(ca, cb) + 1] = False
            blocked[min(ra, rb):max(ra, rb) + 1, cb:cb + width] = False
        else:
            blocked[min(ra, rb):max(ra, rb) + 1, ca:ca + width] = False
            blocked[rb:rb + width, min(ca, cb):max(ca, cb) + 1] = False
    return blocked


def _pillars(rng: np.random.Generator, rows: int, cols: int, base: np.ndarray | None = None) -> np.ndarray:
    blocked = np.zeros((rows, cols), dtype=bool) if base is None else base.copy()
    count = int(rng.integers(1, max(2, rows * cols // 30) + 1))
    for _ in range(count):
        size = int(rng.integers(1, 3))
        r = int(rng.integers(1, max(2, rows - size - 1)))
        c = int(rng.integers(1, max(2, cols - size - 1)))
        patch = blocked[r - 1:r + size + 1, c - 1:c + size + 1]
        if not patch.any():  # keep a free ring round every pillar
            blocked[r:r + size, c:c + size] = True
    return blocked


def _tees(rng: np.random.Generator, rows: int, cols: int, base: np.ndarray | None = None) -> np.ndarray:
    """Free core with margins, and protrusions carved into the margins."""
    m = int(min(5, max(1, min(rows, cols) // 5)))
    blocked = np.ones((rows, cols), dtype=bool)
    core = np.zeros((rows - 2 * m, cols - 2 * m), dtype=bool) if base is None else base
    blocked[m:rows - m, m:cols - m] = core
    for _ in range(int(rng.integers(1, 7))):
        side = int(rng.integers(4))
        width = int(rng.integers(1, 4))
        depth = int(rng.integers(1, m + 1))
        along = cols - 2 * m if side in (0, 2) else rows - 2 * m
        if along <= width + 1:
            continue
        off = int(rng.integers(0, along - width + 1))
        if side == 0:
            blocked[m - depth:m, m + off:m + off + width] = False
        elif side == 2:
            blocked[rows - m:rows - m + depth, m + off:m + off + width] = False
        elif side == 3:
            blocked[m + off:m + off + width, m - depth:m] = False
        else:
            blocked[m + off:m + off + width, cols - m:cols - m + depth] = False
    return blocked


def _cave(rng: np.random.Generator, rows: int, cols: int) -> np.ndarray:
    blocked = rng.random((rows, cols)) < 0.45
    for _ in range(4):
        padded = np.pad(blocked, 1, constant_values=True)
        count = sum(padded[1 + dr:rows + 1 + dr, 1 + dc:cols + 1 + dc]
                    for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0))
        blocked = (count >= 5) | (blocked & (count >= 4))
    return blocked


def _mix(rng: np.random.Generator, rows: int, cols: int) -> np.ndarray:
    m = int(min(5, max(1, min(rows, cols) // 5)))
    core = _rooms(rng, rows - 2 * m, cols - 2 * m)
    core = _pillars(rng, rows - 2 * m, cols - 2 * m, core)
    return _tees(rng, rows, cols, core)


def _office(rng: np.random.Generator, rows: int, cols: int) -> np.ndarray:
    """Bands of rooms between horizontal corridors; vertical corridors at both ends join them."""
    blocked = np.ones((rows, cols), dtype=bool)
    cw = 2 if min(rows, cols) >= 12 else 1
    lo, hi = 1, cols - 1  # free columns [lo, hi)
    blocked[1:rows - 1, lo:lo + cw] = False
    blocked[1:rows - 1, hi - cw:hi] = False
    inner0, inner1 = lo + cw + 1, hi - cw - 1  # room columns [inner0, inner1)

    def rooms(r0: int, r1: int, door_row: int) -> None:
        """Rooms filling rows [r0, r1), each with a door in ``door_row`` (a wall row)."""
        c = inner0
        while c < inner1:
            w = int(rng.integers(3, 9))
            w = min(w, inner1 - c)
            if inner1 - (c + w) < 3:  # no sliver room at the end
                w = inner1 - c
            blocked[r0:r1, c:c + w] = False
            dw = int(rng.integers(1, min(2, w) + 1))
            d0 = c + int(rng.integers(0, w - dw + 1))
            blocked[door_row, d0:d0 + dw] = False
            c += w + 1

    r = 1
    while r + cw <= rows - 1:
        blocked[r:r + cw, lo:hi] = False  # a corridor
        r += cw
        left = rows - 1 - r
        if left < 5:
            break
        h = int(rng.integers(3, 7))
        double = left >= 2 * h + 3 + cw and rng.random() < 0.7
        if double:  # two rows of rooms back to back: doors up and down
            rooms(r + 1, r + 1 + h, r)
            h2 = int(rng.integers(3, 7))
            h2 = min(h2, left - h - 3 - cw)
            top = r + 1 + h + 1
            rooms(top, top + h2, top + h2)
            r = top + h2 + 1
        else:
            h = min(h, left - 2)
            rooms(r + 1, r + 1 + h, r)
            r = r + 1 + h + 1
    return blocked


def _warehouse(rng: np.random.Generator, rows: int, cols: int) -> np.ndarray:
    """Racks along the long side, aisles between them, cross-aisles breaking the racks."""
    transpose = rows > cols
    if transpose:
        rows, cols = cols, rows
    blocked = np.zeros((rows, cols), dtype=bool)
    margin = 2 if min(rows, cols) >= 12 else 1
    r = margin
    while r < rows - margin - 1:
        thick = int(rng.integers(1, 3))
        if r + thick > rows - margin:
            break
        c = margin
        while c < cols - margin:
            seg = int(rng.integers(6, 17))
            end = min(c + seg, cols - margin)
            blocked[r:r + thick, c:end] = True
            c = end + int(rng.integers(1, 4))  # a cross-aisle
        r += thick + int(rng.integers(1, 4))  # an aisle
    return blocked.T.copy() if transpose else blocked


_GENERATORS = {"rooms": _rooms, "maze": _maze, "corridors": _corridors, "pillars": _pillars,
               "tees": _tees, "cave": _cave, "mix": _mix, "office": _office, "warehouse": _warehouse}


def random_map(seed: int, kind: str | None = None, rows: int | None = None, cols: int | None = None) -> FloorPlan:
    """A random floor plan with one connected free region; ``kind`` None draws one from KINDS."""
    if kind is not None and kind not in _GENERATORS:
        raise ValueError(f"unknown map kind {kind!r}; kinds: {', '.join(KINDS + EXTRA_KINDS)}")
    rng = np.random.default_rng(int(seed))
    kind = kind or KINDS[int(rng.integers(len(KINDS)))]
    rows = int(rows if rows is not None else rng.integers(10, 41))
    cols = int(cols if cols is not None else rng.integers(10, 41))
    if rows < MIN_SIDE or cols < MIN_SIDE:
        raise ValueError(f"random maps need at least {MIN_SIDE} x {MIN_SIDE} cells, got {rows} x {cols}")
    blocked = None
    for _ in range(20):
        candidate = _GENERATORS[kind](rng, rows, cols)
        plan = FloorPlan(name="tmp", blocked=candidate, cell_size=CELL_SIZE)
        region = largest_region(plan)
        if region.sum() >= max(4, rows * cols // 6):
            blocked = ~region
            break
    if blocked is None:  # never seen in practice; keep the contract anyway
        blocked = np.zeros((rows, cols), dtype=bool)
    return FloorPlan(name=f"random-{kind}-{seed}", blocked=blocked, cell_size=CELL_SIZE,
                     source=f"mapgen:{kind}:{seed}:{rows}x{cols}")


def office_map(rows: int, cols: int, seed: int = 0, room: int = 15, cell_size: float = CELL_SIZE) -> FloorPlan:
    """An office-like floor: the plan split recursively into rooms of about ``room`` to ``2 room``
    cells a side by one-cell walls, each wall with a door of 1 to 3 cells (the ``rooms`` kind at office
    scale); pockets cut off from the largest region are filled in.  Seeded: the same arguments give
    the same map."""
    if rows < MIN_SIDE or cols < MIN_SIDE or room < 3:
        raise ValueError(f"office maps need at least {MIN_SIDE} x {MIN_SIDE} cells and rooms of 3, "
                         f"got {rows} x {cols}, room {room}")
    rng = np.random.default_rng(int(seed))
    blocked = _rooms(rng, rows, cols, min_room=room)
    region = largest_region(FloorPlan(name="tmp", blocked=blocked, cell_size=cell_size))
    return FloorPlan(name=f"office-{rows}x{cols}-{seed}", blocked=~region, cell_size=cell_size,
                     source=f"mapgen:office:{seed}:{rows}x{cols}:{room}")


def random_geometric(seed: int) -> FloorPlan:
    """A seeded random geometric floor plan in world units (cells of 20 for robots of 18): what the
    physics world and the grid engine must agree on.  An outer wall off the cell grid; up to three inner
    walls of random thickness (thin ones included), each with a door 25-70 wide; sometimes a diagonal
    wall; sometimes a row of shelves (rotated a little) whose aisles are 1.0-1.5 robot diameters wide;
    and up to five obstacles: random convex or non-convex polygons, discs (many-sided polygons) and
    rotated boxes.  The free region may be split; use ``resolve_starts`` (the largest region) for starts."""
    import math
    import random

    from misc_world.floorplan.geometric import build_plan
    from misc_world.floorplan.plan import Geometry, Wall, robot_diameter_for

    rng = random.Random(seed)
    d = robot_diameter_for(CELL_SIZE)
    w, h = rng.randrange(300, 700, 20), rng.randrange(240, 560, 20)
    o = rng.uniform(0, 9)  # the outer wall's inner face, off the cell borders
    t0 = rng.uniform(4, 10)
    walls = [Wall((o, o), (w - o, o), t0), Wall((w - o, o), (w - o, h - o), t0),
             Wall((w - o, h - o), (o, h - o), t0), Wall((o, h - o), (o, o), t0)]
    for _ in range(rng.randint(0, 3)):
        t, door = rng.choice((0.0, rng.uniform(1, 12))), rng.uniform(25, 70)
        if rng.random() < 0.5:
            x, d0 = rng.uniform(0.25, 0.75) * w, rng.uniform(0.2, 0.7) * h
            walls += [Wall((x, 0), (x, d0), t), Wall((x, d0 + door), (x, h), t)]
        else:
            y, d0 = rng.uniform(0.25, 0.75) * h, rng.uniform(0.2, 0.7) * w
            walls += [Wall((0, y), (d0, y), t), Wall((d0 + door, y), (w, y), t)]
    if rng.random() < 0.4:  # a diagonal wall
        x0, y0 = rng.uniform(0.2, 0.5) * w, rng.uniform(0.2, 0.5) * h
        ang, length = rng.uniform(0.3, 1.3), rng.uniform(60, 160)
        walls.append(Wall((x0, y0), (x0 + length * math.cos(ang), y0 + length * math.sin(ang)), rng.uniform(0, 8)))
    polygons: list[tuple[tuple[float, float], ...]] = []

    def box(cx: float, cy: float, hw: float, hh: float, ang: float) -> tuple[tuple[float, float], ...]:
        c, s_ = math.cos(ang), math.sin(ang)
        return tuple((cx + x * c - y * s_, cy + x * s_ + y * c) for x, y in ((-hw, -hh), (hw, -hh), (hw, hh), (-hw, hh)))

    if rng.random() < 0.5:  # shelves with aisles of 1.0 to 1.5 robot diameters
        n, depth = rng.randint(2, 4), rng.uniform(10, 30)
        length = rng.uniform(0.3, 0.5) * w
        x0, y = rng.uniform(0.15, 0.4) * w, rng.uniform(0.2, 0.4) * h
        ang = rng.uniform(-0.08, 0.08)
        for _ in range(n):
            polygons.append(box(x0 + length / 2, y + depth / 2, length / 2, depth / 2, ang))
            y += depth + rng.uniform(1.0, 1.5) * d
    for _ in range(rng.randint(0, 5)):
        cx, cy, r = rng.uniform(40, w - 40), rng.uniform(40, h - 40), rng.uniform(8, 40)
        kind = rng.random()
        if kind < 0.25:  # a disc
            n = 24
            polygons.append(tuple((cx + r * math.cos(2 * math.pi * i / n), cy + r * math.sin(2 * math.pi * i / n))
                                  for i in range(n)))
        elif kind < 0.5:  # a rotated box
            polygons.append(box(cx, cy, r, rng.uniform(0.3, 1.0) * r, rng.uniform(0, math.pi)))
        else:  # a random star-shaped polygon, convex or not (a radius of its own for every vertex)
            n = rng.randint(3, 7)
            pts = []
            for i in range(n):
                a_, q = 2 * math.pi * (i + 0.8 * rng.random()) / n, r * rng.uniform(0.4, 1.0)
                pts.append((cx + q * math.cos(a_), cy + q * math.sin(a_)))
            polygons.append(tuple(pts))
    geometry = Geometry(float(w), float(h), tuple(walls), tuple(polygons))
    return build_plan(geometry, CELL_SIZE, name=f"random-geometric-{seed}", source="mapgen")
