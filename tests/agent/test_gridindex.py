"""``misc_agent.gridindex``: the planner's shared grid indexes equal their from-scratch computation.

``CoveredComponents`` is kept up to date cell by cell as a grid's cells are raised; after any sequence
of raises its components and work-pair counts must equal a flood fill of the grid as it stands.
``nearest`` and ``WorkCells`` must equal the direct definitions; ``_share_split`` the loop over the
robots it replaces.  And the planner's shortcuts that
use them (``_work_reached``, ``own_work_bound``) must agree with the searches they skip: with
``switches.CHECK`` the searches run anyway and raise on any disagreement.
"""

from __future__ import annotations

import random
from collections import deque

import numpy as np
import pytest

import misc_agent.planner as planner_mod
import misc_agent.planner.switches as switches
from misc_agent.gridindex import (
    CoveredComponents,
    WorkCells,
    covered_components,
    flat_isin,
    nearest,
    work_cells,
)
from misc_agent.planner.context import _Ctx
from misc_mapstore.protocol.cells import robot_order
from misc_mapstore.protocol.lattice import COVERED, PLANNED, UNKNOWN, Grid


def flood(data: bytes, rows: int, cols: int) -> tuple[dict[int, int], dict[int, int]]:
    """Component label (smallest cell) of each COVERED cell, and each component's work pairs."""
    label: dict[int, int] = {}
    pairs: dict[int, int] = {}
    for s in range(rows * cols):
        if data[s] != COVERED or s in label:
            continue
        label[s] = s
        q = deque([s])
        n = 0
        while q:
            i = q.popleft()
            r, c = divmod(i, cols)
            for rr, cc in ((r - 1, c), (r, c + 1), (r + 1, c), (r, c - 1)):
                if 0 <= rr < rows and 0 <= cc < cols:
                    j = rr * cols + cc
                    if data[j] <= PLANNED:
                        n += 1
                    elif data[j] == COVERED and j not in label:
                        label[j] = s
                        q.append(j)
        pairs[s] = n
    return label, pairs


def check_components(ix: CoveredComponents, data: bytes, rows: int, cols: int) -> None:
    label, pairs = flood(data, rows, cols)
    root_of: dict[int, int] = {}
    for i, lab in label.items():
        r = ix.find(i)
        assert root_of.setdefault(lab, r) == r  # one root per component
    assert len(set(root_of.values())) == len(root_of)  # and distinct components, distinct roots
    for lab, r in root_of.items():
        assert ix.count[r] == pairs[lab]
        assert ix.touches(lab) == (pairs[lab] > 0)


