"""Whole runs on the pymunk world against the exact grid engine: on seeded random ASCII maps with
random kills and additions, the planner over the physics world takes exactly the grid engine's
paths, and coverage completes."""

from __future__ import annotations

import random

import pytest

from misc_world.core.spec import Add, Kill
from misc_world.engines.physics import PhysicsWorld
from misc_world.floorplan.mapgen import random_map
from misc_world.floorplan.starts import resolve_starts
from misc_world.launch.inprocess import RunConfig, run


def scenario(seed: int) -> RunConfig:
    rng = random.Random(seed)
    plan = random_map(seed)
    k = rng.randint(1, 5)
    starts = resolve_starts(plan, k, {})
    kills = [Kill(r, rng.randint(1, 200)) for r in rng.sample(sorted(starts), rng.randint(0, k - 1))]
    adds = [Add(str(k + 1), rng.randint(1, 150))] if rng.random() < 0.4 else []
    return RunConfig(plan=plan, starts=starts, map_name=plan.name, kills=kills, adds=adds, max_ticks=20000)


@pytest.mark.parametrize("seed", range(24))
def test_physics_run_equals_grid_run_with_faults(seed):
    cfg = scenario(seed)
    grid = run(cfg).report
    cfg.engine = "physics"
    phys = run(cfg, engine=PhysicsWorld(cfg.plan)).report
    assert phys["complete"], (cfg.map_name, phys["uncovered"][:5])
    for rid, g in grid["robots"].items():
        p = phys["robots"][rid]
        assert (p["path"], p["status"], p["bumps"]) == (g["path"], g["status"], g["bumps"]), (cfg.map_name, rid)
