"""``FastForward``: runs of common ticks advanced at once give the run that stepping every tick gives.

Whole in-process runs with ``fast_forward`` on and off: the same report (every robot's moves, path
figures and events, the makespan), the same grid, gates and phases; on open maps most ticks are
advanced at once.  A hook without ``skips_ticks`` still sees every tick."""

from __future__ import annotations

import pytest

from misc_world.floorplan import load
from misc_world.floorplan.mapgen import open_map, random_map
from misc_world.floorplan.starts import resolve_starts
from misc_world.launch.inprocess import FF_MAX, Add, Kill, RunConfig, run


def _same_run(cfg: RunConfig):
    a = run(RunConfig(**{**cfg.__dict__, "fast_forward": False}))
    b = run(RunConfig(**{**cfg.__dict__, "fast_forward": True}))
    ra, rb = dict(a.report), dict(b.report)
    ra.pop("wall_time_s")
    rb.pop("wall_time_s")
    assert ra == rb
    assert a.grid == b.grid and a.gates == b.gates and a.phases == b.phases
    assert a.fast_forward_ticks == 0
    return b


@pytest.mark.parametrize("size,k", [(60, 8), (90, 16), (40, 1)])
def test_open_maps_are_the_same_run_mostly_advanced_at_once(size, k):
    plan = open_map(size, size)
    res = _same_run(RunConfig(plan=plan, starts=resolve_starts(plan, k, {}), map_name="o", max_ticks=50_000))
    assert res.report["complete"]
    assert res.fast_forward_ticks > 0.4 * res.report["ticks"], (res.fast_forward_ticks, res.report["ticks"])


@pytest.mark.parametrize("name", ["paper", "cave", "pillars"])
def test_builtin_maps_are_the_same_run(name):
    plan = load(name)
    _same_run(RunConfig(plan=plan, starts=resolve_starts(plan, 3, {}), map_name=name))


@pytest.mark.parametrize("seed", [2, 4, 7])
def test_random_maps_with_kills_and_adds_are_the_same_run(seed):
    plan = random_map(seed)
    k = 2 + seed % 3
    _same_run(RunConfig(plan=plan, starts=resolve_starts(plan, k, {}), map_name="r",
                        kills=[Kill("1", 30 + seed)], adds=[Add(str(k + 1), 60 + seed)]))


def test_a_run_that_stops_at_max_ticks_is_the_same_run():
    plan = open_map(60, 60)
    res = _same_run(RunConfig(plan=plan, starts=resolve_starts(plan, 4, {}), map_name="o", max_ticks=301))
    assert res.report["ticks"] == 301 and not res.report["complete"]


def test_hooks_see_every_tick_unless_they_skip():
    plan = open_map(40, 40)
    starts = resolve_starts(plan, 4, {})
    seen = []
    res = run(RunConfig(plan=plan, starts=starts, map_name="o"), on_tick=lambda t, *_: seen.append(t))
    assert seen == list(range(1, res.report["ticks"] + 1)) and res.fast_forward_ticks == 0

    skipping = []

    def hook(t, core, grid, planners):
        skipping.append(t)

    hook.skips_ticks = True
    res2 = run(RunConfig(plan=plan, starts=starts, map_name="o"), on_tick=hook)
    assert res2.fast_forward_ticks > 0 and len(skipping) < len(seen)
    assert skipping[-1] == res2.report["ticks"] == res.report["ticks"]
    gaps = [b - a for a, b in zip([0, *skipping], skipping, strict=False)]
    assert max(gaps) <= FF_MAX
