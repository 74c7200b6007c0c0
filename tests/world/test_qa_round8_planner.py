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


def test_a_robot_killed_with_a_suspect_untried_leaves_it_to_the_survivors():
    # robots of 18, three robots, robot 1 killed at tick 23 (tests/maps/killed_suspect.json, a plan of thin walls
    # off the cell grid): robot 1 had marked [4, 0] OBSTACLE by a bump that proved only the move blocked, and was
    # to try it from its covered side before it ended.  Nobody else knew it: before, the run ended one cell
    # short (both engines).  Its announce now carries its suspects, and the survivors take them over
    from misc_world.core.spec import Kill

    plan = load(str(MAPS / "killed_suspect.json"), robot_diameter=18)
    starts = resolve_starts(plan, 3, {})
    cfg = dict(plan=plan, starts=starts, map_name=plan.name, max_ticks=5000, kills=(Kill("1", 23),))
    grid = run(RunConfig(**cfg)).report
    phys = run(RunConfig(**cfg, engine="physics"), engine=PhysicsWorld(plan)).report
    for rep in (grid, phys):
        assert rep["complete"] and rep["covered_cells"] == rep["coverable_cells"] == 29, rep["uncovered"]
        assert rep["robots"]["1"]["status"] == "failed"
    assert [r["path"] for r in phys["robots"].values()] == [r["path"] for r in grid["robots"].values()]
