"""A bump whose point of contact lies inside the cell driven to proves that cell blocked (``bump_proofs``).

A bump proves the move blocked, not always the cell: geometry can stand between two free cells.  But the
robot knows where its bumper was pressed and how far it drove; when that point lies inside the body's
disc at the destination, the destination is blocked for sure and need not be tried again from its other
sides (the planner's suspects).  Pure: the ground truth, one planner step, both engines."""

from __future__ import annotations

import pytest

from misc_agent.planner import Planner
from misc_mapstore.protocol.cells import STEPS
from misc_mapstore.protocol.lattice import COVERED, OBSTACLE, PLANNED, UNKNOWN, Grid
from misc_mapstore.protocol.messages import Action, Observation
from misc_world.engines.grid import GridWorld
from misc_world.engines.physics import PhysicsWorld
from misc_world.floorplan.geometric import build_plan
from misc_world.floorplan.mapgen import random_geometric
from misc_world.floorplan.plan import BUMPER_TRAVEL, Geometry

N, E, S, W = 0, 1, 2, 3


def _box(x0, y0, x1, y1):
    return ((x0, y0), (x1, y0), (x1, y1), (x0, y1))


def _plan(*polygons):
    # 5 x 5 cells of 20 (robots of 18), an open floor but for the polygons
    return build_plan(Geometry(100.0, 100.0, (), tuple(polygons)), 20.0)


def test_a_wall_across_the_middle_of_a_cell_is_proven_by_the_bump():
    # a bar across row 1 (y 27..33): cells (1, c) blocked; a robot on row 2 does not feel it at rest
    # (its body ends 14 below the bar) and bumps straight into it: the contact is inside (1, c)
    plan = _plan(_box(0, 27, 100, 33))
    assert plan.blocked[1].all() and not plan.blocked[2].any()
    for c in range(5):
        assert plan.bump_travel[((2, c), N)] > BUMPER_TRAVEL * 20
        assert ((2, c), N) in plan.bump_proofs


def test_geometry_between_two_free_cells_is_never_a_proof():
    # a thin stub between the centres of (2, 1) and (2, 2), short of both bodies' places: the move is
    # blocked both ways, both cells are free
    plan = _plan(_box(39.5, 40, 40.5, 48))
    a, b = (2, 1), (2, 2)
    assert (a, b) in plan.edge_blocked or (b, a) in plan.edge_blocked
    assert not plan.blocked[a] and not plan.blocked[b]
    assert (a, E) not in plan.bump_proofs and (b, W) not in plan.bump_proofs


@pytest.mark.parametrize("seed", range(8))
def test_every_proof_is_a_bump_into_a_blocked_cell(seed):
    # soundness on random geometric plans (walls off the grid, diagonal walls, round and rotated
    # obstacles): a proven cell is blocked in the ground truth, and only bumps prove
    plan = random_geometric(seed)
    assert plan.bump_proofs  # these plans have many
    for (cell, d) in plan.bump_proofs:
        dr, dc = STEPS[d]
        n = (cell[0] + dr, cell[1] + dc)
        assert not plan.in_bounds(n) or plan.blocked[n]
        assert plan.bump_travel[(cell, d)] > BUMPER_TRAVEL * plan.cell_size  # not felt at rest
    bumps = [k for k, t in plan.bump_travel.items() if t > BUMPER_TRAVEL * plan.cell_size]
    assert len(plan.bump_proofs) < len(bumps)  # some bumps prove nothing (a corner, a wall's end)


@pytest.mark.parametrize("engine", [GridWorld, PhysicsWorld])
def test_both_engines_report_the_proof_of_a_bump(engine):
    plan = _plan(_box(0, 27, 100, 33))
    world = engine(plan)
    world.add_robot("1", (2, 2), N)
    st = world.step({"1": Action.FORWARD})["1"]
    assert st.bumped and st.bump_proof and st.cell == (2, 2)
    world.add_robot("2", (4, 0), E)
    st = world.step({"2": Action.FORWARD})["2"]  # a free move: no bump, no proof
    assert st.moved and not st.bumped and not st.bump_proof


def _bumped_planner(proof: bool) -> Planner:
    # robot 1 at (2, 2) heading north bumped into (1, 2); (1, 1) beside the bumped cell is covered and
    # never tried it
    grid = Grid(5, 5)
    for c in range(5):
        grid.data[2 * 5 + c] = COVERED
    grid.data[1 * 5 + 1] = COVERED
    p = Planner("1", 5, 5, start=(2, 2))
    p.step(Observation("1", 1, (2, 2), N, frozenset(), True, proof), grid, {})
    assert grid.data[1 * 5 + 2] in (UNKNOWN, OBSTACLE)
    return p


