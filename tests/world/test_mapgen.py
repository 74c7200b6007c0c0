"""Random maps: deterministic, valid (one connected region), every kind (their speed: ``misc-bench micro``)."""

from __future__ import annotations

import numpy as np
import pytest

from misc_world.floorplan.groundtruth import components, coverable
from misc_world.floorplan.mapgen import EXTRA_KINDS, KINDS, open_map, random_map
from misc_world.floorplan.starts import resolve_starts


def test_two_hundred_seeds_are_valid():
    """(How long the 200 take is a benchmark figure: ``misc-bench micro --only mapgen``.)"""
    kinds = set()
    for seed in range(200):
        plan = random_map(seed)
        kinds.add(plan.name.split("-")[1])
        _, n = components(plan)
        assert n == 1, plan.name
        assert plan.starts == {}
        assert 10 <= plan.rows <= 40 and 10 <= plan.cols <= 40
        starts = resolve_starts(plan, 3)
        assert coverable(plan, starts).sum() == (~plan.blocked).sum()
    assert kinds == set(KINDS)


@pytest.mark.parametrize("kind", KINDS + EXTRA_KINDS)
def test_each_kind_with_given_size(kind):
    for seed in range(10):
        plan = random_map(seed, kind, rows=15, cols=25)
        assert plan.blocked.shape == (15, 25)
        assert components(plan)[1] == 1
        assert (~plan.blocked).sum() >= 15 * 25 // 6


def test_deterministic():
    a, b = random_map(42, "rooms"), random_map(42, "rooms")
    assert np.array_equal(a.blocked, b.blocked) and a.name == b.name
    assert not np.array_equal(random_map(1, "cave", 20, 20).blocked, random_map(2, "cave", 20, 20).blocked)


def test_rooms_have_doors_of_one_to_three_cells():
    widths = set()
    for seed in range(30):
        plan = random_map(seed, "rooms", 20, 20)
        for line in list(plan.blocked) + list(plan.blocked.T):
            if line.sum() >= len(line) - 3 and line.any():  # a wall line with its door
                free = np.flatnonzero(~line)
                if free.size and free.size <= 3 and free[-1] - free[0] == free.size - 1:
                    widths.add(int(free.size))
    assert widths == {1, 2, 3}


def test_bad_arguments():
    with pytest.raises(ValueError):
        random_map(0, "lava")
    with pytest.raises(ValueError):
        random_map(0, "rooms", rows=3, cols=20)


def test_open_map():
    plan = open_map(4, 7)
    assert plan.blocked.shape == (4, 7) and not plan.blocked.any() and plan.cell_size == 20.0


@pytest.mark.parametrize("kind", EXTRA_KINDS)
def test_extra_kinds_at_bench_size(kind):
    for seed in range(3):
        plan = random_map(seed, kind, 60, 90)
        assert components(plan)[1] == 1
        assert (~plan.blocked).sum() >= 60 * 90 // 3
