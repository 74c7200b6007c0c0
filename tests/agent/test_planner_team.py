"""The team rules of the planner, on hand-made shared maps (pure: Planner.step, no engine).

An idle robot takes the far end of a large share of work another robot has (``share_work``); work
nearer to the goal a travelling robot announced is left to it (``yield_goals``); trips are priced
against the work in sight; the old rules stay available by option."""

from __future__ import annotations

import pytest

from misc_agent.planner import Planner
from misc_mapstore.protocol.cells import robot_order
from misc_mapstore.protocol.lattice import COVERED, OBSTACLE, PLANNED, Grid
from misc_mapstore.protocol.messages import Action, Announce, Observation, Phase


def _grid(rows: int, cols: int, planned_rows: range) -> Grid:
    g = Grid(rows, cols)
    for r in range(rows):
        for c in range(cols):
            g.data[r * cols + c] = PLANNED if r in planned_rows else COVERED
    return g


def _obs(robot: str, cell, heading: int = 1, tick: int = 50) -> Observation:
    return Observation(robot, tick, cell, heading, frozenset(), False)


def test_idle_robot_takes_the_far_end_of_a_large_share():
    # 30 x 30: rows 20..29 planned (300 cells), robot 1 at work in their middle, robot 2 far above
    # in covered cells: every planned cell is nearer to robot 1, so robot 2 has no work of its own
    grid = _grid(30, 30, range(20, 30))
    others = {"1": Announce("1", (29, 0), (25, 15), None, 1, Phase.ONLINE.value, False, None)}
    p = Planner("2", 30, 30, start=(0, 15))
    d = p.step(_obs("2", (0, 15), heading=2), grid, others)
    assert d.phase == Phase.TO_PLANNED.value and d.action == Action.FORWARD
    assert p.route_goal == (20, 15)  # the near edge of the share, where robot 2 is least far behind
    old = Planner("2", 30, 30, start=(0, 15), share_work=False)
    d = old.step(_obs("2", (0, 15), heading=2), grid, others)
    assert d.phase == Phase.WAITING.value and d.action == Action.WAIT


def test_small_share_is_left_to_its_robot():
    # the same, but only one planned row (30 cells): the trip (20 moves) is not shorter than half
    grid = _grid(30, 30, range(20, 21))
    others = {"1": Announce("1", (29, 0), (20, 15), None, 1, Phase.ONLINE.value, False, None)}
    p = Planner("2", 30, 30, start=(0, 15))
    d = p.step(_obs("2", (0, 15), heading=2), grid, others)
    assert d.phase == Phase.WAITING.value


def test_two_idle_robots_do_not_both_take_the_same_share_end():
    grid = _grid(30, 30, range(20, 30))
    at_work = Announce("1", (29, 0), (25, 15), None, 1, Phase.ONLINE.value, False, None)
    nearer = Announce("3", (0, 0), (5, 15), None, 2, Phase.WAITING.value, False, None)
    p = Planner("2", 30, 30, start=(0, 15))
    d = p.step(_obs("2", (0, 15), heading=2), grid, {"1": at_work, "3": nearer})
    assert d.phase == Phase.WAITING.value  # robot 3 is nearer to that cell: it goes, not robot 2


def test_work_near_a_travelling_robots_goal_is_left_to_it():
    # robot 1 is on a trip to (20, 5), still far away; the planned row 20 is nearer to robot 2 than
    # to where robot 1 is, but every cell of it is nearer (or as near, robot 1 has the lower id)
    # to robot 1's goal: robot 2 leaves the row to robot 1 instead of racing it
    grid = _grid(30, 30, range(20, 21))
    for c in range(30):
        grid.data[21 * 30 + c] = OBSTACLE
    trip = Announce("1", (29, 0), (5, 0), (5, 1), 1, Phase.TO_PLANNED.value, True, (20, 5))
    p = Planner("2", 30, 30, start=(17, 7))
    d = p.step(_obs("2", (17, 7), heading=2), grid, {"1": trip})
    assert d.phase == Phase.WAITING.value
    old = Planner("2", 30, 30, start=(17, 7), yield_goals=False)
    d = old.step(_obs("2", (17, 7), heading=2), grid, {"1": trip})
    assert d.phase == Phase.TO_PLANNED.value and old.route_goal[0] == 20  # (20, 7) is within reserve_radius


