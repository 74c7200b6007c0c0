"""Random geometric floor plans (thin walls, doors, convex and non-convex polygons) covered on both
engines: the grid engine over the rasterised plan and the pymunk world over the true geometry.
Every run must complete: no free cell is lost to a thin wall on a cell border, to a wall the bodies
do not feel at rest, or to a robot taken for a wall."""

from __future__ import annotations

import pytest

from misc_world.engines.physics import PhysicsWorld
from misc_world.floorplan.mapgen import random_geometric
from misc_world.floorplan.starts import resolve_starts
from misc_world.launch.inprocess import RunConfig, run

SEEDS = list(range(16))
# Known physics failure (open): on plan 1 the pymunk bodies pass a narrow gap one way only (the
# world's "shoulder" bump rule aborts a move when fixed geometry touches the sensor shell within 75
# degrees of ahead), so robot 2 ends trapped and robot 1 cannot reach the room behind it.
PHYSICS_XFAIL = {1}


def _cases():
    for seed in SEEDS:
        yield pytest.param(seed, "grid", id=f"{seed}-grid")
        marks = [pytest.mark.xfail(strict=True, reason="one-way gap in the physics world (see PHYSICS_XFAIL)")] \
            if seed in PHYSICS_XFAIL else []
        yield pytest.param(seed, "physics", id=f"{seed}-physics", marks=marks)


@pytest.mark.parametrize(("seed", "engine"), list(_cases()))
def test_random_geometric_plan_is_covered(seed, engine):
    plan = random_geometric(seed)
    k = 1 + seed % 4
    starts = resolve_starts(plan, k, {})
    cfg = RunConfig(plan=plan, starts=starts, map_name=plan.name, engine=engine,
                    max_ticks=40 * plan.rows * plan.cols)
    res = run(cfg, engine=PhysicsWorld(plan) if engine == "physics" else None)
    r = res.report
    assert r["complete"], (f"{plan.name} ({plan.rows}x{plan.cols}, {len(plan.edge_blocked)} thin-wall pairs) "
                           f"K={k} {engine}: {len(r['uncovered'])} uncovered, e.g. {r['uncovered'][:5]}; "
                           f"statuses {[x['status'] for x in r['robots'].values()]}")
    assert all(x["status"] in ("done", "stopped") for x in r["robots"].values())


def test_some_plans_have_thin_walls_and_non_convex_obstacles():
    """The generator really produces the hard cases."""
    plans = [random_geometric(s) for s in SEEDS]
    assert sum(1 for p in plans if p.edge_blocked) >= 4
    from misc_world.engines.physics import _is_convex

    assert any(not _is_convex(tuple(poly)) for p in plans for poly in p.geometry.polygons)
