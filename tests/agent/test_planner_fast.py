"""``Planner.step``'s fast path (``_fast_step``) plans the common tick as the full path does.

Every tick of whole in-process runs (built-in and random maps, kills, adds, a failed robot's body,
the paper's policy, the planner options that change the local rule; their first ``_TICKS`` ticks), each
robot's planner is copied
before it steps: the copy plans the tick in full (``switches.FAST`` off), the planner itself with the
fast path on; the decisions and every field of the two planners must be equal.  The runs step tick by
tick (``fast_forward=False``), so the fast path is reached through ``step`` as in an agent process.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

import misc_agent.planner as planner_mod
import misc_agent.planner.switches as switches
from misc_agent.planner import Planner
from misc_world.floorplan import load
from misc_world.floorplan.mapgen import open_map, random_map
from misc_world.floorplan.starts import resolve_starts
from misc_world.launch.inprocess import Add, Kill, RunConfig, run

_TICKS = 300  # (each tick deep-copies every planner: the runs are cut short)
# caches that a full tick may build and the fast path never needs (of ``blocked_edges``; the searches' memos)
_CACHES = {"_edges_from", "_edges_n", "_edge_arrays", "_free_memo", "_bfs_memo"}


def _fields(p: Planner) -> dict:
    out = {}
    for k, v in vars(p).items():
        if k in _CACHES:
            continue
        out[k] = v.tolist() if isinstance(v, np.ndarray) else v
    return out


class _Checked:
    """Wraps ``Planner.step``: the full path on a copy, the fast path on the planner, compared."""

    def __init__(self) -> None:
        self.fast = 0  # ticks the fast path planned
        self.full = 0  # ticks it left to the full path
        self.inner = Planner.step
        self.fast_step = Planner._fast_step

    def counting(self):
        def fast_step(p: Planner, *args):
            d = self.fast_step(p, *args)
            if switches.FAST:  # (not the copy's full tick)
                if d is None:
                    self.full += 1
                else:
                    self.fast += 1
            return d
        return fast_step

    def method(self):
        def step(p: Planner, obs, grid, others, failed=frozenset()):
            return self(p, obs, grid, others, failed)
        return step

    def __call__(self, p: Planner, obs, grid, others, failed=frozenset()):
        twin = copy.deepcopy(p)
        switches.FAST = False
        try:
            want = self.inner(twin, obs, grid, others, failed)
        finally:
            switches.FAST = True
        got = self.inner(p, obs, grid, others, failed)
        assert got == want, (p.robot, obs.tick)
        assert _fields(p) == _fields(twin), (p.robot, obs.tick)
        return got


def _cases():
    for m, k in (("paper", 3), ("gates", 4), ("cave", 3), ("pillars", 2), ("tees", 6)):
        plan = load(m)
        yield m, RunConfig(plan=plan, starts=resolve_starts(plan, k, {}), map_name=m, max_ticks=_TICKS,
                           fast_forward=False)
    plan = load("gates")
    yield "gates-paper", RunConfig(plan=plan, starts=resolve_starts(plan, 4, {}), map_name="g", policy="paper",
                                   max_ticks=_TICKS, fast_forward=False)
    plan = load("paper")
    yield "paper-options", RunConfig(plan=plan, starts=resolve_starts(plan, 3, {}), map_name="p", max_ticks=_TICKS,
                                     fast_forward=False,
                                     planner_options={"plan_right": False, "pocket_first": False,
                                                      "leftover_first": False})
    for seed in (0, 3, 5, 9, 13):
        plan = random_map(seed)
        k = 2 + seed % 4
        yield f"rand{seed}", RunConfig(plan=plan, starts=resolve_starts(plan, k, {}), map_name="r", max_ticks=_TICKS,
                                       kills=[Kill("1", 25 + seed)], adds=[Add(str(k + 1), 40 + seed)],
                                       fast_forward=False)
    plan = open_map(40, 40)
    yield "open40", RunConfig(plan=plan, starts=resolve_starts(plan, 8, {}), map_name="o", max_ticks=_TICKS,
                              fast_forward=False)


@pytest.mark.parametrize("name,cfg", list(_cases()), ids=[n for n, _ in _cases()])
def test_fast_path_plans_every_tick_as_the_full_path(monkeypatch, name, cfg):
    checked = _Checked()
    monkeypatch.setattr(Planner, "step", checked.method())
    monkeypatch.setattr(Planner, "_fast_step", checked.counting())
    run(cfg)
    # both paths were taken: the check compared something on each
    assert checked.fast > 0 and checked.full > 0, (checked.fast, checked.full)


def test_fast_path_is_most_ticks_on_an_open_map(monkeypatch):
    """On an open map nearly every tick is the common one (a figure a regression would drop)."""
    checked = _Checked()
    monkeypatch.setattr(Planner, "step", checked.method())
    monkeypatch.setattr(Planner, "_fast_step", checked.counting())
    plan = open_map(30, 30)
    run(RunConfig(plan=plan, starts=resolve_starts(plan, 4, {}), map_name="o", max_ticks=_TICKS, fast_forward=False))
    assert checked.fast > 0.8 * (checked.fast + checked.full)  # (about 87%: the first ring feels the walls)


def test_fast_path_takes_ticks_whose_walls_felt_are_the_grid_edge(monkeypatch):
    """A robot walking along the grid's edge feels it (its first ring): ``contacts_off_grid``, the fast
    path plans those ticks too, as the full path does (checked tick by tick), and leaves ticks with a
    wall felt on the grid to the full path."""
    checked = _Checked()
    monkeypatch.setattr(Planner, "step", checked.method())
    seen = {"edge": 0, "inner_wall": 0}
    inner = Planner._fast_step

    def fast_step(p, obs, grid, others, failed):
        d = inner(p, obs, grid, others, failed)
        if switches.FAST and obs.contacts:
            off = planner_mod.contacts_off_grid(p.rows, p.cols, obs.cell, obs.heading, obs.contacts)
            if off:
                seen["edge"] += d is not None
            else:
                assert d is None
                seen["inner_wall"] += 1
        return d

    monkeypatch.setattr(Planner, "_fast_step", fast_step)
    plan = open_map(30, 30)
    run(RunConfig(plan=plan, starts=resolve_starts(plan, 4, {}), map_name="o", max_ticks=150, fast_forward=False))
    plan = load("pillars")
    run(RunConfig(plan=plan, starts=resolve_starts(plan, 3, {}), map_name="p", max_ticks=150, fast_forward=False))
    assert seen["edge"] > 50 and seen["inner_wall"] > 50, seen