def test_bad_trip_price():
    with pytest.raises(ValueError):
        Planner("1", 5, 5, start=(0, 0), trip_price="guess")


def _walled_work() -> Grid:
    """12 x 12, covered; a wall down column 5 from the top to row 9 (open below); planned cells in rows
    0-3, columns 2-4, left of the wall."""
    g = Grid(12, 12)
    for r in range(12):
        for c in range(12):
            v = COVERED
            if c == 5 and r <= 9:
                v = OBSTACLE
            elif r <= 3 and 2 <= c <= 4:
                v = PLANNED
            g.data[r * 12 + c] = v
    return g


def test_yield_by_path_takes_work_a_robot_behind_a_wall_is_only_nearer_to_as_the_crow_flies():
    # robot 1, at work at (1, 6) just right of the wall, is 6 away from (3, 2) by Manhattan but 20 by
    # the way round the wall; robot 2 at (11, 2) is 8 away by the way up column 2.  By Manhattan robot
    # 2 leaves the work to robot 1 and waits; by path it is its own and it goes (``free_work``, the
    # default, also sends it: its way is shorter than robot 1's; off here, to see the split alone)
    at_work = {"1": Announce("1", (0, 11), (1, 6), None, 2, Phase.ONLINE.value, False, None)}
    manhattan = Planner("2", 12, 12, start=(11, 2), free_work=False)
    d = manhattan.step(_obs("2", (11, 2), heading=0), _walled_work(), at_work)
    assert d.phase == Phase.WAITING.value
    path = Planner("2", 12, 12, start=(11, 2), yield_by="path")
    d = path.step(_obs("2", (11, 2), heading=0), _walled_work(), at_work)
    assert d.phase == Phase.TO_PLANNED.value and path.route_goal == (3, 2)


def test_path_owners_are_the_same_seen_from_either_robot():
    # the owners come from shared data only (the grid and the announcements): both robots agree on
    # every cell, so exactly one of them keeps it
    from misc_agent.planner.context import _Ctx

    grid = _walled_work()
    a1 = Announce("1", (0, 11), (1, 6), None, 2, Phase.ONLINE.value, False, None)
    a2 = Announce("2", (11, 2), (11, 2), None, 0, Phase.ONLINE.value, False, None)
    p1 = Planner("1", 12, 12, start=(0, 11), yield_by="path")
    p2 = Planner("2", 12, 12, start=(11, 2), yield_by="path")
    p1.cell, p2.cell = (1, 6), (11, 2)
    o1 = _Ctx(p1, grid, {"2": a2}, frozenset()).path_owner()
    o2 = _Ctx(p2, grid, {"1": a1}, frozenset()).path_owner()
    assert o1 == o2 and len(o1) == 12 * 12 - 10


def test_bad_yield_by():
    with pytest.raises(ValueError):
        Planner("1", 5, 5, start=(0, 0), yield_by="euclid")


def _priced_out(backlog: bool) -> tuple[Grid, dict]:
    # 40 x 40 covered; one PLANNED cell (0, 35), 35 moves from robot 2 at (0, 0) and 39 from robot 1
    # at work at (39, 35): robot 2's own work, but with A = 1 robot at work and L = 31 (or 1) work
    # cells in sight the trip is priced out (35 x 2 > 2 x L).  With ``backlog``, robot 1 has the
    # 30 cells of row 39, columns 5..34, ahead of it: it would reach (0, 35) after some 39 + 30 ticks
    g = _grid(40, 40, range(0))
    g.data[0 * 40 + 35] = PLANNED
    if backlog:
        for c in range(5, 35):
            g.data[39 * 40 + c] = PLANNED
    return g, {"1": Announce("1", (39, 39), (39, 35), None, 3, Phase.ONLINE.value, False, None)}


def test_a_priced_out_trip_is_made_when_the_robot_at_work_has_work_ahead_of_it():
    grid, others = _priced_out(backlog=True)
    p = Planner("2", 40, 40, start=(0, 0))
    d = p.step(_obs("2", (0, 0), heading=1), grid, others)
    assert d.phase == Phase.TO_PLANNED.value and p.route_goal == (0, 35)
    old = Planner("2", 40, 40, start=(0, 0), trip_eta=0)
    d = old.step(_obs("2", (0, 0), heading=1), grid, others)
    assert d.phase == Phase.WAITING.value and d.action == Action.WAIT


