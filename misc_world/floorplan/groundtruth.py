"""Ground truth on a floor plan: which cells a robot can reach, and so must cover.

Two free cells are neighbours when they are 4-adjacent and ``plan.can_move`` allows the move (no
thin wall between them, see ``FloorPlan.edge_blocked``).  Connected components are labelled with
row runs and a union-find over the runs, so a 1000 x 1000 open map takes a few milliseconds.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

from misc_mapstore.protocol.cells import Cell
from misc_world.floorplan.plan import FloorPlan

STEPS: tuple[Cell, ...] = ((-1, 0), (0, 1), (1, 0), (0, -1))  # N, E, S, W


def neighbours(plan: FloorPlan, cell: Cell) -> list[Cell]:
    """The 4-adjacent cells (N, E, S, W order) a robot on ``cell`` can drive to."""
    r, c = cell
    out = []
    for dr, dc in STEPS:
        n = (r + dr, c + dc)
        if plan.can_move(cell, n):
            out.append(n)
    return out


def _edge_masks(plan: FloorPlan) -> tuple[np.ndarray, np.ndarray]:
    """``h[r, c]``: move (r,c)-(r,c+1) blocked by a thin wall; ``v[r, c]``: move (r,c)-(r+1,c) blocked."""
    h = np.zeros((plan.rows, max(plan.cols - 1, 0)), dtype=bool)
    v = np.zeros((max(plan.rows - 1, 0), plan.cols), dtype=bool)
    for a, b in plan.edge_blocked:
        (r0, c0), (r1, c1) = (a, b) if a < b else (b, a)
        if r0 == r1 and c1 == c0 + 1 and 0 <= r0 < plan.rows and 0 <= c0 < plan.cols - 1:
            h[r0, c0] = True
        elif c0 == c1 and r1 == r0 + 1 and 0 <= r0 < plan.rows - 1 and 0 <= c0 < plan.cols:
            v[r0, c0] = True
    return h, v


def _find(parent: list[int], x: int) -> int:
    root = x
    while parent[root] != root:
        root = parent[root]
    while parent[x] != root:
        parent[x], x = root, parent[x]
    return root


def components(plan: FloorPlan, extra_blocked: Iterable[Cell] = frozenset()) -> tuple[np.ndarray, int]:
    """Label the connected free regions: ``labels[r, c]`` in ``0..n-1``, -1 on blocked cells.

    Labels are numbered in row-major order of each region's first cell.  Cells in ``extra_blocked``
    count as blocked.
    """
    free = ~plan.blocked.astype(bool)
    extra = [cell for cell in extra_blocked if plan.in_bounds(cell)]
    if extra:
        free = free.copy()
        rr, cc = zip(*extra, strict=True)
        free[list(rr), list(cc)] = False
    rows, cols = free.shape
    h_cut, v_cut = _edge_masks(plan)
    # Horizontal runs: a run starts at a free cell not linked to its left neighbour.
    link_h = free[:, :-1] & free[:, 1:] & ~h_cut
    starts = free.copy()
    starts[:, 1:] &= ~link_h
    run_id = np.cumsum(starts.ravel()).reshape(rows, cols) - 1
    n_runs = int(starts.sum())
    if n_runs == 0:
        return np.full((rows, cols), -1, dtype=np.int64), 0
    # Vertical links between runs of consecutive rows.
    link_v = free[:-1, :] & free[1:, :] & ~v_cut
    a = run_id[:-1, :][link_v]
    b = run_id[1:, :][link_v]
    parent = list(range(n_runs))
    if a.size:
        keys = np.unique(a.astype(np.int64) * n_runs + b)
        for x, y in zip((keys // n_runs).tolist(), (keys % n_runs).tolist(), strict=True):
            rx, ry = _find(parent, x), _find(parent, y)
            if rx != ry:
                if rx < ry:
                    parent[ry] = rx
                else:
                    parent[rx] = ry
    roots = np.array([_find(parent, i) for i in range(n_runs)], dtype=np.int64)
    # Renumber roots densely in order of first appearance (roots are the smallest run id of a region).
    uniq, dense = np.unique(roots, return_inverse=True)
    labels = np.where(free, dense[np.clip(run_id, 0, None)], -1)
    return labels.astype(np.int64), int(uniq.size)


def _cells(starts: Mapping[str, Cell] | Iterable[Cell]) -> list[Cell]:
    if isinstance(starts, Mapping):
        return [tuple(v) for v in starts.values()]  # type: ignore[misc]
    return [tuple(v) for v in starts]  # type: ignore[misc]


def reachable(plan: FloorPlan, sources: Mapping[str, Cell] | Iterable[Cell],
              extra_blocked: Iterable[Cell] = frozenset()) -> np.ndarray:
    """Free cells 4-connected to any source without passing a cell in ``extra_blocked``.

    Sources that are blocked, out of range or in ``extra_blocked`` reach nothing.  Use it for
    walled-off cells: sources are the surviving robots, ``extra_blocked`` the failed robots' cells.
    """
    extra = set(extra_blocked)
    labels, _ = components(plan, extra)
    keep = {int(labels[s]) for s in _cells(sources) if plan.in_bounds(s) and labels[s] >= 0}
    if not keep:
        return np.zeros(plan.blocked.shape, dtype=bool)
    return np.isin(labels, sorted(keep))


def coverable(plan: FloorPlan, starts: Mapping[str, Cell] | Iterable[Cell]) -> np.ndarray:
    """The coverable cells: free cells 4-connected to any start cell (honouring thin walls)."""
    return reachable(plan, starts)


def largest_region(plan: FloorPlan) -> np.ndarray:
    """The largest connected free region (ties: the one whose first cell comes first, row-major)."""
    labels, n = components(plan)
    if n == 0:
        return np.zeros(plan.blocked.shape, dtype=bool)
    sizes = np.bincount(labels[labels >= 0], minlength=n)
    return labels == int(np.argmax(sizes))
