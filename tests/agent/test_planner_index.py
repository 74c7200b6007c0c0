"""The planner's shared per-tick index of the other robots, and ``fast_init``.

``Others`` indexes a tick's announcements once for every planner of the tick; each planner's view of
the others (where robots are, may be, claim, work, are going, started) must equal what the direct
per-robot loop over the announcements gives, for any mix of moving, waiting, idle and failed robots.
"""

from __future__ import annotations

import dataclasses
import inspect
import random

import pytest

from misc_agent.planner import Decision, Others, Planner
from misc_agent.planner.context import _Ctx
from misc_agent.planner.neighbourhood import _IDLE_PHASES
from misc_mapstore.protocol.frozen import fast_init
from misc_mapstore.protocol.lattice import Grid
from misc_mapstore.protocol.messages import Action, ActionMsg, Announce, Observation, Phase, Tick, TickRobot

PHASES = [p.value for p in Phase]


def reference(me: str, heading: int, others: dict, failed: set) -> dict:
    """The view of the other robots as one loop over the announcements (failed robots aside)."""
    robot_cells, maybe, claims, active, goals, starts = set(), set(), {}, {}, [], set()
    for rid, a in others.items():
        if rid == me or a is None:
            continue
        starts.add(a.start)
        if rid in failed:
            continue
        c, t = a.cell, a.target
        if a.moving and t is not None:
            robot_cells.add(t)
            maybe.add(c)
            if a.heading != heading:
                robot_cells.add(c)
            pos = t
        else:
            robot_cells.add(c)
            if t is not None:
                claims[t] = rid
            pos = c
        if a.phase not in _IDLE_PHASES:
            active[rid] = pos
            if a.goal is not None:
                goals.append(a.goal)
    return {"robot_cells": robot_cells, "maybe_cells": maybe, "claims": claims, "active_pos": active,
            "goals": sorted(goals), "starts": starts}


def random_others(rng: random.Random, n: int, size: int) -> dict:
    def cell():
        return (rng.randrange(size), rng.randrange(size))

    out = {}
    for i in range(1, n + 1):
        c = cell()
        t = rng.choice([None, cell(), (c[0] + 1, c[1])])
        out[str(i)] = Announce(str(i), cell(), c, t, rng.randrange(4), rng.choice(PHASES), rng.random() < 0.5,
                               rng.choice([None, cell()]))
    if rng.random() < 0.2:
        out[str(n + 1)] = None
    return out


@pytest.mark.parametrize("seed", range(60))
def test_shared_index_equals_the_per_robot_loop(seed):
    rng = random.Random(seed)
    size = rng.choice([3, 5, 8])  # small: many robots share cells and targets
    others = random_others(rng, rng.randrange(1, 12), size)
    ids = [r for r in others if others[r] is not None]
    failed = frozenset(rng.sample(ids, min(len(ids), rng.randrange(0, 3))))
    shared = Others(others, failed)
    grid = Grid(size, size)
    for me in [*ids[:4], "zz"]:
        p = Planner(me, size, size, start=(0, 0))
        p.heading = rng.randrange(4)
        p.cell = (rng.randrange(size), rng.randrange(size))
        for view in (shared, others):  # one shared index, and a plain dict indexed per call
            ctx = _Ctx(p, grid, view, failed)
            ref = reference(me, p.heading, others, set(failed))
            cells = [(r, c) for r in range(-1, size + 1) for c in range(-1, size + 1)]
            # the hot-path queries first (before any set is built), then the sets
            robot_now = {n for n in cells if ctx.is_robot(n)}
            maybe_now = {n for n in cells if ctx.is_maybe(n)}
            assert robot_now == ref["robot_cells"] | ctx._xrobot
            assert maybe_now == ref["maybe_cells"] | ctx._xmaybe
            assert ctx.robot_cells == robot_now
            assert ctx.maybe_cells == maybe_now
            assert ctx.claims == ref["claims"]
            assert ctx.active_pos == ref["active_pos"]
            assert sorted(ctx.goals) == ref["goals"]
            assert ctx.starts == ref["starts"]
            # failed robots' bodies (or the cells they may be in) are held
            for rid in failed:
                if rid == me:
                    continue
                a = others[rid]
                body = p.bodies.get(rid)
                if body is not None:
                    assert body in ctx.permanent and ctx.is_robot(body)
                else:
                    assert a.cell in ctx.unsure and a.target in ctx.unsure
            ctx.add_robot_cell((size + 5, 0))
            assert ctx.is_robot((size + 5, 0)) and (size + 5, 0) in ctx.robot_cells