@pytest.mark.parametrize("seed", range(6))
def test_flat_isin_equals_numpy_isin(seed):
    """The planner's mask membership gives np.isin's answer, for indices inside the grid (the mask)
    and outside it (np.isin), empty arrays included."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 400))
    for _ in range(40):
        lo = -3 if rng.random() < 0.2 else 0
        hi = n + 3 if rng.random() < 0.2 else n
        values = rng.integers(lo, hi, size=int(rng.integers(0, 30)), dtype=np.int64)
        members = rng.integers(lo, hi, size=int(rng.integers(0, 30)), dtype=np.int64)
        got = flat_isin(values, members, n)
        assert got.dtype == bool and got.shape == values.shape
        assert np.array_equal(got, np.isin(values, members)), (values, members, n)


@pytest.mark.parametrize("seed", range(12))
def test_covered_components_equal_a_flood_fill(seed):
    rng = random.Random(seed)
    rows, cols = rng.randint(1, 14), rng.randint(1, 14)
    grid = Grid(rows, cols)
    ix = CoveredComponents(rows, cols)
    for _ in range(rng.randint(1, 6)):
        # a batch of raises (one tick's writes), then the index is brought up to date
        for _ in range(rng.randint(1, 3 * rows * cols)):
            grid.raise_cell(rng.randrange(rows), rng.randrange(cols), rng.choice((PLANNED, 2, COVERED, COVERED)))
        assert ix.update(grid.data)
        check_components(ix, bytes(grid.data), rows, cols)


def test_covered_components_rebuild_when_a_cell_goes_down():
    rng = random.Random(7)
    grid = Grid(9, 11)
    for _ in range(60):
        grid.raise_cell(rng.randrange(9), rng.randrange(11), rng.choice((PLANNED, 2, COVERED)))
    ix = covered_components(grid)
    assert covered_components(grid) is ix  # memoised per grid
    check_components(ix, bytes(grid.data), 9, 11)
    grid.data[:] = bytes(len(grid.data))  # reused: all UNKNOWN again
    for _ in range(40):
        grid.raise_cell(rng.randrange(9), rng.randrange(11), rng.choice((PLANNED, 2, COVERED)))
    assert not ix.update(grid.data)  # rebuilt
    check_components(ix, bytes(grid.data), 9, 11)
    assert covered_components(grid) is ix


@pytest.mark.parametrize("seed", range(10))
def test_covered_components_rebuilt_in_numpy_equal_a_flood_fill(seed, monkeypatch):
    rng = random.Random(100 + seed)
    rows, cols = rng.randint(1, 30), rng.randint(1, 30)
    grid = Grid(rows, cols)
    ix = CoveredComponents(rows, cols)
    monkeypatch.setattr("misc_agent.gridindex.REBUILD_MIN", rng.choice((0, 5, 50)))
    monkeypatch.setattr("misc_agent.gridindex.REBUILD_SHARE", rng.choice((0, 0.1)))
    for _ in range(rng.randint(1, 5)):
        for _ in range(rng.randint(1, 2 * rows * cols)):
            grid.raise_cell(rng.randrange(rows), rng.randrange(cols), rng.choice((PLANNED, 2, COVERED, COVERED)))
        ix.update(grid.data)  # rebuilt or folded in, as many cells changed
        check_components(ix, bytes(grid.data), rows, cols)
        fresh = CoveredComponents(rows, cols)
        fresh.rebuild(grid.data)
        check_components(fresh, bytes(grid.data), rows, cols)


@pytest.mark.parametrize("seed", range(8))
def test_nearest_is_the_first_nearest_point(seed):
    rng = random.Random(seed)
    rows, cols = rng.randint(1, 30), rng.randint(1, 30)
    pts = [(rng.randrange(-2, rows + 2), rng.randrange(-2, cols + 2)) for _ in range(rng.randint(1, 40))]
    cells = [(r, c) for r in range(rows) for c in range(cols)]
    rr = np.array([r for r, _ in cells], dtype=np.int64)
    cc = np.array([c for _, c in cells], dtype=np.int64)
    dist, who = nearest(rr, cc, tuple(pts))
    for k, (r, c) in enumerate(cells):
        ds = [abs(r - a) + abs(c - b) for a, b in pts]
        assert dist[k] == min(ds) and who[k] == ds.index(min(ds))


@pytest.mark.parametrize("seed", range(6))
def test_work_cells_are_planned_cells_and_frontiers(seed):
    rng = np.random.default_rng(seed)
    rows, cols = int(rng.integers(2, 25)), int(rng.integers(2, 25))
    grid = Grid(rows, cols, rng.integers(0, 4, rows * cols, dtype=np.uint8).tobytes())
    w = work_cells(grid)
    assert work_cells(grid) is w  # memoised while the grid is unchanged
    want = []
    for i, v in enumerate(grid.data):
        r, c = divmod(i, cols)
        nbrs = [(r - 1, c), (r, c + 1), (r + 1, c), (r, c - 1)]
        if v == PLANNED or v == UNKNOWN and any(0 <= a < rows and 0 <= b < cols and grid.get(a, b) == COVERED
                                                 for a, b in nbrs):
            want.append(i)
    assert w.idx.tolist() == want
    assert (w.rr * cols + w.cc == w.idx).all()
    pts = ((0, 0), (rows - 1, cols - 1))
    assert all((a == b).all() for a, b in zip(w.nearest(pts), nearest(w.rr, w.cc, pts), strict=True))
    assert w.nearest(pts) is w.nearest(pts)
    grid.raise_cell(0, 0, COVERED)
    grid.raise_cell(rows - 1, 0, COVERED)
    assert isinstance(work_cells(grid), WorkCells)
    assert work_cells(grid).state == bytes(grid.data)


def share_split_loop(p, ctx, rivals):
    """``_share``'s split as the loop over the robots that ``_share_split`` replaces (the reference): the
    work cells from whole-grid masks (``Planner._work_view``, which ``yield_by="path"`` splits too), not
    from ``gridindex``, then each cell to its nearest robot."""
    view = p._work_view(ctx)
    if view is None or not rivals:
        return None
    idx, rr, cc = view
    dme = np.abs(rr - p.cell[0]) + np.abs(cc - p.cell[1])
    people = sorted([(robot_order(p.robot), -1, p.cell)] +
                    [(robot_order(rid), n, pos) for n, (rid, pos) in enumerate(rivals)])
    best_d = np.full(idx.size, 1 << 30)
    owner = np.full(idx.size, -1)
    for _, n, (pr, pc) in people:
        d = np.abs(rr - pr) + np.abs(cc - pc)
        take = d < best_d
        owner[take] = n
        best_d = np.where(take, d, best_d)
    return idx, best_d, owner, dme


def as_table(split):
    if split is None:
        return None
    idx, best_d, owner, dme = split
    return sorted(zip(idx.tolist(), best_d.tolist(), owner.tolist(), dme.tolist(), strict=True))


@pytest.mark.parametrize(("size", "robots", "seed", "limit", "room"),
                         [(60, 12, 0, None, 8), (50, 8, 3, None, 8), (45, 16, 5, None, 8), (60, 20, 3, 80, 10),
                          (80, 24, 2, 200, 15)])
def test_planner_shortcuts_agree_with_the_searches(monkeypatch, size, robots, seed, limit, room):
    """Office-like maps, many robots (robots wait for work, the shortcuts answer often): with
    ``switches.CHECK`` every shortcut's answer is checked against the search it skips (an AssertionError
    otherwise), and the run is the same as without it.  A small breadth-first budget (``limit``)
    brings the far search in on these small maps (and A* giving up on trips the price refuses)."""
    if limit is not None:
        monkeypatch.setattr(_Ctx, "SEARCH_LIMIT", limit)
    from misc_world.floorplan.mapgen import office_map
    from misc_world.floorplan.starts import resolve_starts
    from misc_world.launch.inprocess import RunConfig, run

    plan = office_map(size, size, seed, room=room)
    cfg = RunConfig(plan=plan, starts=resolve_starts(plan, robots, {}), map_name="o", max_ticks=20000)
    plain = run(cfg).report
    monkeypatch.setattr(switches, "CHECK", True)
    answers = {"yielded": 0, "reached": 0}
    bound, reached = _Ctx.own_work_bound, _Ctx._work_reached

    def count_yielded(ctx, yield_work):
        out = bound(ctx, yield_work)
        answers["yielded"] += out == float("inf")
        return out

    def count_reached(ctx, s, block):
        out = reached(ctx, s, block)
        answers["reached"] += out is not None
        return out

    split = planner_mod.Planner._share_split

    def checked_split(p, ctx, rivals):
        out = split(p, ctx, rivals)
        assert rivals == sorted(ctx.active_pos.items(), key=lambda kv: robot_order(kv[0]))
        assert as_table(out) == as_table(share_split_loop(p, ctx, rivals))
        answers["split"] = answers.get("split", 0) + (out is not None)
        return out

    monkeypatch.setattr(planner_mod.Planner, "_share_split", checked_split)
    monkeypatch.setattr(_Ctx, "own_work_bound", count_yielded)
    monkeypatch.setattr(_Ctx, "_work_reached", count_reached)
    checked = run(cfg).report
    assert answers["yielded"] > 0 and answers["reached"] > 0 and answers.get("split", 0) > 0, answers
    assert checked["complete"]
    for k in ("wall_time_s",):
        plain.pop(k)
        checked.pop(k)
    assert checked == plain


@pytest.mark.parametrize(("size", "robots", "seed", "limit"), [(40, 8, 0, None), (45, 12, 3, 80)])
def test_path_yield_shortcut_agrees_with_the_searches(monkeypatch, size, robots, seed, limit):
    """``yield_by="path"``: ``own_work_bound`` leaves out the cells another robot is nearer to by path
    (``_Ctx.not_mine``), as the searches do (the breadth-first one and, beyond its budget, the far
    one): with ``switches.CHECK`` the searches run anyway and raise where the bound says no work and they
    find some; the run is the same as without it."""
    if limit is not None:
        monkeypatch.setattr(_Ctx, "SEARCH_LIMIT", limit)
    from misc_world.floorplan.mapgen import office_map
    from misc_world.floorplan.starts import resolve_starts
    from misc_world.launch.inprocess import RunConfig, run

    plan = office_map(size, size, seed, room=8)
    cfg = RunConfig(plan=plan, starts=resolve_starts(plan, robots, {}), map_name="o", max_ticks=20000,
                    planner_options={"yield_by": "path"})
    plain = run(cfg).report
    monkeypatch.setattr(switches, "CHECK", True)
    answers = {"yielded": 0}
    bound = _Ctx.own_work_bound

    def count_yielded(ctx, yield_work):
        out = bound(ctx, yield_work)
        answers["yielded"] += out == float("inf")
        return out

    monkeypatch.setattr(_Ctx, "own_work_bound", count_yielded)
    checked = run(cfg).report
    assert answers["yielded"] > 0, answers
    assert checked["complete"]
    plain.pop("wall_time_s")
    checked.pop("wall_time_s")
    assert checked == plain


def astar_reference(ctx, goal, goals, avoid_robots, unknown_goal):
    """``_Ctx._astar`` as it was before it was written out for speed (the reference)."""
    import heapq

    cols, rows = ctx.cols, ctx.rows
    s = ctx.p.cell[0] * cols + ctx.p.cell[1]
    gr, gc = divmod(goal, cols)
    block = ctx._blocked(avoid_robots)
    edges = ctx.p.edges_from()
    st = ctx.merged()
    south, last = rows * cols - cols, cols - 1
    prev = {s: -1}
    g = {s: 0}
    sr, sc = divmod(s, cols)
    heap = [(abs(sr - gr) + abs(sc - gc), 0, s)]
    while heap:
        _, gi, i = heapq.heappop(heap)
        if i in goals and i != s:
            return ctx._unwind(prev, i)
        if gi > g.get(i, gi):
            continue
        c = i % cols
        ei = edges.get(i) if edges else None
        for j, ok in ((i - cols, i >= cols), (i + 1, c != last), (i + cols, i < south), (i - 1, c != 0)):
            if not ok or j in block or (ei is not None and j in ei):
                continue
            v = st[j]
            if not (v in (COVERED, PLANNED) or unknown_goal and v == UNKNOWN and j in goals):
                continue
            nj = gi + 1
            if nj < g.get(j, 1 << 60):
                g[j] = nj
                prev[j] = i
                jr, jc = divmod(j, cols)
                heapq.heappush(heap, (nj + abs(jr - gr) + abs(jc - gc), nj, j))
    return None


@pytest.mark.parametrize("seed", range(40))
def test_astar_finds_the_path_it_found_before(seed):
    """The written-out A* returns the very path of the loop it replaced (random grids, walls felt
    between cells, bodies, this tick's writes, unknown goals)."""
    from misc_agent.planner import Planner
    from misc_agent.planner.context import _Ctx

    rng = random.Random(seed)
    rows, cols = rng.randint(2, 40), rng.randint(2, 40)
    weights = rng.choice(((5, 1, 2, 12), (1, 2, 1, 6), (0, 1, 1, 3)))
    data = bytes(rng.choices((UNKNOWN, PLANNED, 2, COVERED), weights=weights, k=rows * cols))
    start = (rng.randrange(rows), rng.randrange(cols))
    p = Planner("3", rows, cols, start=start)
    p.cell = start
    for _ in range(rng.randint(0, 30)):
        i = rng.randrange(rows * cols)
        j = i + rng.choice((1, -1, cols, -cols))
        if 0 <= j < rows * cols:
            p.blocked_edges.update({(i, j), (j, i)})
    for _ in range(rng.randint(0, 3)):
        p.avoid[(rng.randrange(rows), rng.randrange(cols))] = 10
    grid = Grid(rows, cols, data)
    for _ in range(8):
        ctx = _Ctx(p, grid, {}, frozenset())
        for _ in range(rng.randint(0, 4)):
            ctx.write((rng.randrange(rows), rng.randrange(cols)), rng.choice((PLANNED, 2, COVERED)))
        for _ in range(rng.randint(0, 3)):
            ctx.permanent.add((rng.randrange(rows), rng.randrange(cols)))
        goals = {rng.randrange(rows * cols) for _ in range(rng.randint(1, 6))}
        goal = rng.choice(sorted(goals))
        unknown = rng.random() < 0.5
        assert ctx._astar(goal, goals, False, unknown) == astar_reference(ctx, goal, goals, False, unknown)


def random_view(rng, rows, cols, robots, weights=None):
    """A random grid, a planner at a random cell and the others' announcements (some at work, some
    on trips, some waiting), with some of this tick's writes."""
    from misc_agent.planner import Others, Planner
    from misc_agent.planner.context import _Ctx
    from misc_mapstore.protocol.messages import Announce

    weights = weights or rng.choice(((5, 2, 2, 8), (1, 3, 1, 6), (8, 1, 1, 2)))
    grid = Grid(rows, cols, bytes(rng.choices((UNKNOWN, PLANNED, 2, COVERED), weights=weights, k=rows * cols)))
    ids = rng.sample(range(1, 40), robots)
    me = str(ids[0])
    phases = ("online", "boundary", "to-planned", "waiting", "done")
    others = {}
    for rid in ids:
        cell = (rng.randrange(rows), rng.randrange(cols))
        moving = rng.random() < 0.3
        target = (min(rows - 1, cell[0] + 1), cell[1]) if moving or rng.random() < 0.2 else None
        goal = (rng.randrange(rows), rng.randrange(cols)) if rng.random() < 0.4 else None
        others[str(rid)] = Announce(str(rid), cell, cell, target, rng.randrange(4), rng.choice(phases), moving, goal)
    p = Planner(me, rows, cols, start=others[me].cell, yield_slack=rng.choice((1.0, 1.0, 2.0, 0.5)),
                reserve_radius=rng.choice((0, 2, 2)), yield_goals=rng.random() < 0.8)
    p.cell = others[me].cell
    failed = frozenset(rid for rid in others if rid != me and rng.random() < 0.1)
    ctx = _Ctx(p, grid, Others(others, failed), failed)
    for _ in range(rng.randint(0, 5)):
        ctx.write((rng.randrange(rows), rng.randrange(cols)), rng.choice((PLANNED, PLANNED, 2, COVERED)))
    return p, ctx


@pytest.mark.parametrize("seed", range(60))
def test_work_cells_by_nearest_rival_equal_the_pass_per_rival(seed):
    """``_candidates`` and ``_share_split`` (shared work cells, nearest rivals) give what the whole-grid
    masks and the pass per rival gave: the same cells in the same order, the same owners."""
    rng = random.Random(seed)
    rows, cols = rng.randint(2, 30), rng.randint(2, 30)
    p, ctx = random_view(rng, rows, cols, rng.randint(1, 12))
    for kind in ("planned", "frontier"):
        for yield_work in (True, False):
            assert ctx._candidates(kind, yield_work).tolist() == ctx._candidates_loop(kind, yield_work).tolist()
    rivals = ctx.active_by_order()
    assert as_table(p._share_split(ctx, rivals)) == as_table(share_split_loop(p, ctx, rivals))


@pytest.mark.parametrize("seed", range(60))
def test_own_work_bound_is_below_any_way_the_searches_find(seed, monkeypatch):
    monkeypatch.setattr(switches, "CHECK", True)  # nearest_work searches anyway, raises if it finds work
    rng = random.Random(1000 + seed)
    rows, cols = rng.randint(2, 30), rng.randint(2, 30)
    weights = (0.1, 0.1, 1, 10) if seed % 2 else None  # little work left: often all of it yielded
    p, ctx = random_view(rng, rows, cols, rng.randint(2, 16), weights)
    for yield_work in (True, False):
        for avoid in (False, True):
            found = ctx.nearest_work(yield_work, avoid_robots=avoid)  # (raises if the bound is inf)
            if found is not None:
                assert len(found[0]) >= ctx.own_work_bound(yield_work)
