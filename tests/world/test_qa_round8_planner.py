"""QA round 8 (session 13): planner defects a new user's own plans found (in-process runs, both engines)."""

from __future__ import annotations

from conftest import MAPS

from misc_world.engines.physics import PhysicsWorld
from misc_world.floorplan import load
from misc_world.floorplan.starts import resolve_starts
from misc_world.launch.inprocess import RunConfig, run


def test_a_robot_beside_two_cells_to_take_back_takes_both():
    # robots of 31.7 on a plan of thin walls off the cell grid: robot 5 starts beside [6, 13] and feels the
    # thin wall in its own cell, so [6, 13] is marked OBSTACLE; robot 2 reaches [5, 13] at tick 10, where
    # both [4, 13] (marked the same way) and [6, 13] are open from its cell.  Before, it took [4, 13] back and
    # forgot [6, 13]: nobody came again and the run ended one cell short (both engines)
    plan = load(str(MAPS / "two_reopen.json"), robot_diameter=31.7)
    starts = resolve_starts(plan, 5, {})
    grid = run(RunConfig(plan=plan, starts=starts, map_name=plan.name, max_ticks=5000)).report
    phys = run(RunConfig(plan=plan, starts=starts, map_name=plan.name, max_ticks=5000, engine="physics"),
               engine=PhysicsWorld(plan)).report
    for rep in (grid, phys):
        assert rep["complete"] and rep["covered_cells"] == rep["coverable_cells"] == 70, rep["uncovered"]
    assert [r["path"] for r in phys["robots"].values()] == [r["path"] for r in grid["robots"].values()]
