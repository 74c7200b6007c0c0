"""Where robots start, which way they face, and where a robot added mid-run is placed.

Start ids are "1".."k".  Robot N starts at the cell the map marks N; robots without a mark are
spread along the boundary of the largest free region: the boundary is the loop a robot walks with
the wall on its right from the region's first cell (row-major), and starts are picked greedily,
each as far along that loop as possible from the starts already placed, preferring convex corners
(cells with two perpendicular walls) when a corner is at least half as far as the best cell.
Everything here is deterministic.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Iterable

import numpy as np

from misc_mapstore.protocol.cells import STEPS, Cell
from misc_world.floorplan.errors import MapError
from misc_world.floorplan.groundtruth import components, largest_region
from misc_world.floorplan.plan import FloorPlan

_START_RE = re.compile(r"\s*([1-9][0-9]*)\s*=\s*(-?[0-9]+)\s*,\s*(-?[0-9]+)\s*")


def parse_start(text: str) -> tuple[str, Cell]:
    """Parse ``ID=ROW,COL`` (0-based row and column, ID a positive integer) for ``--start``."""
    m = _START_RE.fullmatch(text)
    if not m:
        raise argparse.ArgumentTypeError(f"bad start {text!r}: expected ID=ROW,COL, e.g. 1=34,0")
    row, col = int(m.group(2)), int(m.group(3))
    if row < 0 or col < 0:
        raise argparse.ArgumentTypeError(f"bad start {text!r}: row and column must be >= 0")
    return m.group(1), (row, col)


def repeated_start(starts) -> str | None:
    """Why ``--start`` options (``ID=ROW,COL`` texts or parsed ``(id, cell)`` pairs) name one robot twice,
    as one line, or None (before, the last one won without a word)."""
    seen: dict[str, Cell] = {}
    for s in starts:
        try:
            rid, cell = parse_start(s) if isinstance(s, str) else s
        except argparse.ArgumentTypeError:
            continue  # said where the starts are read
        if rid in seen:
            first = seen[rid]
            return (f"robot {rid} is given two starts (--start {rid}={first[0]},{first[1]} and --start "
                    f"{rid}={cell[0]},{cell[1]}): give one --start per robot id")
        seen[rid] = cell
    return None


def _blocked_towards(plan: FloorPlan, cell: Cell, heading: int) -> bool:
    dr, dc = STEPS[heading]
    return not plan.can_move(cell, (cell[0] + dr, cell[1] + dc))


def start_heading(plan: FloorPlan, cell: Cell) -> int:
    """A heading (0=N 1=E 2=S 3=W) with a wall (blocked, out-of-map or thin wall) on the robot's
    right and a free cell in front; the lowest such heading.  Without one, the lowest heading with
    a free front (the robot then drives until it bumps), else 0."""
    for h in range(4):
        if _blocked_towards(plan, cell, (h + 1) % 4) and not _blocked_towards(plan, cell, h):
            return h
    for h in range(4):
        if not _blocked_towards(plan, cell, h):
            return h
    return 0


def boundary_loop(plan: FloorPlan, region: np.ndarray) -> list[Cell]:
    """Cells of the region's outer boundary in the order a right-hand wall follower visits them
    (first visits only), starting at the region's first cell (row-major)."""
    idx = np.argwhere(region)
    if idx.size == 0:
        return []
    start: Cell = (int(idx[0][0]), int(idx[0][1]))
    heading = start_heading(plan, start)
    # The first cell has its N and W sides blocked; walk with the wall on the right.
    seen: dict[Cell, None] = {start: None}
    cell, h = start, heading
    first_state = None
    limit = 4 * int(region.sum()) + 8
    for _ in range(limit):
        for turn in (1, 0, 3, 2):  # right, straight, left, back
            nh = (h + turn) % 4
            if not _blocked_towards(plan, cell, nh):
                dr, dc = STEPS[nh]
                cell, h = (cell[0] + dr, cell[1] + dc), nh
                break
        else:
            break  # an isolated cell
        state = (cell, h)
        if first_state is None:
            first_state = state
        elif state == first_state:
            break
        seen.setdefault(cell, None)
    return list(seen)


