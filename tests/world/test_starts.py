"""Starts: marks, spreading along the boundary, overrides, headings, added robots, --start parsing."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from misc_world.floorplan import MapError, load, parse_ascii
from misc_world.floorplan.groundtruth import coverable
from misc_world.floorplan.mapgen import open_map
from misc_world.floorplan.plan import FloorPlan
from misc_world.floorplan.starts import (
    boundary_loop,
    parse_start,
    pick_add_cell,
    resolve_starts,
    start_heading,
)


def test_marks_are_used():
    plan = parse_ascii("1...\n....\n...2")
    assert resolve_starts(plan, 2) == {"1": (0, 0), "2": (2, 3)}
    assert resolve_starts(plan, 1) == {"1": (0, 0)}
    assert resolve_starts(plan, 0) == {}


def test_spread_to_corners_first_then_along_the_boundary():
    plan = open_map(8, 12)
    corners = {(0, 0), (0, 11), (7, 0), (7, 11)}
    assert set(resolve_starts(plan, 3).values()) <= corners
    assert set(resolve_starts(plan, 4).values()) == corners
    starts = resolve_starts(plan, 8)
    cells = list(starts.values())
    assert len(set(cells)) == 8
    assert all(r in (0, 7) or c in (0, 11) for r, c in cells)
    assert min(abs(a[0] - b[0]) + abs(a[1] - b[1]) for i, a in enumerate(cells) for b in cells[i + 1:]) >= 3
    assert list(starts) == [str(i) for i in range(1, 9)]


def test_more_robots_than_marks_keeps_marks_and_spreads_the_rest():
    plan = parse_ascii("........\n........\n...1....\n........")
    starts = resolve_starts(plan, 3)
    assert starts["1"] == (2, 3)
    assert len(set(starts.values())) == 3
    assert all(plan.is_free(c) for c in starts.values())


def test_overrides_win_and_are_checked():
    plan = parse_ascii("1..\n.#.\n..2")
    assert resolve_starts(plan, 2, {"1": (0, 2)}) == {"1": (0, 2), "2": (2, 2)}
    with pytest.raises(MapError, match="blocked"):
        resolve_starts(plan, 2, {"1": (1, 1)})
    with pytest.raises(MapError, match="outside"):
        resolve_starts(plan, 2, {"1": (3, 0)})
    with pytest.raises(MapError, match="both start"):
        resolve_starts(plan, 2, {"1": (2, 2)})
    with pytest.raises(MapError, match="only 2 robots"):
        resolve_starts(plan, 2, {"3": (0, 1)})


def test_starts_in_the_largest_region_and_too_many_robots():
    plan = parse_ascii("..#....\n..#....")
    assert all(c[1] >= 3 for c in resolve_starts(plan, 3).values())
    assert len(resolve_starts(plan, 8)) == 8  # fills the boundary, then the rest of the region
    with pytest.raises(MapError, match="do not fit"):
        resolve_starts(plan, 9)


def test_paper_starts_and_deterministic():
    plan = load("paper")
    assert resolve_starts(plan, 3) == plan.starts
    assert resolve_starts(plan, 6) == resolve_starts(plan, 6)
    cover = coverable(plan, resolve_starts(plan, 6))
    assert all(cover[c] for c in resolve_starts(plan, 6).values())


def test_boundary_loop_walks_the_outer_wall():
    plan = open_map(3, 4)
    region = ~plan.blocked
    loop = boundary_loop(plan, region)
    assert loop[0] == (0, 0) and loop[1] == (1, 0)  # down the left wall, wall on the right
    assert set(loop) == {(r, c) for r in range(3) for c in range(4) if r in (0, 2) or c in (0, 3)}
    single = FloorPlan("one", np.array([[False]]), 1.0)
    assert boundary_loop(single, ~single.blocked) == [(0, 0)]


def test_start_heading_keeps_the_wall_on_the_right():
    plan = open_map(5, 6)
    assert start_heading(plan, (4, 0)) == 1  # bottom-left: face E, the edge is on the right (S)
    assert start_heading(plan, (0, 5)) == 3  # top-right: face W, N on the right
    assert start_heading(plan, (0, 0)) == 2
    assert start_heading(plan, (4, 5)) == 0
    assert start_heading(plan, (2, 0)) == 2  # on the west wall: face S
    assert start_heading(plan, (2, 2)) == 0  # no wall nearby: any free front, the lowest
    corridor = parse_ascii("#####\n.....\n#####")
    h = start_heading(corridor, (1, 2))
    assert h in (1, 3)
    boxed = parse_ascii("###\n#.#\n###")
    assert start_heading(boxed, (1, 1)) == 0


def test_start_heading_honours_thin_walls():
    plan = FloorPlan("t", np.zeros((3, 3), bool), 20.0, edge_blocked=frozenset({((1, 1), (1, 2))}))
    assert start_heading(plan, (1, 1)) == 0  # thin wall on the E side: face N


def test_pick_add_cell_far_from_robots_on_the_boundary():
    plan = open_map(10, 10)
    cell = pick_add_cell(plan, [(0, 0)])
    assert cell == (9, 9)
    cell = pick_add_cell(plan, [(0, 0), (9, 9)])
    assert cell in {(0, 9), (9, 0)}
    assert pick_add_cell(plan, []) == (0, 0)
    covered = np.zeros((10, 10), bool)
    covered[5:, :] = True
    cell = pick_add_cell(plan, [(0, 0)], covered)
    assert not covered[cell] and cell[0] < 5
    assert pick_add_cell(plan, [(0, 0)]) == pick_add_cell(plan, [(0, 0)])


def test_pick_add_cell_stays_in_the_robots_region():
    plan = parse_ascii("...#......\n...#......")
    assert pick_add_cell(plan, [(0, 0)])[1] < 3
    tiny = parse_ascii("1#")
    with pytest.raises(MapError):
        pick_add_cell(tiny, [(0, 0)])


@pytest.mark.parametrize(("text", "expected"), [("1=34,0", ("1", (34, 0))), (" 12 = 3 , 4 ", ("12", (3, 4)))])
def test_parse_start(text, expected):
    assert parse_start(text) == expected


@pytest.mark.parametrize("text", ["1=3", "a=1,2", "0=1,2", "1=-1,2", "1:2,3", "", "1=2,3,4"])
def test_parse_start_rejects(text):
    with pytest.raises(argparse.ArgumentTypeError):
        parse_start(text)


def test_pick_add_cell_in_two_rooms_takes_the_one_with_work_and_no_robot_whatever_the_order():
    # robot 1 at work in the left room, robot 2's body (killed) in the right one, no door between: before,
    # the room was that of whichever occupied cell came first, so the physics world (robots join in any
    # order) put the added robot in the left room and the grid engine in the right (the run incomplete)
    plan = parse_ascii("....#....\n....#....\n....#....")
    covered = np.zeros((3, 9), bool)
    covered[:, :3] = True  # robot 1 has done most of its room
    covered[0, 8] = True
    # without liveness or coverage: the work per body decides, ties to the first room, in either order
    assert pick_add_cell(plan, [(0, 0), (0, 8)]) == pick_add_cell(plan, [(0, 8), (0, 0)])
    assert pick_add_cell(plan, [(0, 0), (0, 8)])[1] < 4
    assert pick_add_cell(plan, [(0, 0), (0, 8), (1, 8)])[1] < 4  # two bodies on the right: less work each
    for occupied in ([(0, 0), (0, 8)], [(0, 8), (0, 0)]):
        cell = pick_add_cell(plan, occupied, covered, live=[(0, 0)])
        assert cell[1] > 4 and cell not in occupied and not covered[cell], (occupied, cell)


def test_too_many_robots_says_how_many_fit():
    # QA, session 11: a one-cell map run with misc-sim's default of 3 robots said only that they do not
    # fit; now it says how many do and the option that asks for them
    with pytest.raises(MapError, match=r"3 robots do not fit on the map's largest free region \(1 free cell\): "
                                       r"use --robots 1"):
        resolve_starts(parse_ascii("."), 3)
    plan = parse_ascii("..#....\n..#....")  # 8 cells in the largest region, robot 1 marked in the other
    with pytest.raises(MapError, match=r"\(8 free cells, and 1 start given elsewhere\): use --robots 9"):
        resolve_starts(plan, 10, {"1": (0, 0)})
    assert len(resolve_starts(plan, 9, {"1": (0, 0)})) == 9
    with pytest.raises(MapError, match=r"use --robots 9, or --start ID=ROW,COL for robots in the other regions \(3 cells left\)$"):
        resolve_starts(plan, 10, {"1": (0, 0)})
    with pytest.raises(MapError, match=r"use --robots 1$"):  # no other region: no --start hint
        resolve_starts(parse_ascii("."), 2)


def test_more_robots_than_free_cells_are_refused_before_their_ids_are_made():
    # QA round 7: a geometric plan's start id of 40 digits is the robot count misc-world show takes from
    # the marks; resolve_starts made that many ids first and hung (and grew without bound)
    plan = parse_ascii("..#....\n..#....")
    k = 10 ** 40
    with pytest.raises(MapError, match=rf"{k} robots do not fit on the map's largest free region \(8 free cells\): "
                                       r"use --robots 8"):
        resolve_starts(plan, k)
    with pytest.raises(MapError, match=r"\(8 free cells, and 1 start given elsewhere\): use --robots 9"):
        resolve_starts(plan, k, {"1": (0, 0)})
    # a start for a robot beyond the free cells but within k is no "only k robots" error
    with pytest.raises(MapError, match="do not fit"):
        resolve_starts(plan, k, {str(k): (0, 0)})
    with pytest.raises(MapError, match="only 3 robots"):
        resolve_starts(plan, 3, {"4": (0, 0)})
