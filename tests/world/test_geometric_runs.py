"""Geometric plans: the pymunk world and the grid engine are one model of one robot.

On the paper's plan with 1 to 4 robots, and on 60 seeded random geometric plans (walls off the cell
grid, thin walls with doors, diagonal walls, discs, rotated boxes, random convex and non-convex
polygons, shelves with aisles 1.0 to 1.5 robot diameters wide) with random kills and additions, the
planner over the physics world takes exactly the grid engine's paths, bumps and statuses, the reports
are equal but for timing, and every run covers every coverable cell."""

from __future__ import annotations

import random

import pytest

from misc_world.core.spec import Add, Kill
from misc_world.engines.physics import PhysicsWorld
from misc_world.floorplan import load
from misc_world.floorplan.mapgen import random_geometric
from misc_world.floorplan.starts import resolve_starts
from misc_world.launch.inprocess import RunConfig, run

TIMING = {"engine", "wall_time_s"}



def scenario(seed: int) -> RunConfig:
    rng = random.Random(1000 + seed)
    plan = random_geometric(seed)
    k = rng.randint(1, 4)
    starts = resolve_starts(plan, k, {})
    kills = [Kill(r, rng.randint(1, 150)) for r in rng.sample(sorted(starts), rng.randint(0, k - 1))]
    adds = [Add(str(k + 1), rng.randint(1, 120))] if rng.random() < 0.4 else []
    return RunConfig(plan=plan, starts=starts, map_name=plan.name, kills=kills, adds=adds,
                     max_ticks=40 * plan.rows * plan.cols)


def assert_same_run(cfg: RunConfig) -> dict:
    grid = run(cfg).report
    cfg.engine = "physics"
    phys = run(cfg, engine=PhysicsWorld(cfg.plan)).report
    where = f"{cfg.map_name} K={len(cfg.starts)} kills={cfg.kills} adds={cfg.adds}"
    assert grid["complete"] and phys["complete"], (where, grid["uncovered"][:5], phys["uncovered"][:5])
    for rid, g in grid["robots"].items():
        p = phys["robots"][rid]
        assert (p["path"], p["status"], p["bumps"]) == (g["path"], g["status"], g["bumps"]), (where, rid)
    assert {k: v for k, v in phys.items() if k not in TIMING} == {k: v for k, v in grid.items() if k not in TIMING}
    return grid


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_paper_plan_physics_run_equals_grid_run(k):
    plan = load("paper")
    starts = resolve_starts(plan, k, {})
    report = assert_same_run(RunConfig(plan=plan, starts=starts, map_name="paper", max_ticks=20000))
    assert report["coverable_cells"] == 1119


@pytest.mark.parametrize("seed", range(60))
def test_random_geometric_plan_physics_run_equals_grid_run(seed):
    assert_same_run(scenario(seed))


def test_the_random_plans_have_the_hard_cases():
    """The generator really produces what the identical-runs test claims to cover."""
    from misc_world.engines.physics import _is_convex

    plans = [random_geometric(s) for s in range(60)]
    assert sum(1 for p in plans if p.edge_blocked) >= 10  # thin walls and stubs between free cells
    assert any(not _is_convex(tuple(poly)) for p in plans for poly in p.geometry.polygons)
    assert any(len(poly) == 24 for p in plans for poly in p.geometry.polygons)  # discs
    bumps = sum(len(p.bump_travel) - sum(bin(int(b)).count("1") for b in p.felt[~p.blocked].tolist()) for p in plans)
    assert bumps > 1000  # blocked moves a robot at rest does not feel: found by a bump


# Plans (seed, robots) where a bump marked a free cell OBSTACLE after its other free sides had been
# covered without trying it (a bump proves the move blocked, not always the cell: geometry in the
# corridor between the two cells); nobody came back, and the run ended one cell short.
BUMP_HOLES = [(72, 1), (77, 3), (201, 2), (208, 3), (219, 1)]


@pytest.mark.parametrize(("seed", "k"), BUMP_HOLES)
def test_a_free_cell_found_blocked_by_a_bump_is_tried_from_its_other_sides(seed, k):
    plan = random_geometric(seed)
    cfg = RunConfig(plan=plan, starts=resolve_starts(plan, k, {}), map_name=plan.name,
                    max_ticks=40 * plan.rows * plan.cols)
    report = assert_same_run(cfg)  # complete on both engines, the same paths
    assert report["covered_cells"] == report["coverable_cells"]