def is_corner(plan: FloorPlan, cell: Cell) -> bool:
    """A convex corner: walls on two perpendicular sides."""
    walls = [_blocked_towards(plan, cell, h) for h in range(4)]
    return any(walls[h] and walls[(h + 1) % 4] for h in range(4))


def _spread(plan: FloorPlan, loop: list[Cell], placed: list[Cell], count: int) -> list[Cell]:
    """Greedily pick ``count`` loop cells far (along the loop) from ``placed`` and from each other."""
    n = len(loop)
    if n == 0 or count <= 0:
        return []
    arr = np.array(loop)
    corner = np.array([is_corner(plan, c) for c in loop])
    taken = np.zeros(n, dtype=bool)
    anchors: list[int] = []
    for cell in placed:  # each placed cell anchors at the loop index nearest to it
        d = np.abs(arr[:, 0] - cell[0]) + np.abs(arr[:, 1] - cell[1])
        anchors.append(int(np.argmin(d)))
        taken |= (arr[:, 0] == cell[0]) & (arr[:, 1] == cell[1])
    pos = np.arange(n)
    out: list[Cell] = []
    for _ in range(count):
        if taken.all():
            break
        if anchors:
            a = np.array(anchors)
            diff = np.abs(pos[:, None] - a[None, :])
            score = np.minimum(diff, n - diff).min(axis=1).astype(np.float64)
        else:
            score = np.where(pos == 0, 1.0, 0.0)  # the first start goes to the loop's first cell
        score[taken] = -1.0
        best = score.max()
        corner_score = np.where(corner & ~taken, score, -1.0)
        i = int(np.argmax(corner_score)) if corner_score.max() >= max(best / 2.0, 0.0) and best >= 0 \
            else int(np.argmax(score))
        taken[i] = True
        anchors.append(i)
        out.append((int(arr[i][0]), int(arr[i][1])))
    return out


def resolve_starts(plan: FloorPlan, k: int, overrides: dict[str, Cell] | None = None) -> dict[str, Cell]:
    """Start cells of robots "1".."k": overrides first, then the map's marks, then spread cells.

    Raises MapError for an override that is out of range, blocked or names a robot above ``k``, for
    two robots on one cell, and when the map has too few free cells.
    """
    src = plan.source or plan.name
    if k < 0:
        raise MapError(src, f"robot count must be >= 0, got {k}")
    # more robots than free cells never fit: the ids stop at one more than that, which is refused below
    # with k's figures (before, all k ids were made first: a plan's start id of 40 digits, the robot count
    # misc-world show takes from the marks, hung it)
    ids = [str(i) for i in range(1, min(k, int(np.count_nonzero(~plan.blocked)) + 1) + 1)]
    chosen: dict[str, Cell] = {}
    for rid, cell in sorted((overrides or {}).items(), key=lambda kv: int(kv[0])):
        cell = (int(cell[0]), int(cell[1]))
        if not 1 <= int(rid) <= k:
            raise MapError(src, f"start {rid} given but there are only {k} robots")
        if not plan.in_bounds(cell):
            raise MapError(src, f"start {rid} at row {cell[0]}, col {cell[1]} (0-based) is outside the "
                           f"{plan.rows} x {plan.cols} map")
        if plan.blocked[cell]:
            raise MapError(src, f"start {rid} at row {cell[0]}, col {cell[1]} (0-based) is a blocked cell")
        chosen[rid] = cell
    for rid in ids:
        if rid not in chosen and rid in plan.starts:
            chosen[rid] = tuple(plan.starts[rid])  # type: ignore[assignment]
    seen: dict[Cell, str] = {}
    for rid in sorted(chosen, key=int):
        cell = chosen[rid]
        if cell in seen:
            raise MapError(src, f"robots {seen[cell]} and {rid} both start at row {cell[0]}, col {cell[1]}")
        seen[cell] = rid
    missing = [rid for rid in ids if rid not in chosen]
    if missing:
        region = largest_region(plan)
        loop = boundary_loop(plan, region)
        picks = _spread(plan, loop, list(chosen.values()), len(missing))
        if len(picks) < len(missing):
            # More robots than boundary cells: fill the region's other cells in row-major order.
            used = set(chosen.values()) | set(picks)
            extra = [(int(r), int(c)) for r, c in np.argwhere(region) if (int(r), int(c)) not in used]
            picks += extra[: len(missing) - len(picks)]
        if len(picks) < len(missing):
            # how many fit, said (a one-cell map under misc-sim's default of 3 robots gave only the refusal)
            cells = int(np.count_nonzero(region))
            elsewhere = sum(1 for c in chosen.values() if not region[c])
            where = f"{cells} free cell{'s' if cells != 1 else ''}"
            if elsewhere:
                where += f", and {elsewhere} start{'s' if elsewhere != 1 else ''} given elsewhere"
            other = int(np.count_nonzero(~plan.blocked & ~region)) - elsewhere
            hint = f", or --start ID=ROW,COL for robots in the other regions ({other} cells left)" if other else ""
            raise MapError(src, f"{k} robots do not fit on the map's largest free region ({where}): use --robots "
                                f"{len(chosen) + len(picks)}{hint}")
        chosen.update(zip(missing, picks, strict=False))
    return {rid: chosen[rid] for rid in ids}


