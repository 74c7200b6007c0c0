"""The Engine protocol's move rules (``misc_world/engines/engine.py``), checked on every engine.

Each case places bodies on a small ASCII plan, runs one tick and compares what each body did (its
cell, heading, bump, move) and, at rest, what its bumper ring feels.  The exact grid and the pymunk
physics must agree on every rule.
"""

from __future__ import annotations

import pytest
from conftest import ROOT

from misc_mapstore.protocol.cells import EAST, NORTH, SOUTH, WEST
from misc_mapstore.protocol.messages import Action
from misc_world.engines.grid import GridWorld
from misc_world.engines.physics import PhysicsWorld
from misc_world.floorplan import parse_ascii

PLAN = parse_ascii("""\
#######
#.....#
#.....#
#..#..#
#.....#
#######
""", name="contract")

ENGINES = {"grid": GridWorld, "physics": PhysicsWorld}
F, L, R, W = Action.FORWARD, Action.LEFT, Action.RIGHT, Action.WAIT


@pytest.fixture(params=sorted(ENGINES))
def engine(request):
    return ENGINES[request.param](PLAN)


def tick(engine, bodies: dict, actions: dict):
    for rid, (cell, heading) in bodies.items():
        engine.add_robot(rid, cell, heading)
    return engine.step(actions)


def test_free_forward_moves_one_cell(engine):
    st = tick(engine, {"1": ((2, 1), EAST)}, {"1": F})["1"]
    assert (st.cell, st.heading, st.moved, st.bumped) == ((2, 2), EAST, True, False)


@pytest.mark.parametrize("cell, heading", [((1, 1), NORTH), ((2, 3), SOUTH), ((4, 5), EAST)],
                         ids=["outer-wall", "blocked-cell", "corner"])
def test_forward_into_blocked_cell_bumps_and_stays(engine, cell, heading):
    st = tick(engine, {"1": (cell, heading)}, {"1": F})["1"]
    assert (st.cell, st.moved, st.bumped) == (cell, False, True)


def test_turns_change_heading_only(engine):
    s = tick(engine, {"1": ((2, 2), NORTH), "2": ((4, 4), NORTH)}, {"1": L, "2": R})
    assert (s["1"].cell, s["1"].heading, s["1"].bumped) == ((2, 2), WEST, False)
    assert (s["2"].cell, s["2"].heading, s["2"].bumped) == ((4, 4), EAST, False)


def test_two_robots_entering_one_cell_both_bump(engine):
    s = tick(engine, {"1": ((1, 2), EAST), "2": ((1, 4), WEST)}, {"1": F, "2": F})
    assert (s["1"].cell, s["1"].bumped) == ((1, 2), True)
    assert (s["2"].cell, s["2"].bumped) == ((1, 4), True)


def test_following_in_the_same_direction_moves_both(engine):
    s = tick(engine, {"1": ((2, 2), EAST), "2": ((2, 1), EAST)}, {"1": F, "2": F})
    assert (s["1"].cell, s["1"].moved) == ((2, 3), True)
    assert (s["2"].cell, s["2"].moved) == ((2, 2), True)


def test_head_on_swap_bumps_both(engine):
    s = tick(engine, {"1": ((2, 2), EAST), "2": ((2, 3), WEST)}, {"1": F, "2": F})
    assert (s["1"].cell, s["1"].bumped) == ((2, 2), True)
    assert (s["2"].cell, s["2"].bumped) == ((2, 3), True)


def test_perpendicular_entry_into_a_cell_being_left_bumps(engine):
    s = tick(engine, {"1": ((2, 2), EAST), "2": ((1, 2), SOUTH)}, {"1": F, "2": F})
    assert (s["1"].cell, s["1"].moved) == ((2, 3), True)
    assert (s["2"].cell, s["2"].bumped) == ((1, 2), True)


def test_forward_into_a_body_that_stays_bumps(engine):
    s = tick(engine, {"1": ((2, 2), EAST), "2": ((2, 1), EAST)}, {"1": W, "2": F})
    assert s["1"].cell == (2, 2)
    assert (s["2"].cell, s["2"].bumped) == ((2, 1), True)


