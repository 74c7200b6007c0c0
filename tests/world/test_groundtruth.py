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


# ---- QA round 7: the geometric ground truth measures only the primitives near each cell -----------------

def _circle_plan(points: int) -> str:
    import json
    import math

    ring = [[1000 + 600 * math.cos(2 * math.pi * i / points), 1000 + 600 * math.sin(2 * math.pi * i / points)]
            for i in range(points)]
    return json.dumps({"size": [2000, 2000], "obstacles": [ring]})


def test_a_many_point_polygon_is_measured_near_its_cells_only(monkeypatch):
    # before: every primitive against every cell and every move's start, and every pair of the polygon's
    # edges: 2,000 points on a 100 x 100 grid measured 57.7 million point-segment distances, now 3.6
    # million (a 5,000-point circle took 20 s and 850 MB in misc-world show, in every process that loads
    # the plan; now 1.7 s and 162 MB)
    from misc_world.floorplan import geometric

    measured = [0]
    real = geometric.point_segment_distance

    def counting(px, py, ax, ay, bx, by):
        measured[0] += np.broadcast(px, py, ax, ay, bx, by).size
        return real(px, py, ax, ay, bx, by)

    monkeypatch.setattr(geometric, "point_segment_distance", counting)
    plan = geometric.parse_json_text(_circle_plan(2000), "c.json", 20.0)
    assert plan.blocked.sum() > 0 and not plan.blocked.all()
    assert measured[0] < 10_000_000, measured[0]


def test_the_near_primitives_and_the_self_contact_test_equal_the_measure_of_all_of_them():
    # the prefilters (boxes) leave out only what the full measure leaves out, in the same order
    from misc_world.floorplan import geometric
    from misc_world.floorplan.mapgen import random_geometric

    for seed in range(6):
        plan = random_geometric(seed)
        g = plan.geometry
        s = plan.cell_size
        prims = geometric._primitives(g, plan.rows, plan.cols, s)
        rr, cc = np.mgrid[0:plan.rows, 0:plan.cols]
        ox, oy = ((cc.ravel() + 0.5) * s), ((rr.ravel() + 0.5) * s)
        within = 0.45 * s
        near = geometric._Near(prims, ox, oy, s, within)
        ax, ay, bx, by, rad = (prims[:, i][None, :] for i in range(5))
        d0 = geometric.point_segment_distance(ox[:, None], oy[:, None], ax, ay, bx, by) - rad
        seg, prim = np.nonzero(d0 - s <= within + 1e-6 * max(s, within, 1.0))
        assert near.seg.tolist() == seg.tolist() and near.prim.tolist() == prim.tolist(), seed
    rng = np.random.default_rng(7)
    for _ in range(40):
        pts = tuple(map(tuple, rng.uniform(0, 100, size=(int(rng.integers(4, 12)), 2)).tolist()))
        idx = list(range(len(pts)))
        a = np.array(pts)
        b = np.roll(a, -1, axis=0)
        want = None
        for k in range(len(pts) - 2):
            for j in range(k + 2, len(pts) if k > 0 else len(pts) - 1):
                d = geometric.segment_segment_distance(*a[k], *b[k], *a[j], *b[j])
                if d <= 1e-9 * float(np.abs(a).max()):
                    want = (idx[k], idx[j])
                    break
            if want:
                break
        assert geometric.polygon_self_contact(pts) == want, pts