def test_a_priced_out_trip_is_not_a_race_with_a_free_robot_nearly_as_near():
    # no backlog: robot 1 would be there after 39 ticks, robot 2 after 35 (x trip_eta 1.25 = 43.75)
    grid, others = _priced_out(backlog=False)
    p = Planner("2", 40, 40, start=(0, 0))
    d = p.step(_obs("2", (0, 0), heading=1), grid, others)
    assert d.phase == Phase.WAITING.value
    eager = Planner("2", 40, 40, start=(0, 0), trip_eta=1)
    d = eager.step(_obs("2", (0, 0), heading=1), grid, others)
    assert d.phase == Phase.TO_PLANNED.value and eager.route_goal == (0, 35)


def _walk_loop(data, rows: int, cols: int, sources: list[tuple[int, int]]) -> tuple[dict[int, int], dict[int, int]]:
    """``_Ctx._walk`` cell by cell, first in first out (the reference ``_walk_levels`` is checked against):
    (label, distance) of the first source to reach each cell; UNKNOWN cells reached, not walked through."""
    from collections import deque

    from misc_mapstore.protocol.lattice import UNKNOWN

    own: dict[int, int] = {}
    dist: dict[int, int] = {}
    q = deque()
    for o, i in sources:
        if i not in own:
            own[i] = o
            dist[i] = 0
            q.append(i)
    south, last = rows * cols - cols, cols - 1
    while q:
        i = q.popleft()
        if data[i] == UNKNOWN:
            continue  # a frontier: reached, not walked through
        o, d = own[i], dist[i] + 1
        c = i % cols
        for j, ok in ((i - cols, i >= cols), (i + 1, c != last), (i + cols, i < south), (i - 1, c != 0)):
            if ok and j not in own and data[j] != OBSTACLE:
                own[j] = o
                dist[j] = d
                q.append(j)
    return own, dist


def test_path_walk_level_by_level_is_the_search_cell_by_cell():
    # ``_Ctx._walk`` (numpy, a level at a time) gives every cell the label and distance of the
    # first-in first-out search cell by cell (``_walk_loop`` above): ties go to the same source
    import random
    from types import SimpleNamespace

    from misc_agent.planner.context import _Ctx
    from misc_mapstore.protocol.lattice import UNKNOWN

    rng = random.Random(14)
    states = [COVERED] * 5 + [PLANNED, OBSTACLE, OBSTACLE, UNKNOWN]
    for _ in range(200):
        rows, cols = rng.randint(1, 20), rng.randint(1, 20)
        ctx = SimpleNamespace(rows=rows, cols=cols, data=bytes(rng.choice(states) for _ in range(rows * cols)))
        sources = [(robot_order(str(rng.randint(0, 5))), rng.randrange(rows * cols)) for _ in range(rng.randint(1, 6))]
        own, dist, labels = _Ctx._walk(ctx, sources)
        want_own, want_dist = _walk_loop(ctx.data, rows, cols, sources)
        assert {i: labels[o] for i, o in enumerate(own.tolist()) if o >= 0} == want_own
        assert {i: d for i, d in enumerate(dist.tolist()) if d >= 0} == want_dist


def _free_cell(wall: bool) -> Grid:
    """12 x 12, covered; one PLANNED cell at (0, 4); with ``wall``, a wall down column 5 from the top
    to row 10 (open on the last row): a robot at (0, 6) is 2 cells from it as the crow flies, 24 by path."""
    g = Grid(12, 12)
    for r in range(12):
        for c in range(12):
            g.data[r * 12 + c] = OBSTACLE if wall and c == 5 and r <= 10 else COVERED
    g.data[0 * 12 + 4] = PLANNED
    return g


def _at_work(cell=(0, 6)) -> Announce:
    return Announce("1", (11, 11), cell, None, 1, Phase.ONLINE.value, False, None)