CORRIDOR = parse_ascii("#" * 22 + "\n#" + "." * 20 + "#\n" + "#" * 22 + "\n", name="corridor")
TRAIN = [f"r{i:02d}" for i in range(12)]


@pytest.mark.parametrize("name", sorted(ENGINES))
@pytest.mark.parametrize("head", ["waits", "turns", "wall", "head-on"])
def test_a_long_train_whose_head_cannot_move_bumps_all_the_way_back(name, head):
    # twelve robots drive east in one file behind a robot that cannot move (it waits, turns, meets one
    # driving west, or is the train's first and faces the wall): each follows a robot whose move fails,
    # so every one bumps and stays (the rule above).  Before: in the physics the last ones reached the
    # cells they drove to before the bump in front reached them (r00 and r01 even ended on one cell).
    engine = ENGINES[name](CORRIDOR)
    first = 9 if head == "wall" else 1  # columns 1-20 are free
    bodies = {n: ((1, first + i), EAST) for i, n in enumerate(TRAIN)}
    actions = {n: F for n in TRAIN}
    if head != "wall":
        cell, heading, action = {"waits": ((1, 13), EAST, W), "turns": ((1, 13), EAST, L),
                                 "head-on": ((1, 14), WEST, F)}[head]
        bodies["z"], actions["z"] = (cell, heading), action
    s = tick(engine, bodies, actions)
    assert [(s[n].cell, s[n].bumped, s[n].moved) for n in TRAIN] == [(bodies[n][0], True, False) for n in TRAIN]
    assert len(set(engine.occupied().values())) == len(bodies)


def test_a_failed_body_is_a_static_obstacle(engine):
    engine.add_robot("1", (2, 2), WEST)
    engine.fail_robot("1")
    engine.add_robot("2", (2, 1), EAST)
    for _ in range(3):
        s = engine.step({"2": F})
        assert (s["2"].cell, s["2"].bumped) == ((2, 1), True)
    assert engine.occupied()["1"] == (2, 2)


def test_contacts_at_rest_are_walls_bordering_the_cell_not_robots(engine):
    st = engine.add_robot("1", (1, 1), NORTH)
    engine.add_robot("2", (1, 2), NORTH)  # at rest, one cell to robot 1's right: not felt
    assert st.contacts == frozenset({"front", "left"})
    s = engine.step({"1": W, "2": W})
    assert s["1"].contacts == frozenset({"front", "left"})
    assert s["2"].contacts == frozenset({"front"})


def test_add_robot_refuses_blocked_and_occupied_cells(engine):
    engine.add_robot("1", (2, 2), NORTH)
    with pytest.raises(ValueError):
        engine.add_robot("2", (3, 3), NORTH)
    with pytest.raises(ValueError):
        engine.add_robot("3", (2, 2), NORTH)


@pytest.mark.parametrize("name", ["paper", "gates", "rooms.txt", "thin_wall.json"])
def test_grid_engine_fast_paths_equal_the_plan(name):
    """The grid engine's own copies of the plan (free cells, blocked edges, felt sides) answer as the
    plan does, for every cell and every move, on ASCII maps and geometric ones (one with a thin wall)."""
    from misc_world.engines.engine import felt_bits, sides_felt
    from misc_world.floorplan import load

    plan = load(str(ROOT / "tests" / "maps" / name) if "." in name else name)
    g = GridWorld(plan)
    bits = felt_bits(plan)
    for r in range(-1, plan.rows + 1):
        for c in range(-1, plan.cols + 1):
            for dr, dc in ((-1, 0), (0, 1), (1, 0), (0, -1)):
                a, b = (r, c), (r + dr, c + dc)
                assert g._can_move(a, b) == plan.can_move(a, b), (a, b)
            if plan.in_bounds((r, c)):
                for h in range(4):
                    assert g.contacts((r, c), h) == sides_felt(int(bits[r, c]), h)
    if name == "thin_wall.json":
        assert plan.edge_blocked  # a thin wall between two free cells: the edge check is exercised
