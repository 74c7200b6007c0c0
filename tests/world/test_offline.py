"""The offline baseline (map known): regions connected, balanced, covering every coverable cell;
paths valid 4-adjacent walks from the starts; figures as MISC's metrics define them."""

from __future__ import annotations

from collections import deque

import pytest

from misc_world.bench.offline import cover_path, divide, offline_plan, path_ticks
from misc_world.core.metrics import coverable_mask
from misc_world.floorplan import load
from misc_world.floorplan.mapgen import TEAM_KINDS, open_map, random_geometric, random_map
from misc_world.floorplan.starts import resolve_starts


def _connected(plan, cells) -> bool:
    cells = set(cells)
    first = next(iter(cells))
    seen = {first}
    q = deque([first])
    while q:
        r, c = q.popleft()
        for n in ((r - 1, c), (r, c + 1), (r + 1, c), (r, c - 1)):
            if n in cells and n not in seen and plan.can_move((r, c), n):
                seen.add(n)
                q.append(n)
    return seen == cells


def _check(plan, starts) -> None:
    res = offline_plan(plan, starts)
    mask = coverable_mask(plan, list(starts.values()))
    coverable = {(int(r), int(c)) for r, c in zip(*mask.nonzero(), strict=True)}
    regions = res.regions
    assert set(regions) == set(starts)
    union = set()
    for rid, reg in regions.items():
        assert starts[rid] in reg
        assert _connected(plan, reg), rid
        assert not (union & reg)  # disjoint
        union |= reg
    assert union == coverable  # every coverable cell, nothing else
    for rid, path in res.paths.items():
        assert path[0] == starts[rid]
        for a, b in zip(path, path[1:], strict=False):
            assert abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1, (a, b)
            assert not plan.blocked[b] and plan.can_move(a, b)
        assert regions[rid] <= set(path)
    assert res.complete and res.cells == len(coverable)
    assert res.total_moves == sum(len(p) - 1 for p in res.paths.values()) >= res.cells - len(starts)
    assert res.makespan == max(res.ticks.values())


@pytest.mark.parametrize("kind", TEAM_KINDS)
@pytest.mark.parametrize("k", [1, 2, 5, 8])
def test_random_maps_regions_and_paths(kind, k):
    for seed in range(3):
        plan = random_map(seed, kind, 24, 30)
        _check(plan, resolve_starts(plan, k, {}))


@pytest.mark.parametrize("name", ["paper", "gates", "maze", "tees"])
def test_builtins(name):
    plan = load(name)
    _check(plan, resolve_starts(plan, 3, {}))


def test_open_room_is_balanced_and_nearly_free_of_repetition():
    plan = open_map(20, 30)
    starts = resolve_starts(plan, 4, {})
    res = offline_plan(plan, starts)
    sizes = sorted(res.region_sizes.values())
    assert sum(sizes) == 600
    assert sizes[-1] - sizes[0] <= 6  # within 1% of the share
    assert (res.total_moves - 600) / 600 < 0.05


def test_thin_walls_respected():
    for seed in range(4):  # geometric plans: thin walls between free cells (edge_blocked)
        plan = random_geometric(seed)
        _check(plan, resolve_starts(plan, 3, {}))


def test_path_ticks_count_turns():
    # east, east, south (a quarter turn), north (a reversal)
    assert path_ticks([(0, 0), (0, 1), (0, 2), (1, 2), (0, 2)], heading=1) == 4 + 1 + 2
    assert path_ticks([(0, 0)], heading=0) == 0


def test_cover_path_of_a_corridor_walks_it_once():
    plan = open_map(1, 10)
    region = frozenset((0, c) for c in range(10))
    assert cover_path(plan, region, (0, 0), 1) == [(0, c) for c in range(10)]


def test_deterministic_and_bad_input():
    plan = random_map(7, "cave", 30, 30)
    starts = resolve_starts(plan, 4, {})
    assert divide(plan, starts) == divide(plan, starts)
    with pytest.raises(ValueError):
        divide(plan, {"1": starts["1"], "2": starts["1"]})
    blocked = tuple(int(x) for x in next(zip(*plan.blocked.nonzero(), strict=True)))
    with pytest.raises(ValueError):
        divide(plan, {"1": blocked})