def pick_add_cell(plan: FloorPlan, occupied: Iterable[Cell], covered: np.ndarray | None = None,
                  live: Iterable[Cell] | None = None) -> Cell:
    """A free boundary cell for a robot added mid-run: on the boundary of a region that holds an occupied
    cell (the largest region if none), not occupied, preferring cells not yet covered, as far (Manhattan)
    from the occupied cells as possible; ties go to the earliest loop cell.

    Where the occupied cells lie in several regions (rooms no door joins, or a door a wall's end closes
    for the body), the region is the one with the most work for the newcomer: its cells not yet covered
    (all its cells without ``covered``) per robot at work there plus the newcomer, the robots at work
    being the ``live`` cells (without ``live``, every occupied cell); ties go to the region whose first
    cell comes first, row-major.  Before, it was the region of whichever occupied cell a set gave first,
    so the physics world, whose robots join in any order, and the grid engine placed the same add in
    different rooms (one of them with no robot left at work, the run incomplete)."""
    occ = [tuple(c) for c in occupied]
    labels, n = components(plan)
    ids = sorted({int(labels[c]) for c in occ if plan.in_bounds(c) and labels[c] >= 0})  # type: ignore[index]
    region = None
    if ids:
        workers = [tuple(c) for c in (occ if live is None else live)]
        todo = np.ones(plan.blocked.shape, dtype=bool) if covered is None else ~np.asarray(covered, dtype=bool)

        def work(label: int) -> float:
            mine = labels == label
            at_work = sum(1 for c in workers if plan.in_bounds(c) and mine[c])  # type: ignore[index]
            return float(np.count_nonzero(mine & todo)) / (1 + at_work)

        best = max(ids, key=lambda label: (work(label), -label))
        region = labels == best
    if region is None:
        region = largest_region(plan)
    loop = boundary_loop(plan, region)
    occ_set = set(occ)
    candidates = [c for c in loop if c not in occ_set]
    if not candidates:
        candidates = [(int(r), int(c)) for r, c in np.argwhere(region) if (int(r), int(c)) not in occ_set]
    if not candidates:
        raise MapError(plan.source or plan.name, "no free cell left for another robot")
    if covered is not None:
        fresh = [c for c in candidates if not covered[c]]
        if fresh:
            candidates = fresh
    arr = np.array(candidates)
    if occ:
        o = np.array(occ)
        d = (np.abs(arr[:, None, 0] - o[None, :, 0]) + np.abs(arr[:, None, 1] - o[None, :, 1])).min(axis=1)
        i = int(np.argmax(d))
    else:
        i = 0
    return (int(arr[i][0]), int(arr[i][1]))