def test_free_work_a_waiting_robot_takes_a_cell_it_is_nearer_to_by_path():
    # robot 1 (at work) is nearer to the cell by Manhattan distance (2 against 9), so it is robot 1's and
    # a share of one cell: robot 2 waits; with free_work (the default) it goes, its way (9) shorter than robot 1's (24)
    grid, others = _free_cell(wall=True), {"1": _at_work()}
    p = Planner("2", 12, 12, start=(8, 3), free_work=False)
    assert p.step(_obs("2", (8, 3), heading=0), grid, others).phase == Phase.WAITING.value
    p = Planner("2", 12, 12, start=(8, 3))
    d = p.step(_obs("2", (8, 3), heading=0), grid, others)
    assert d.phase == Phase.TO_PLANNED.value and d.action == Action.FORWARD and p.route_goal == (0, 4)


def test_free_work_leaves_a_cell_to_a_robot_at_work_whose_way_is_shorter():
    # no wall: robot 1's way there (2) is shorter than robot 2's (9)
    p = Planner("2", 12, 12, start=(8, 3))
    d = p.step(_obs("2", (8, 3), heading=0), _free_cell(wall=False), {"1": _at_work()})
    assert d.phase == Phase.WAITING.value


def test_free_work_leaves_a_cell_to_a_nearer_waiting_robot():
    # robot 3, waiting at (4, 3), is nearer to the cell than robot 2: robot 2 waits (robot 3 takes it)
    waiting = Announce("3", (11, 0), (4, 3), None, 0, Phase.WAITING.value, False, None)
    grid, others = _free_cell(wall=True), {"1": _at_work(), "3": waiting}
    p = Planner("2", 12, 12, start=(8, 3))
    assert p.step(_obs("2", (8, 3), heading=0), grid, others).phase == Phase.WAITING.value
    p3 = Planner("3", 12, 12, start=(4, 3))
    others3 = {"1": _at_work(), "2": Announce("2", (8, 3), (8, 3), None, 0, Phase.WAITING.value, False, None)}
    d = p3.step(_obs("3", (4, 3), heading=0), grid, others3)
    assert d.phase == Phase.TO_PLANNED.value and p3.route_goal == (0, 4)


def _behind_wall() -> Grid:
    # 20 x 20 covered, a known wall down column 10 from row 0 to row 18 (the way round is by row 19),
    # one planned cell at (0, 11) just right of it
    rows = cols = 20
    g = _grid(rows, cols, range(0))
    for r in range(19):
        g.data[r * cols + 10] = OBSTACLE
    g.data[0 * cols + 11] = PLANNED
    return g


def test_trip_eta_by_path_a_robot_at_work_behind_a_wall_is_far():
    # robot 2 at (8, 13) is 10 from the planned cell (its own: robot 1, at work at (0, 0) left of the wall,
    # is 11 away by Manhattan); the trip is priced out (one cell in sight) and by Manhattan robot 1 would be
    # there in 11 ticks, under 1.25 x 10: robot 2 waits.  Round the wall robot 1 needs 49: robot 2 goes
    # (``trip_eta_by="path"``, the default).  free_work off: it would take this cell by its own rule.
    grid = _behind_wall()
    others = {"1": Announce("1", (19, 0), (0, 0), None, 1, Phase.ONLINE.value, False, None)}
    old = Planner("2", 20, 20, start=(8, 13), free_work=False, trip_eta_by="manhattan")
    assert old.step(_obs("2", (8, 13), heading=0), grid, others).phase == Phase.WAITING.value
    p = Planner("2", 20, 20, start=(8, 13), free_work=False)
    d = p.step(_obs("2", (8, 13), heading=0), grid, others)
    assert d.phase == Phase.TO_PLANNED.value and d.action == Action.FORWARD and p.route_goal == (0, 11)


def test_trip_eta_by_path_leaves_the_cell_to_a_robot_at_work_whose_way_is_short():
    # the same with a gap in the wall at row 0: robot 1's way is 11, under 1.25 x 10: robot 2 waits
    grid = _behind_wall()
    grid.data[0 * 20 + 10] = COVERED
    others = {"1": Announce("1", (19, 0), (0, 0), None, 1, Phase.ONLINE.value, False, None)}
    p = Planner("2", 20, 20, start=(8, 13), free_work=False)
    assert p.step(_obs("2", (8, 13), heading=0), grid, others).phase == Phase.WAITING.value