def test_a_proven_bump_leaves_no_cell_to_try_again():
    assert _bumped_planner(proof=False).suspects == [((1, 2), (1, 1))]
    assert _bumped_planner(proof=True).suspects == []


def test_a_cell_proven_blocked_is_not_tried_again_from_another_side():
    # robot 1 proved (1, 2) blocked from below; later, beside it on (1, 1) facing it, it feels nothing
    # at rest (the wall is not on the border): a cell marked OBSTACLE from another side would be tried
    # again (a thin wall, a robot taken for a wall), a proven one is not
    def second_step(proof: bool) -> Action:
        grid = Grid(5, 5)
        for i in range(25):
            grid.data[i] = COVERED
        grid.data[1 * 5 + 2] = UNKNOWN
        grid.data[0 * 5 + 2] = UNKNOWN  # work beyond it, so the robot goes on
        p = Planner("1", 5, 5, start=(2, 2))
        d = p.step(Observation("1", 1, (2, 2), N, frozenset(), True, proof), grid, {})
        grid.apply(d.writes)
        assert grid.get(1, 2) == OBSTACLE and not p.ended
        d = p.step(Observation("1", 2, (1, 1), E, frozenset(), False), grid, {})
        return d.action

    assert second_step(proof=False) == Action.FORWARD  # tries it: the mark may be wrong
    assert second_step(proof=True) != Action.FORWARD


def test_a_planned_cell_left_beside_a_bumped_wall_is_taken_while_the_robot_is_near():
    # robot 1 on (2, 2) heading west, open cells ahead; (1, 3) was planned beside the wall it proved at
    # (0, 3), and every other neighbour of it is done: no ring will pass it, so it is taken now, through
    # a covered neighbour of both, rather than by a trip back later
    def decide(leftover_first: bool):
        grid = Grid(4, 6)
        for i in range(24):
            grid.data[i] = COVERED
        for c in range(6):
            grid.data[0 * 6 + c] = OBSTACLE
        grid.data[1 * 6 + 4] = OBSTACLE
        grid.data[1 * 6 + 3] = PLANNED
        for c in (0, 1):
            grid.data[2 * 6 + c] = PLANNED  # work ahead of the robot
        p = Planner("1", 4, 6, start=(2, 2), leftover_first=leftover_first)
        p.proven.add(0 * 6 + 3)  # it bumped into (0, 3) from (1, 3)'s side: proved blocked
        p.phase = "online"
        d = p.step(Observation("1", 5, (2, 2), W, frozenset(), False), grid, {})
        return d, p

    d, p = decide(True)
    assert p.route_goal == (1, 3) and d.target in ((1, 2), (2, 3))  # through a covered neighbour of it
    d, p = decide(False)
    assert p.route_goal != (1, 3) and d.action == Action.FORWARD  # on to the work ahead


def test_a_covered_cell_bumped_into_across_a_thin_wall_stays_reachable_from_its_other_side():
    # robot 1 on (1, 0) bumps east into (1, 1), which it covered earlier from above: geometry stands
    # between the two cells (no proof).  The work left, (1, 2), lies behind (1, 1); the way there goes
    # round by (0, 0), (0, 1).  The bump blocks the move, not the cell: the robot must not end (it did:
    # the bumped cell was left out of the searches, as if blocked, and the run ended 11 cells short on
    # random geometric plan 76 with two robots killed)
    grid = Grid(3, 3)
    for i in range(9):
        grid.data[i] = OBSTACLE
    for cell in ((0, 0), (0, 1), (1, 0), (1, 1)):
        grid.data[cell[0] * 3 + cell[1]] = COVERED
    grid.data[1 * 3 + 2] = PLANNED
    p = Planner("1", 3, 3, start=(1, 0))
    p.phase = "online"
    # it feels the wall on its right (south) and the map's edge behind it (west) at rest
    d = p.step(Observation("1", 9, (1, 0), E, frozenset({"right", "back"}), True, False), grid, {})
    assert d.action != Action.STOP and not p.ended
    assert p.route_goal == (1, 2) and p.route[:2] == [(0, 0), (0, 1)]
