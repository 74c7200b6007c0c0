"""``Planner.fast_run`` (m ticks straight on at once) plans what m ``fast_step`` calls plan.

At every tick of whole in-process runs (open maps, an office map, random maps with a kill and an add,
planner options), each live robot's planner is copied twice: one copy runs ``fast_run`` for up to
``_N`` ticks on a copy of the grid (its merged writes applied), the other ``fast_step`` tick by
tick for as many ticks (each one's writes applied, each a FORWARD that moves); the fields of the two
copies, the two grids and the last tick's target and phase must be equal.  Where ``fast_run`` plans
nothing, nothing of its planner changed.  ``FastForward`` (``tests/world/test_fast_forward.py``)
checks the whole runs it makes with it."""

from __future__ import annotations

import copy
import random

import pytest

from misc_agent.planner import Others, Planner
from misc_mapstore.protocol.cells import STEPS
from misc_mapstore.protocol.messages import Action
from misc_world.floorplan import load
from misc_world.floorplan.mapgen import office_map, open_map, random_map
from misc_world.floorplan.starts import resolve_starts
from misc_world.launch.inprocess import Add, Kill, RunConfig, run

_N = 9  # ticks asked of each fast_run


def _twin(p: Planner) -> Planner:
    q = copy.copy(p)
    q.gate_stack = list(p.gate_stack)
    return q


def _apply_run(data: bytearray, writes) -> None:
    for lo, stride, count, v in writes:
        for j in range(lo, lo + count * stride, stride):
            data[j] = max(data[j], v)


class _Compare:
    """An ``on_tick`` hook: ``fast_run`` against ``fast_step`` for every live robot, before its next tick."""

    def __init__(self) -> None:
        self.runs = 0  # fast_run calls that planned ticks
        self.ticks = 0  # the ticks they planned
        self.none = 0  # calls that planned none

    def __call__(self, tick, core, grid, planners) -> None:
        announces = {r: s.announce for r, s in core.slots.items() if s.announce is not None}
        if len(core.live()) != len(core.slots):
            return  # (``fast_step`` is for ticks where no robot failed or ended)
        ix = Others(announces, frozenset()).index()
        for r in core.live():
            st = core.engine.state(r)
            if st.contacts or st.bumped:
                continue
            p = planners[r]
            a, b = _twin(p), _twin(p)
            da, db = bytearray(grid.data), bytearray(grid.data)
            got = a.fast_run(core.tick, st.cell, st.heading, da, ix, _N)
            if got is None:
                self.none += 1
                assert vars(a) == vars(p) and da == grid.data, (r, tick)
                continue
            m, target, phase, writes = got
            assert 1 <= m <= _N
            _apply_run(da, writes)
            cell, h = st.cell, st.heading
            for dt in range(m):
                d = b.fast_step(core.tick + dt, cell, h, db, ix)
                assert d is not None and d[0] == Action.FORWARD and d[4] == (), (r, tick, dt, d)
                for rr, cc, v in d[1]:
                    j = rr * grid.cols + cc
                    db[j] = max(db[j], v)
                cell = (cell[0] + STEPS[h][0], cell[1] + STEPS[h][1])
            assert (target, phase) == (d[2], d[3]), (r, tick)
            assert vars(a) == vars(b), (r, tick)
            assert da == db, (r, tick)
            self.runs += 1
            self.ticks += m


def _cases():
    plan = open_map(40, 40)
    yield "open40", RunConfig(plan=plan, starts=resolve_starts(plan, 4, {}), map_name="o", max_ticks=500)
    plan = open_map(30, 24)
    yield "open-options", RunConfig(plan=plan, starts=resolve_starts(plan, 3, {}), map_name="o", max_ticks=400,
                                    planner_options={"pocket_first": False, "leftover_first": False})
    plan = office_map(60, 60, 3)
    yield "office60", RunConfig(plan=plan, starts=resolve_starts(plan, 6, {}), map_name="f", max_ticks=400)
    plan = load("pillars")
    yield "pillars", RunConfig(plan=plan, starts=resolve_starts(plan, 3, {}), map_name="p", max_ticks=300)
    for seed in (1, 6):
        plan = random_map(seed)
        yield f"rand{seed}", RunConfig(plan=plan, starts=resolve_starts(plan, 4, {}), map_name="r", max_ticks=300,
                                       kills=[Kill("1", 200)], adds=[Add("5", 220)])


