"""The planner's local rule on its hot path, against the plain rule it stands for.

``Planner._around`` (the open neighbours and the reopened one in one pass), ``_open_beside`` (the
one-cell pocket test), ``_Ctx.may_hold`` (the quick test before ``held``) and the GATE test's ring
mask read the tick's view (the grid, this tick's writes, the walls felt, the failed bodies, the other
robots) in fewer steps than the plain queries; on many random states they must give the same
answers as those queries (``ctx.is_open``, ``ctx.held``, ``ctx.val``).
"""

from __future__ import annotations

import random

import pytest

from misc_agent.planner import Planner
from misc_agent.planner.context import _Ctx, _open_beside
from misc_agent.planner.neighbourhood import _ORDER_STEPS, _RING, _edge_runs
from misc_mapstore.protocol.cells import STEPS
from misc_mapstore.protocol.lattice import COVERED, OBSTACLE, PLANNED, Grid
from misc_mapstore.protocol.messages import Announce, Phase

PHASES = [p.value for p in Phase]


def random_view(rng: random.Random):
    """A planner in a random tick's view: grid states, pending writes, walls, bodies, robots."""
    rows, cols = rng.randrange(1, 9), rng.randrange(1, 9)
    grid = Grid(rows, cols)
    weights = rng.choice([(5, 3, 1, 4), (1, 1, 1, 1), (8, 1, 0, 1), (1, 4, 3, 6)])
    for i in range(rows * cols):
        grid.data[i] = rng.choices(range(4), weights)[0]

    def cell(margin: int = 0):
        return (rng.randrange(-margin, rows + margin), rng.randrange(-margin, cols + margin))

    others = {}
    for k in range(rng.randrange(0, 5)):
        rid = str(k + 2)
        c = cell()
        others[rid] = Announce(rid, cell(), c, rng.choice([None, cell(), (c[0], c[1] + 1)]), rng.randrange(4),
                               rng.choice(PHASES), rng.random() < 0.5, rng.choice([None, cell()]))
    failed = frozenset(r for r in others if rng.random() < 0.3)
    p = Planner("1", rows, cols, start=cell())
    p.cell = cell()
    p.heading = rng.randrange(4)
    p.phase = rng.choice(PHASES)
    for _ in range(rng.randrange(0, 3)):
        p.proven.add(rng.randrange(rows * cols))
    for _ in range(rng.randrange(0, 3)):
        a, b = cell(), cell()
        p.blocked_edges.add((a[0] * cols + a[1], b[0] * cols + b[1]))
    ctx = _Ctx(p, grid, others, failed)
    # this tick's writes as the planner makes them: its own cell COVERED (no ``raised``), then others
    i = p.cell[0] * cols + p.cell[1]
    if rng.random() < 0.7 and grid.data[i] < COVERED:
        ctx.pending[i] = COVERED
        ctx.writes.append((p.cell[0], p.cell[1], COVERED))
    for _ in range(rng.randrange(0, 4)):
        ctx.write(cell(), rng.choice([PLANNED, OBSTACLE, COVERED]))
    ctx.walls = {cell(1) for _ in range(rng.randrange(0, 3))}
    for _ in range(rng.randrange(0, 2)):
        ctx.permanent.add(cell())
    for _ in range(rng.randrange(0, 2)):
        ctx.add_robot_cell(cell())
    return p, ctx


def reopened_reference(p: Planner, ctx: _Ctx):
    """``_reopened`` as the plain rule: the first neighbour in candidate order that is OBSTACLE in
    this tick's view, no wall felt towards it, no body, not proven, no robot, never bumped from here."""
    cols = p.cols
    i = p.cell[0] * cols + p.cell[1]
    for dr, dc in _ORDER_STEPS[p.heading]:
        n = (p.cell[0] + dr, p.cell[1] + dc)
        if not ctx.in_bounds(n) or ctx.val(n) != OBSTACLE:
            continue
        j = n[0] * cols + n[1]
        if (n not in ctx.walls and n not in ctx.permanent and j not in p.proven and not ctx.is_robot(n)
                and not ctx.is_maybe(n) and (i, j) not in p.blocked_edges):
            return n
    return None


def gate_reference(p: Planner, ctx: _Ctx, n) -> bool:
    """The GATE test as the plain rule: the uncovered cells of ``n``'s ring (in the map, below
    OBSTACLE in this tick's view, no wall felt, not the robot's own cell) fall into two or more pieces."""
    if p.phase == Phase.BOUNDARY.value:
        return False
    ring = []
    for dr, dc in _RING:
        m = (n[0] + dr, n[1] + dc)
        ring.append(ctx.in_bounds(m) and m != p.cell and ctx.val(m) <= PLANNED and m not in ctx.walls)
    return _edge_runs(ring) >= 2


@pytest.mark.parametrize("seed", range(300))
def test_hot_path_answers_as_the_plain_queries(seed):
    rng = random.Random(seed)
    p, ctx = random_view(rng)
    r0, c0 = p.cell
    opens, reopened = p._around(ctx)
    assert opens == [n for n in ((r0 + dr, c0 + dc) for dr, dc in _ORDER_STEPS[p.heading]) if ctx.is_open(n)]
    assert reopened == reopened_reference(p, ctx) == p._reopened(ctx)
    cells = [(r, c) for r in range(-1, p.rows + 1) for c in range(-1, p.cols + 1)]
    for n in cells:
        if not ctx.may_hold(n):
            assert not ctx.held(n)
        for but in [p.cell, *((n[0] + dr, n[1] + dc) for dr, dc in STEPS)]:
            assert _open_beside(ctx, n, but) == any(m != but and ctx.is_open(m)
                                                    for m in ((n[0] + dr, n[1] + dc) for dr, dc in STEPS))
        if ctx.in_bounds(n):
            assert p._is_gate(ctx, n) == gate_reference(p, ctx, n), n


def test_the_grid_edge_felt_is_no_cell_the_searches_leave_out(monkeypatch):
    """A robot on the grid's edge feels the edge (a contact towards a cell off the grid).  Before, that
    off-grid cell went into the tick's walls felt, and the searches of a dead end took it for a robot
    (``felt_robots``) and, as a flat index, blocked a real cell: (r, cols) is (r + 1, 0), (r, -1) is
    (r - 1, cols - 1).  Whole runs on maps whose free cells reach the grid's edge: every cell the
    searches leave out for what was felt is on the grid."""
    from misc_world.floorplan import load
    from misc_world.floorplan.mapgen import open_map
    from misc_world.floorplan.starts import resolve_starts
    from misc_world.launch.inprocess import RunConfig, run

    inner = _Ctx.felt_robots
    seen = {"calls": 0}

    def felt_robots(ctx):
        cells = inner(ctx)
        seen["calls"] += 1
        off = [c for c in cells if not (0 <= c[0] < ctx.rows and 0 <= c[1] < ctx.cols)]
        assert not off, f"off-grid cells taken for robots: {off}"
        return cells

    monkeypatch.setattr(_Ctx, "felt_robots", felt_robots)
    for plan, k in ((open_map(12, 12), 3), (load("spiral"), 3)):
        rep = run(RunConfig(plan=plan, starts=resolve_starts(plan, k, {}), map_name="m", fast_forward=False)).report
        assert rep["complete"]
    assert seen["calls"] > 0