def test_others_is_reused_only_for_the_same_failed_set():
    a = {"1": Announce("1", (0, 0), (0, 0), None, 0, "online")}
    o = Others(a, frozenset({"2"}))
    assert Others.of(o, frozenset({"2"})) is o
    assert Others.of(o, {"2"}) is o
    other = Others.of(o, frozenset())
    assert other is not o and other.failed == frozenset() and dict(other) == a


@pytest.mark.parametrize("cls", [Announce, Observation, ActionMsg, TickRobot, Tick, Decision])
def test_fast_init_keeps_the_dataclass_contract(cls):
    sig = inspect.signature(cls.__init__)
    names = [f.name for f in dataclasses.fields(cls)]
    assert list(sig.parameters)[1:] == names
    for f in dataclasses.fields(cls):
        default = sig.parameters[f.name].default
        assert default == (inspect.Parameter.empty if f.default is dataclasses.MISSING else f.default)


def test_fast_init_instances_are_frozen_equal_and_hashable():
    a = Announce("1", (0, 0), (1, 1), (1, 2), 1, "online", True)
    b = Announce(robot="1", start=(0, 0), cell=(1, 1), target=(1, 2), heading=1, phase="online", moving=True)
    assert a == b and hash(a) == hash(b) and a.goal is None
    assert repr(a).startswith("Announce(robot='1'")
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.cell = (2, 2)  # type: ignore[misc]
    with pytest.raises(TypeError):
        Announce("1", (0, 0))  # type: ignore[call-arg]
    d = Decision(Action.WAIT, (), None, "online")
    assert d.fallback is False and d.events == ()
    assert dataclasses.replace(d, phase="done").phase == "done"


def test_fast_init_refuses_what_it_cannot_keep():
    @dataclasses.dataclass(frozen=True)
    class NoSlots:
        x: int

    @dataclasses.dataclass(frozen=True, slots=True)
    class Factory:
        x: list = dataclasses.field(default_factory=list)

    @dataclasses.dataclass(slots=True)
    class NotFrozen:
        x: int

    for c in (NoSlots, Factory, NotFrozen):
        with pytest.raises(TypeError):
            fast_init(c)


def test_observation_built_fast_is_the_same_value():
    o = Observation("1", 3, (1, 1), 2, frozenset({"front"}))
    assert o.bumped is False and o == Observation("1", 3, (1, 1), 2, frozenset({"front"}), False)


@pytest.mark.parametrize("seed", range(20))
def test_ctx_fast_views_equal_the_cell_by_cell_queries(seed):
    """``merged()`` (the states with this tick's writes, for the searches) gives what ``_state`` and
    ``val`` give cell by cell, before and after more writes, with walls felt and failed bodies."""
    rng = random.Random(seed)
    rows, cols = rng.choice([(4, 5), (7, 7), (9, 3)])
    grid = Grid(rows, cols)
    for i in range(rows * cols):
        grid.data[i] = rng.randrange(4)
    p = Planner("1", rows, cols, start=(0, 0))
    p.cell = (rng.randrange(rows), rng.randrange(cols))
    ctx = _Ctx(p, grid, {}, frozenset())
    cells = [(r, c) for r in range(-1, rows + 1) for c in range(-1, cols + 1)]
    ctx.walls = set(rng.sample(cells, 3))
    ctx.permanent = set(rng.sample(cells, 2))
    for _ in range(3):
        assert list(ctx.merged()) == [ctx._state(i) for i in range(rows * cols)]
        assert all(ctx.merged()[r * cols + c] == ctx.val((r, c)) for r in range(rows) for c in range(cols))
        for _ in range(rng.randrange(1, 6)):  # this tick's writes: merged() follows them
            ctx.write((rng.randrange(rows), rng.randrange(cols)), rng.randrange(1, 4))


def test_edges_from_follows_the_blocked_edges():
    """``edges_from`` (the walls felt, by cell, for the searches) is ``blocked_edges`` grouped by the
    first cell, also after more walls are felt."""
    rng = random.Random(3)
    p = Planner("1", 9, 9, start=(0, 0))
    for _ in range(5):
        for _ in range(rng.randrange(1, 6)):
            i, j = rng.randrange(81), rng.randrange(81)
            p.blocked_edges.add((i, j))
        ef = p.edges_from()
        assert {(i, j) for i, js in ef.items() for j in js} == p.blocked_edges
        assert p.edges_from() is ef  # nothing new: the same index
