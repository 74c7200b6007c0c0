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
