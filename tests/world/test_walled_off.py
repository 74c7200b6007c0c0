"""Walled off means cut off by failed bodies, not a region that lost its only robot."""

from misc_world.core.spec import Kill
from misc_world.floorplan import load
from misc_world.launch.inprocess import RunConfig, run

TWO_ROOMS = """\
#########
#1..#...#
#...#..2#
#########
"""
DOOR = """\
#########
#1..#...#
#.....#.#
#...#...#
#########
"""


def _run(tmp_path, text, starts, kills):
    m = tmp_path / "m.txt"
    m.write_text(text)
    plan = load(str(m))
    return run(RunConfig(plan=plan, starts=starts, kills=kills)).report


def test_a_room_whose_only_robot_failed_is_uncovered_not_walled_off(tmp_path):
    # before: 'walled off 5  complete: yes' with the right-hand room never covered
    rep = _run(tmp_path, TWO_ROOMS, {"1": (1, 1), "2": (2, 7)}, [Kill("2", 1)])
    assert rep["walled_off_cells"] == 0
    assert not rep["complete"] and len(rep["uncovered"]) > 0
    assert all(c >= 5 for _, c in rep["uncovered"])  # all in the right-hand room


def test_cells_behind_a_body_in_the_door_are_walled_off_and_the_run_complete(tmp_path):
    # robot 2 dies in the one-cell door (2,4) at once: the cells behind it are walled off
    rep = _run(tmp_path, DOOR, {"1": (1, 1), "2": (2, 4)}, [Kill("2", 0)])
    assert rep["walled_off_cells"] > 0 and rep["complete"]

COMB = """\
###############
#.#.#.#.......#
#1....2.......#
#.#.#.#.......#
###############
"""


def test_the_papers_repetition_counts_only_the_cells_left_to_cover(tmp_path):
    # robot 2 dies in the door (2,6) at once: the 21 cells of the right-hand room are walled off and
    # robot 1 covers the comb (dead-end teeth: it repeats moves).  Before: N was the 33 coverable cells,
    # the run's 19 moves fewer than that, and the paper's figure 0% beside 9 repeated moves.
    rep = _run(tmp_path, COMB, {"1": (2, 1), "2": (2, 6)}, [Kill("2", 0)])
    assert rep["complete"] and rep["walled_off_cells"] == 21 and rep["repeated_moves"] > 0
    n = rep["coverable_cells"] - rep["walled_off_cells"]
    assert n == rep["covered_cells"]
    assert rep["paper_repetition_rate"] == round((rep["total_moves"] - n) / n, 6) > 0


def test_a_robot_killed_as_it_arrives_leaves_its_cell_covered_on_the_map():
    # killed in the tick it reached a cell, the robot never wrote it COVERED: before, the cell stayed
    # PLANNED on the shared map for good (an amber cell in the figure of a run that says complete).
    # A survivor that learns where the body stands writes it covered: the body's centre reached it.
    import numpy as np

    from misc_mapstore.protocol.lattice import PLANNED
    from misc_world.core.spec import run_spec

    s = run_spec("tees", 3)
    for t in range(3, 60, 8):
        res = run(RunConfig(plan=s.plan, starts=s.starts, map_name="tees", kills=(Kill("2", t),),
                            max_ticks=None))
        assert res.report["complete"], t
        left = [tuple(map(int, rc)) for rc in np.argwhere(res.grid.array == PLANNED)]
        assert left == [], (t, left, res.report["robots"]["2"]["path"][-2:])