@pytest.mark.parametrize("name,cfg", list(_cases()), ids=[n for n, _ in _cases()])
def test_fast_run_plans_what_fast_step_plans_tick_by_tick(name, cfg):
    hook = _Compare()
    run(cfg, on_tick=hook)
    assert hook.runs > 0 and hook.none > 0, (hook.runs, hook.none)
    if name.startswith("open"):
        assert hook.ticks > 3 * hook.runs  # runs of several ticks straight on, not single ticks


def test_fast_run_on_random_strips_plans_what_fast_step_plans():
    """Random grids round a robot heading down a strip (the right side mostly COVERED, the strip and
    the left side random), random phases, GATEs, options and another robot's announcement: the same
    as ``fast_step`` tick by tick, each time, for every length asked (pockets on the left, pinches,
    held cells and the border included)."""
    from misc_mapstore.protocol.lattice import COVERED, OBSTACLE, PLANNED, UNKNOWN
    from misc_mapstore.protocol.messages import Announce

    rng = random.Random(15)
    rows = cols = 14
    seen = {"ran": 0}
    for trial in range(3000):
        h = rng.randrange(4)
        # the robot at (r, c); the strip ahead of it, in grid cells
        r, c = rng.randrange(1, rows - 1), rng.randrange(1, cols - 1)
        data = bytearray(rng.choice((COVERED, COVERED, PLANNED, UNKNOWN, OBSTACLE)) for _ in range(rows * cols))
        dr, dc = STEPS[h]
        rr, rc = STEPS[(h + 1) % 4]
        for t in range(-1, rows):
            a, b = r + t * dr, c + t * dc
            if not (0 <= a < rows and 0 <= b < cols):
                break
            if 0 <= a + rr < rows and 0 <= b + rc < cols and rng.random() < 0.95:
                data[(a + rr) * cols + b + rc] = COVERED
            if t == -1 and rng.random() < 0.3:  # behind the robot: mostly COVERED
                data[a * cols + b] = rng.choice((PLANNED, UNKNOWN, OBSTACLE))
                continue
            data[a * cols + b] = COVERED if t <= 0 else rng.choice((PLANNED, UNKNOWN, UNKNOWN, UNKNOWN, COVERED
                                                                    if rng.random() < 0.1 else PLANNED))
        p = Planner("1", rows, cols, start=(0, 0), pocket_first=rng.random() < 0.8,
                    leftover_first=rng.random() < 0.8)
        p.phase = rng.choice(("boundary", "online", "online", "detour", "to_planned"))
        p.heading, p.cell = h, (r, c)
        if rng.random() < 0.3:
            p.gate_stack = [(rng.randrange(rows), rng.randrange(cols)) for _ in range(3)]
        if rng.random() < 0.05:
            p.proven = {0}
        ann = {}
        if rng.random() < 0.3:
            oc = (rng.randrange(rows), rng.randrange(cols))
            ot = (oc[0] + 1, oc[1]) if rng.random() < 0.5 else None
            ann["2"] = Announce("2", (rows - 1, cols - 1), oc, ot, 0, "online", rng.random() < 0.5, None)
        ix = Others(ann, frozenset()).index()
        n = rng.randrange(1, 10)
        a, b = _twin(p), _twin(p)
        da, db = bytearray(data), bytearray(data)
        got = a.fast_run(5, (r, c), h, da, ix, n)
        if got is None:
            assert vars(a) == vars(p) and da == data, trial
            continue
        m, target, phase, writes = got
        assert 1 <= m <= n
        _apply_run(da, writes)
        cell = (r, c)
        for dt in range(m):
            d = b.fast_step(5 + dt, cell, h, db, ix)
            assert d is not None and d[0] == Action.FORWARD and d[4] == (), (trial, dt, d)
            for wr, wc, v in d[1]:
                db[wr * cols + wc] = max(db[wr * cols + wc], v)
            cell = (cell[0] + dr, cell[1] + dc)
        assert (target, phase) == (d[2], d[3]), trial
        assert vars(a) == vars(b), trial
        assert da == db, trial
        seen["ran"] += 1
    assert seen["ran"] > 300, seen
