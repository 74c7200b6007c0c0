"""Ground truth: neighbours, coverable cells, reachability around failed robots, a 1000 x 1000 map
(its speed: ``misc-bench micro --only groundtruth``)."""

from __future__ import annotations

from collections import deque

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from misc_world.floorplan import load, parse_ascii
from misc_world.floorplan.groundtruth import components, coverable, largest_region, neighbours, reachable
from misc_world.floorplan.mapgen import open_map
from misc_world.floorplan.plan import FloorPlan


def bfs(plan: FloorPlan, sources, extra=frozenset()) -> np.ndarray:
    out = np.zeros(plan.blocked.shape, dtype=bool)
    queue = deque(s for s in sources if plan.is_free(s) and s not in extra)
    for s in queue:
        out[s] = True
    while queue:
        cell = queue.popleft()
        for n in neighbours(plan, cell):
            if not out[n] and n not in extra:
                out[n] = True
                queue.append(n)
    return out


def test_neighbours_order_and_walls():
    plan = parse_ascii("...\n.#.\n...")
    assert neighbours(plan, (0, 1)) == [(0, 2), (0, 0)]
    assert neighbours(plan, (1, 0)) == [(0, 0), (2, 0)]
    assert neighbours(plan, (0, 0)) == [(0, 1), (1, 0)]


def test_coverable_is_the_component_of_the_starts():
    plan = parse_ascii("1.#..\n..#.2\n###..\n.....")
    assert coverable(plan, {"1": (0, 0)}).sum() == 4
    assert coverable(plan, [(1, 4)]).sum() == 11
    assert coverable(plan, [(0, 0), (1, 4)]).sum() == 15
    assert coverable(plan, []).sum() == 0


def test_edge_blocked_thin_wall_blocks_a_move_between_free_cells():
    blocked = np.zeros((1, 2), dtype=bool)
    plan = FloorPlan("thin", blocked, 20.0, edge_blocked=frozenset({((0, 0), (0, 1))}))
    assert neighbours(plan, (0, 0)) == []
    assert coverable(plan, [(0, 0)]).tolist() == [[True, False]]
    plan2 = FloorPlan("thin", np.zeros((2, 2), bool), 20.0, edge_blocked=frozenset({((0, 0), (0, 1))}))
    assert coverable(plan2, [(0, 0)]).all()  # around the wall through the other row
    vertical = FloorPlan("v", np.zeros((2, 1), bool), 20.0, edge_blocked=frozenset({((0, 0), (1, 0))}))
    assert coverable(vertical, [(1, 0)]).tolist() == [[False], [True]]


def test_geometric_thin_wall_from_file():
    plan = load("tests/maps/thin_wall.json")
    assert (1, 2) not in neighbours(plan, (1, 1))
    assert coverable(plan, plan.starts).sum() == (~plan.blocked).sum()


def test_reachable_avoids_failed_robots_in_a_door():
    plan = load("gates")
    door = (4, 15)  # the 1-cell door between the two upper rooms
    everything = reachable(plan, [(1, 1)])
    cut = reachable(plan, [(1, 29)], extra_blocked={door, (9, 6), (9, 7)})
    assert everything.sum() == (~plan.blocked).sum()
    assert not cut[1, 1] and cut[1, 29] and not cut[door]
    assert reachable(plan, [door], extra_blocked={door}).sum() == 0


def test_components_and_largest_region():
    plan = parse_ascii("..#.\n..#.\n####\n.#..")
    labels, n = components(plan)
    assert n == 4
    assert labels[0, 0] == 0 and labels[0, 3] == 1 and labels[3, 0] == 2 and labels[3, 2] == 3
    assert largest_region(plan).sum() == 4 and largest_region(plan)[0, 0]


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 12), st.integers(2, 12), st.integers(0, 2**32 - 1), st.floats(0.0, 0.6))
def test_matches_plain_bfs(rows, cols, seed, density):
    rng = np.random.default_rng(seed)
    blocked = rng.random((rows, cols)) < density
    edges = set()
    for _ in range(int(rng.integers(0, 6))):
        r, c = int(rng.integers(rows)), int(rng.integers(cols))
        n = (r, c + 1) if rng.random() < 0.5 else (r + 1, c)
        if n[0] < rows and n[1] < cols:
            edges.add(((r, c), n))
    plan = FloorPlan("h", blocked, 1.0, edge_blocked=frozenset(edges))
    src = [(int(rng.integers(rows)), int(rng.integers(cols)))]
    extra = {(int(rng.integers(rows)), int(rng.integers(cols)))}
    assert (reachable(plan, src, extra) == bfs(plan, src, extra)).all()
    assert (coverable(plan, src) == bfs(plan, src)).all()


def test_1000_by_1000_open_map():
    """The size the system takes (codec.MAX_GRID_CELLS); the time is ``misc-bench micro --only groundtruth``."""
    plan = open_map(1000, 1000)
    cover = coverable(plan, [(0, 0)])
    walled = reachable(plan, [(0, 0)], extra_blocked={(5, 5)})
    assert cover.sum() == 1_000_000 and walled.sum() == 999_999
