"""QA session 14, two planner defects found on random geometric plans (in-process grid engine): work
behind a robot the planner avoids for a while is work left (the robot waits, it does not end), and an
OBSTACLE mark a robot does not take back because another robot is driving into that cell is tried again
before it ends."""

from __future__ import annotations

from conftest import MAPS

from misc_world.core.spec import Kill
from misc_world.floorplan import load
from misc_world.floorplan.starts import resolve_starts
from misc_world.launch.inprocess import RunConfig, run

PLAN = str(MAPS / "qa14_corridor_wait.json")


def _run(kills):
    plan = load(PLAN, robot_diameter=14)
    return run(RunConfig(plan=plan, starts=resolve_starts(plan, 4, {}), map_name=PLAN, kills=kills)).report


def test_a_robot_that_avoids_the_robot_in_the_only_corridor_waits_rather_than_ends():
    # robot 3 waits in the corridor (5, 5) into the lower left room, leaving its planned cells to robot 2's
    # trip through that corridor; robot 2, avoiding robot 3's cell, found no work reachable and ended
    # 'done' at tick 49 (robot 1 the same at tick 67).  When robot 3 was killed at tick 71, 13 cells were
    # left uncovered with two robots that had not failed, and no line said why.  Now robot 2 waits and
    # covers them after robot 3's death
    rep = _run([Kill("4", 2), Kill("1", 67), Kill("3", 71)])
    assert rep["complete"], rep["uncovered"]
    assert rep["robots"]["2"]["status"] == "done"


def test_without_the_kills_nobody_ends_before_the_corridor_room_is_done():
    rep = _run([Kill("4", 2)])
    assert rep["complete"]
    ends = {e["robot"]: e["tick"] for e in rep["events"] if e["event"] == "done"}
    assert min(ends.values()) >= rep["makespan_ticks"] - 1, (ends, rep["makespan_ticks"])


def test_a_bump_into_a_cell_marked_obstacle_already_makes_its_other_covered_sides_suspects():
    # cell [7, 6] is entered only from [6, 6] (thin walls and a wall's end close it from below and from the
    # left).  Robot 2 bumped into it from below (no proof: OBSTACLE, no covered side yet); robot 3 bumped from
    # the left, put that side as a suspect, tried it (bumped again) and dropped it; robot 1 covered [6, 6]
    # meanwhile without taking the cell back (robot 3 was driving into it).  A bump into a cell marked
    # OBSTACLE already made no suspect of its covered sides: the run ended one cell short, nobody killed
    # after tick 26
    plan = load(str(MAPS / "qa14_bumped_twice.json"), robot_diameter=18)
    rep = run(RunConfig(plan=plan, starts=resolve_starts(plan, 4, {}), map_name="qa14_bumped_twice",
                        kills=[Kill("2", 26)])).report
    assert rep["complete"], rep["uncovered"]
    assert rep["covered_cells"] == rep["coverable_cells"] == 58
