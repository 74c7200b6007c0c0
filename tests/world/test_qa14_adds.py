"""QA session 14: a scheduled --add into a region no robot of the run can reach (its own cell given) is
work the run waits for; in-process grid engine and the world core."""

from __future__ import annotations

from conftest import MAPS

from misc_world.core.spec import Add
from misc_world.floorplan import load
from misc_world.floorplan.starts import resolve_starts
from misc_world.launch.inprocess import RunConfig, run

ISLANDS = str(MAPS / "qa14_islands.txt")  # four 2 x 2 rooms no door joins; robot 1 in the top-left one


def _run(adds, robots: int = 1) -> dict:
    plan = load(ISLANDS)
    return run(RunConfig(plan=plan, starts=resolve_starts(plan, robots, {}), map_name=ISLANDS,
                         adds=adds)).report


def test_an_add_into_a_closed_room_after_the_others_are_done_is_waited_for():
    # before: robot 1 covered its room by tick 5 and the run ended 'complete' with coverable 4, robot 2
    # 'never joined' (its tick 40 not reached), though the note before the run had counted its room
    rep = _run([Add("2", 40, (4, 4))])
    assert rep["complete"] and rep["coverable_cells"] == 8 and rep["covered_cells"] == 8, rep["uncovered"]
    assert rep["robots"]["2"]["status"] == "done"
    assert not [e for e in rep["events"] if e["event"] == "add-never-joined"]
    assert rep["makespan_ticks"] > 40  # robot 2 covered its room after tick 40


def test_an_add_into_a_closed_room_after_coverage_completed_takes_the_makespan_back():
    # robot 1's room was covered (the makespan set) before robot 3 joins in another room: the makespan
    # is when the last room was covered, not when the first was
    rep = _run([Add("3", 12, (0, 4))])
    assert rep["complete"] and rep["coverable_cells"] == 8
    assert rep["makespan_ticks"] >= 12


def test_an_add_into_a_room_already_reached_does_not_hold_the_run():
    # an add whose cell robot 1 can reach (or has covered) brings no work: the run ends when its work is
    # done, the add named as never joined, as before
    rep = _run([Add("2", 200, (1, 1))])
    assert rep["complete"] and rep["coverable_cells"] == 4 and rep["ticks"] < 200
    assert [e["robot"] for e in rep["events"] if e["event"] == "add-never-joined"] == ["2"]