def test_a_bumped_cell_across_a_thin_wall_does_not_cut_the_map_in_two():
    # random geometric plan 76, robots 1 and 2 killed early: robot 3 bumped into a covered cell across a
    # thin wall (the only way to 11 cells beyond it), took the cell for blocked in its searches and ended
    # 11 cells short (found by the stress run of seeds 0-400, K = 1, 2, 3, 5 with kills)
    plan = random_geometric(76)
    cfg = RunConfig(plan=plan, starts=resolve_starts(plan, 3, {}), map_name=plan.name,
                    kills=[Kill("1", 31), Kill("2", 14)], max_ticks=40 * plan.rows * plan.cols)
    report = assert_same_run(cfg)
    assert report["covered_cells"] == report["coverable_cells"]


def test_a_suspect_out_of_reach_when_found_is_tried_before_the_robot_ends():
    # a hand-made plan (QA, session 11): a disc, a rotated box, a U-shaped obstacle and a diagonal wall
    # whose round end stands between cell (10, 0) and its neighbours above and to the right.  Robot 1,
    # going down the left edge, bumped into (10, 0) from (9, 0) (the wall's end: the move is blocked, not
    # the cell) while (11, 0) below, robot 2's start, was covered and had never tried it: a suspect.  Two
    # ticks later a bump into (9, 1) left no known way to (11, 0), the suspect was dropped as out of reach
    # for good, and the run ended complete but for (10, 0) on both engines.
    import json
    import math

    from misc_world.floorplan import parse_json_text

    def disc(cx, cy, r, n=24):
        return [[cx + r * math.cos(2 * math.pi * i / n), cy + r * math.sin(2 * math.pi * i / n)] for i in range(n)]

    c, s = math.cos(0.6), math.sin(0.6)
    box = [[230 + c * x - s * y, 150 + s * x + c * y] for x, y in ((-30, -12.5), (30, -12.5), (30, 12.5), (-30, 12.5))]
    u = [[150, 190], [200, 190], [200, 240], [185, 240], [185, 205], [165, 205], [165, 240], [150, 240]]
    text = json.dumps({"size": [330, 250], "obstacles": [disc(90, 90, 35), box, u],
                       "walls": [{"from": [20, 200], "to": [120, 130], "thickness": 4}], "starts": {"1": [10, 10]}})
    plan = parse_json_text(text, "round.json")
    assert plan.is_free((10, 0)) and plan.can_move((10, 0), (11, 0)) and not plan.can_move((9, 0), (10, 0))
    cfg = RunConfig(plan=plan, starts=resolve_starts(plan, 3, {}), map_name=plan.name, max_ticks=20000)
    report = assert_same_run(cfg)
    assert report["covered_cells"] == report["coverable_cells"] == 155


def test_a_suspect_whose_side_another_robot_stood_on_is_tried_if_that_robot_left_before_seeing_it():
    # a hand-made plan (QA, session 11, one of 3,400 random plans of walls and discs; not mapgen's):
    # robot 2 bumped into (5, 11) from (6, 11) (the move is blocked, the cell free) while robot 3 stood on
    # (5, 11)'s covered side (5, 12); robot 2 dropped the suspect, taking robot 3 to try it there, but
    # robot 3 had planned its tick on the map before the mark and left: nobody tried (5, 11) again and
    # the runs with 3 and 4 robots ended one cell short on both engines.
    from misc_world.floorplan import parse_json_text

    walls = [{"from": [319.4, 85.8], "to": [321.9, 143.4], "thickness": 4},
             {"from": [221.1, 113.5], "to": [107.5, 126.2], "thickness": 0},
             {"from": [28.3, 59.2], "to": [-49.7, 113.0], "thickness": 7}]
    obstacles = [[[302.8, 117.0], [302.5, 124.2], [299.4, 130.8], [294.0, 135.6], [287.2, 138.0], [279.9, 137.7],
                  [273.4, 134.6], [268.5, 129.2], [266.1, 122.4], [266.5, 115.1], [269.6, 108.6], [274.9, 103.7],
                  [281.8, 101.3], [289.0, 101.7], [295.5, 104.8], [300.4, 110.2]],
                 [[17.6, 141.3], [16.8, 104.7], [51.4, 92.7], [73.5, 121.9], [52.6, 151.9]],
                 [[218.2, 103.8], [201.4, 102.7], [191.8, 88.8], [196.6, 72.7], [212.2, 66.4], [226.9, 74.7],
                  [229.6, 91.3]]]
    import json

    plan = parse_json_text(json.dumps({"size": [330, 160], "walls": walls, "obstacles": obstacles}), "s730.json")
    assert plan.is_free((5, 11)) and not plan.can_move((6, 11), (5, 11))
    cfg = RunConfig(plan=plan, starts=resolve_starts(plan, 3, {}), map_name=plan.name, max_ticks=20000)
    report = assert_same_run(cfg)
    assert report["covered_cells"] == report["coverable_cells"] == 94
