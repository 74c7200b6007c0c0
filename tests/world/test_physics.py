"""The pymunk physics world: bumpers, no pass-through, meeting rules, conformance with GridWorld."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from misc_mapstore.protocol.cells import SIDES, STEPS
from misc_mapstore.protocol.messages import Action
from misc_world.engines.grid import GridWorld
from misc_world.engines.physics import PhysicsWorld, blocked_rects
from misc_world.floorplan import parse_ascii
from misc_world.floorplan.plan import FloorPlan

F, L, R, W = Action.FORWARD, Action.LEFT, Action.RIGHT, Action.WAIT

MAPS = {
    "corridor": "##########\n#........#\n##########",
    "rooms": "\n".join([
        "###########",
        "#....#....#",
        "#....#....#",
        "#.........#",
        "#....#....#",
        "###########",
    ]),
    "pillars": "\n".join([
        "#########",
        "#.......#",
        "#.#.#.#.#",
        "#.......#",
        "#.#.#.#.#",
        "#.......#",
        "#########",
    ]),
    "open": "\n".join(["......"] * 5),  # no walls drawn: the map's boundary only
    "dead-ends": "\n".join([
        "#######",
        "#.#.#.#",
        "#.....#",
        "##.#.##",
        "#.....#",
        "#######",
    ]),
}
ACTIONS = (F, F, F, F, F, L, R, W)


def plan_of(name: str) -> FloorPlan:
    return parse_ascii(MAPS[name], name=name)


def free_cells(plan: FloorPlan) -> list[tuple[int, int]]:
    return [(r, c) for r in range(plan.rows) for c in range(plan.cols) if not plan.blocked[r, c]]


class Watch:
    """Checks after every physics step that no body sinks into a wall or another body."""

    def __init__(self, world: PhysicsWorld) -> None:
        self.world = world
        self.worst = 0.0  # deepest overlap seen, in cells
        self.steps = 0
        inner = world.space.step

        def step(dt: float) -> None:
            inner(dt)
            self.steps += 1
            self.check()

        world.space.step = step

    def check(self) -> None:
        w = self.world
        s = w.cell_size
        for rob in w._robots.values():
            for info in w.space.shape_query(rob.shape):
                depth = -min(p.distance for p in info.contact_point_set.points) / s
                self.worst = max(self.worst, depth)
        # nothing ever gets half way into anything: no pass-through
        assert self.worst < w.radius / s, f"overlap {self.worst:.3f} cells"


def assert_at_rest(world: PhysicsWorld) -> None:
    """After a tick every body stands on the exact centre of a distinct free cell, apart from the rest."""
    plan = world.plan
    cells = world.occupied()
    assert len(set(cells.values())) == len(cells)
    for name, cell in cells.items():
        assert plan.is_free(cell), (name, cell)
        x, y, a = world.pose(name)
        assert (x, y) == plan.centre(cell)
        assert a == (world.state(name).heading - 1) * math.pi / 2
    for info_list in (world.space.shape_query(rob.shape) for rob in world._robots.values()):
        assert info_list == [], "a body at rest touches something"


# -- static geometry ------------------------------------------------------------------------------


def test_blocked_rects_cover_exactly_and_merge() -> None:
    rng = np.random.default_rng(3)
    blocked = rng.random((40, 50)) < 0.3
    blocked[10:30, 5:25] = True
    rects = blocked_rects(blocked)
    cover = np.zeros_like(blocked, dtype=int)
    for q in rects:
        cover[q.r0:q.r1, q.c0:q.c1] += 1
    assert (cover == blocked).all()  # every blocked cell once, no free cell
    assert len(rects) < blocked.sum() / 2


def test_big_map_builds_few_shapes() -> None:
    blocked = np.zeros((1000, 1000), dtype=bool)
    blocked[:, 0] = blocked[:, -1] = blocked[0, :] = blocked[-1, :] = True
    blocked[200:800, 500] = True
    blocked[300:310, 100:900] = True
    world = PhysicsWorld(FloorPlan("big", blocked, 20.0))
    assert len(world.static_shapes) < 20
    assert world.add_robot("1", (500, 250), 1).contacts == frozenset()


# -- bumpers against walls ------------------------------------------------------------------------


@pytest.mark.parametrize("heading", [0, 1, 2, 3])
def test_wall_ahead_bumps_and_stays(heading: int) -> None:
    plan = parse_ascii("###\n#.#\n#.#\n#.#\n###")
    # a column of three cells: the middle one has walls left and right of it in absolute terms
    plan = parse_ascii(".....\n.....\n.....\n.....\n.....")
    world = PhysicsWorld(plan)
    dr, dc = STEPS[heading]
    cell = (2 + 2 * dr, 2 + 2 * dc)  # on the edge of the map, the boundary ahead
    st = world.add_robot("1", cell, heading)
    assert st.contacts == frozenset({"front"})
    watch = Watch(world)
    out = world.step({"1": F})["1"]
    assert out.bumped and not out.moved
    assert out.cell == cell and out.contacts == frozenset({"front"})
    assert world.pose("1")[:2] == plan.centre(cell)
    assert watch.steps <= 1  # the bumper was already pressed: the move aborts at once
    assert_at_rest(world)


@pytest.mark.parametrize("heading", [0, 1, 2, 3])
def test_at_rest_each_side_feels_its_wall(heading: int) -> None:
    plan = parse_ascii(".....\n.....\n.....\n.....\n.....")
    for wall_dir in range(4):
        world = PhysicsWorld(plan)
        dr, dc = STEPS[wall_dir]
        cell = (2 + 2 * dr, 2 + 2 * dc)  # the map boundary lies in direction wall_dir
        st = world.add_robot("1", cell, heading)
        side = SIDES[(wall_dir - heading) % 4]
        assert st.contacts == frozenset({side}), (heading, wall_dir, st.contacts)
        assert world.switches("1") == frozenset({side})
        # turning in place keeps feeling it, on the side that now faces it
        st = world.step({"1": R})["1"]
        assert st.contacts == frozenset({SIDES[(wall_dir - heading - 1) % 4]})


def test_corner_and_dead_end_contacts() -> None:
    plan = parse_ascii("#####\n#...#\n###.#\n#####")
    world = PhysicsWorld(plan)
    assert world.add_robot("1", (1, 1), 1).contacts == frozenset({"left", "right", "back"})
    assert world.add_robot("2", (2, 3), 0).contacts == frozenset({"right", "left", "back"})
    assert world.add_robot("3", (1, 3), 1).contacts == frozenset({"front", "left"})


def test_moving_along_walls_does_not_bump_and_odometry_is_exact() -> None:
    plan = plan_of("rooms")
    world = PhysicsWorld(plan)
    world.add_robot("1", (3, 1), 1)
    for col in range(2, 10):
        st = world.step({"1": F})["1"]
        assert st.moved and not st.bumped and st.cell == (3, col)
        assert world.pose("1")[:2] == plan.centre((3, col))
    st = world.step({"1": F})["1"]
    assert st.bumped and st.cell == (3, 9)
    for _ in range(400):
        world.step({"1": L})
    assert world.pose("1")[2] == 0.0 and world.state("1").heading == 1


# -- no pass-through at the fastest configured speed ---------------------------------------------


@pytest.mark.parametrize("diameter_frac", [0.9, 0.8])
def test_fastest_speed_never_passes_through(diameter_frac: float) -> None:
    hz = 20.0
    fastest = (1 - diameter_frac) * hz  # one physics step may close the gap between neighbours, no more
    with pytest.raises(ValueError):
        PhysicsWorld(plan_of("pillars"), diameter_frac=diameter_frac, speed_cells_per_s=fastest * 1.5,
                     physics_hz=hz)
    for name in ("pillars", "open"):
        plan = plan_of(name)
        world = PhysicsWorld(plan, diameter_frac=diameter_frac, speed_cells_per_s=fastest, physics_hz=hz)
        watch = Watch(world)
        rng = random.Random(7)
        robots = [str(i) for i in range(7)]
        for r, cell in zip(robots, rng.sample(free_cells(plan), len(robots)), strict=True):
            world.add_robot(r, cell, rng.randrange(4))
        for _ in range(120):
            world.step({r: rng.choice(ACTIONS) for r in robots})
            assert_at_rest(world)
        assert world.stats.unsettled == 0
        assert watch.worst > 0  # bodies did collide, and the solver kept them apart


def test_speed_limit_is_checked() -> None:
    with pytest.raises(ValueError, match="physics step"):
        PhysicsWorld(plan_of("open"), speed_cells_per_s=10.0, physics_hz=20.0)
    with pytest.raises(ValueError, match="sensing_margin"):
        PhysicsWorld(plan_of("open"), sensing_margin_frac=0.2)


# -- robots meeting -------------------------------------------------------------------------------


def meet(setup: dict[str, tuple[tuple[int, int], int]], actions: dict[str, Action],
         plan: FloorPlan | None = None) -> dict[str, tuple[tuple[int, int], bool, bool]]:
    """One tick in both engines; returns the physics outcome (cell, bumped, moved) after checking
    that the grid engine agrees."""
    plan = plan or parse_ascii("\n".join(["......."] * 7))
    outs = []
    for engine in (PhysicsWorld(plan), GridWorld(plan)):
        for name, (cell, heading) in setup.items():
            engine.add_robot(name, cell, heading)
        res = engine.step(actions)
        outs.append({n: (s.cell, s.bumped, s.moved) for n, s in sorted(res.items())})
        if isinstance(engine, PhysicsWorld):
            assert_at_rest(engine)
    assert outs[0] == outs[1]
    return outs[0]


def test_head_on_in_corridor_both_bump() -> None:
    out = meet({"a": ((1, 3), 1), "b": ((1, 4), 3)}, {"a": F, "b": F}, plan_of("corridor"))
    assert out == {"a": ((1, 3), True, False), "b": ((1, 4), True, False)}
    # head-on into the cell between them: both bump too
    out = meet({"a": ((1, 3), 1), "b": ((1, 5), 3)}, {"a": F, "b": F}, plan_of("corridor"))
    assert out == {"a": ((1, 3), True, False), "b": ((1, 5), True, False)}


def test_following_in_the_same_direction_moves() -> None:
    out = meet({"a": ((1, 3), 1), "b": ((1, 2), 1), "c": ((1, 1), 1)}, {"a": F, "b": F, "c": F},
               plan_of("corridor"))
    assert out == {"a": ((1, 4), False, True), "b": ((1, 3), False, True), "c": ((1, 2), False, True)}


def test_following_a_robot_that_bumps_bumps() -> None:
    # the leader faces the wall
    out = meet({"a": ((1, 8), 1), "b": ((1, 7), 1), "c": ((1, 6), 1)}, {"a": F, "b": F, "c": F},
               plan_of("corridor"))
    assert all(bumped and not moved for _, bumped, moved in out.values())
    # the leader meets a third robot half way (two into one cell)
    out = meet({"a": ((3, 3), 1), "f": ((3, 2), 1), "x": ((2, 4), 2)}, {"a": F, "f": F, "x": F})
    assert out == {"a": ((3, 3), True, False), "f": ((3, 2), True, False), "x": ((2, 4), True, False)}
    # the robot ahead waits or turns
    for act in (W, L):
        out = meet({"a": ((1, 3), 1), "b": ((1, 2), 1)}, {"a": act, "b": F}, plan_of("corridor"))
        assert out["b"] == ((1, 2), True, False)


def test_perpendicular_entry_into_a_vacated_cell_bumps() -> None:
    out = meet({"a": ((3, 3), 1), "b": ((2, 3), 2)}, {"a": F, "b": F})
    assert out == {"a": ((3, 4), False, True), "b": ((2, 3), True, False)}


def test_two_into_one_cell_both_bump() -> None:
    out = meet({"a": ((3, 3), 1), "b": ((4, 4), 0)}, {"a": F, "b": F})  # at right angles
    assert out == {"a": ((3, 3), True, False), "b": ((4, 4), True, False)}
    out = meet({"a": ((3, 2), 1), "b": ((2, 3), 2), "c": ((3, 4), 3), "d": ((4, 3), 0)},
               {"a": F, "b": F, "c": F, "d": F})  # four at once
    assert all(bumped for _, bumped, _ in out.values())


def test_follower_beats_a_perpendicular_entrant() -> None:
    """The rule the physics decided: the side entrant bumps at once into the leaving robot, so the
    follower gets the vacated cell (the grid engine used to bump both as 'two into one cell')."""
    out = meet({"a": ((3, 3), 1), "f": ((3, 2), 1), "b": ((2, 3), 2)}, {"a": F, "f": F, "b": F})
    assert out == {"a": ((3, 4), False, True), "f": ((3, 3), False, True), "b": ((2, 3), True, False)}


def test_rotating_square_all_bump() -> None:
    out = meet({"a": ((3, 3), 1), "b": ((3, 4), 2), "c": ((4, 4), 3), "d": ((4, 3), 0)},
               {"a": F, "b": F, "c": F, "d": F})
    assert all(bumped and not moved for _, bumped, moved in out.values())


def test_failed_robot_is_a_static_obstacle() -> None:
    plan = plan_of("corridor")
    world = PhysicsWorld(plan)
    world.add_robot("a", (1, 4), 3)
    world.add_robot("b", (1, 2), 1)
    world.fail_robot("a")
    for _ in range(3):
        out = world.step({"a": F, "b": F})
        assert "a" not in out
    assert world.state("b").cell == (1, 3)  # one move, then it bumps into the failed body
    assert world.state("b").bumped
    assert world.occupied() == {"a": (1, 4), "b": (1, 3)}
    assert world.pose("a")[:2] == plan.centre((1, 4))
    with pytest.raises(ValueError, match="occupied"):
        world.add_robot("c", (1, 4), 0)
    with pytest.raises(ValueError, match="blocked"):
        world.add_robot("c", (0, 0), 0)
    with pytest.raises(ValueError, match="already"):
        world.add_robot("b", (1, 6), 0)


# -- conformance with the grid engine -------------------------------------------------------------


def drive_both(plan: FloorPlan, seed: int, robots: int, ticks: int, **kw) -> tuple[list, list]:
    rng = random.Random(seed)
    names = [str(i + 1) for i in range(robots)]
    starts = rng.sample(free_cells(plan), robots)
    heads = [rng.randrange(4) for _ in names]
    runs = []
    for engine in (PhysicsWorld(plan, **kw), GridWorld(plan)):
        r2 = random.Random(seed + 1000)
        trace = [engine.add_robot(n, c, h) for n, c, h in zip(names, starts, heads, strict=True)]
        for t in range(ticks):
            if t == ticks // 2:
                engine.fail_robot(names[0])
            acts = {n: r2.choice(ACTIONS) for n in names}
            trace.append(sorted(engine.step(acts).items()))
        runs.append(trace)
    return runs[0], runs[1]


@pytest.mark.parametrize("name", sorted(MAPS))
def test_conformance_with_grid_engine(name: str) -> None:
    plan = plan_of(name)
    n_free = len(free_cells(plan))
    for seed in range(6):
        robots = min(n_free // 2, 2 + seed)
        phys, grid = drive_both(plan, seed, robots, 80)
        for t, (a, b) in enumerate(zip(phys, grid, strict=True)):
            assert a == b, f"{name} seed {seed} tick {t}: physics {a} grid {b}"


def test_conformance_at_other_sizes_and_rates() -> None:
    plan = plan_of("pillars")
    for kw in ({"diameter_frac": 0.8, "speed_cells_per_s": 3.0}, {"physics_hz": 60.0, "speed_cells_per_s": 3.0}):
        phys, grid = drive_both(plan, 11, 6, 60, **kw)
        assert phys == grid, kw


# -- determinism ----------------------------------------------------------------------------------


def test_determinism() -> None:
    plan = plan_of("rooms")

    def run() -> tuple[list, list]:
        world = PhysicsWorld(plan)
        rng = random.Random(5)
        names = [str(i) for i in range(6)]
        for n, c in zip(names, rng.sample(free_cells(plan), 6), strict=True):
            world.add_robot(n, c, rng.randrange(4))
        states, poses = [], []
        for _ in range(100):
            states.append(world.step({n: rng.choice(ACTIONS) for n in names}))
            poses.append([world.pose(n) for n in names])
        return states, poses, world.stats.physics_steps

    assert run() == run()


# -- the paper's geometric plan -------------------------------------------------------------------


def paper_plan() -> FloorPlan:
    from misc_world.floorplan import load

    return load("paper")


def test_paper_plan_true_geometry_no_pass_through() -> None:
    plan = paper_plan()
    assert plan.geometry is not None
    world = PhysicsWorld(plan)
    # the triangle is one triangular shape, not cells
    assert any(len(getattr(sh, "get_vertices", list)()) == 3 for sh in world.static_shapes)
    watch = Watch(world)
    rng = random.Random(2)
    names = sorted(plan.starts)
    for n in names:
        world.add_robot(n, plan.starts[n], 0)
    for _ in range(150):
        acts = {}
        for n in names:
            st = world.state(n)
            acts[n] = rng.choice((L, R)) if ("front" in st.contacts or st.bumped) else rng.choice(ACTIONS)
        world.step(acts)
        for n in names:
            x, y, _ = world.pose(n)
            assert 0 < x < plan.cols * plan.cell_size and 0 < y < plan.rows * plan.cell_size
    assert world.stats.unsettled == 0
    assert watch.worst < 0.2


@pytest.mark.parametrize("plan_name", ["paper", "random-geometric-3", "random-geometric-11"])
def test_every_move_the_physics_makes_is_the_ground_truths_both_ways(plan_name) -> None:
    """From every free cell in every direction the pymunk body moves exactly where the ground truth
    says it can (both ways or neither: no one-way gap), never leaves the free cells, and feels at rest
    exactly what the grid engine feels."""
    from misc_world.engines.grid import GridWorld
    from misc_world.floorplan.mapgen import random_geometric

    plan = paper_plan() if plan_name == "paper" else random_geometric(int(plan_name.rsplit("-", 1)[1]))
    grid = GridWorld(plan)
    free = [(r, c) for r in range(plan.rows) for c in range(plan.cols) if not plan.blocked[r, c]]
    # every cell next to something blocked, and a sample of the others
    near = [c for c in free if any(not plan.can_move(c, (c[0] + dr, c[1] + dc)) for dr, dc in STEPS)]
    rng = random.Random(7)
    cells = near + rng.sample([c for c in free if c not in near], 20)
    for cell in cells:
        for heading in range(4):
            world = PhysicsWorld(plan)
            name = "1"
            st = world.add_robot(name, cell, heading)
            assert st.contacts == grid.contacts(cell, heading), (cell, heading)
            st = world.step({name: F})[name]
            dr, dc = STEPS[heading]
            target = (cell[0] + dr, cell[1] + dc)
            ok = plan.can_move(cell, target)
            assert ok == plan.can_move(target, cell)
            assert (st.cell, st.moved, st.bumped) == ((target, True, False) if ok else (cell, False, True)), \
                (plan_name, cell, heading)
            assert plan.is_free(st.cell)
            assert world.stats.jams == 0 and world.stats.unsettled == 0


def test_shell_bumps_on_a_corner_off_the_front_switch() -> None:
    """A corner grazing the shoulder (about 60 degrees off the heading) stops the move at once
    instead of jamming the robot against it."""
    from misc_world.floorplan import build_plan
    from misc_world.floorplan.plan import Geometry

    s = 20.0
    corner = (2.3 * s, 1.9 * s)
    geo = Geometry(width=5 * s, height=3 * s, polygons=((corner, (3 * s, 1.9 * s), (3 * s, 3 * s), (2.3 * s, 3 * s)),))
    plan = build_plan(geo, s)
    world = PhysicsWorld(plan)
    world.add_robot("1", (1, 1), 1)
    watch = Watch(world)
    st = world.step({"1": F})["1"]
    assert st.bumped and st.cell == (1, 1)
    assert world.stats.jams == 0 and watch.steps < 20
    assert watch.worst < 0.05


def test_non_convex_obstacle_is_decomposed_and_blocks():
    """A non-convex (L-shaped) obstacle in a geometric plan is built from its edges (exactly the
    ground truth's shape): the world builds, and a robot driven at it bumps instead of passing through."""
    from misc_world.floorplan.geometric import parse_json_text

    doc = ('{"size": [200, 200], "obstacles": [[[55, 55], [145, 55], [145, 95], [95, 95], [95, 145], '
           '[55, 145]]]}')
    plan = parse_json_text(doc, "l-shape")
    world = PhysicsWorld(plan)
    assert len(world.static_shapes) == 4 + 6  # the frame plus the L's six edges
    free = [(r, c) for r in range(plan.rows) for c in range(plan.cols) if not plan.blocked[r, c]]
    cell = (5, 1)
    assert cell in free and plan.blocked[5, 3]
    world.add_robot("1", cell, 1)  # facing east, towards the obstacle's vertical arm
    bumped = False
    for _ in range(4):
        st = world.step({"1": Action.FORWARD})["1"]
        assert not plan.blocked[st.cell]
        bumped = bumped or st.bumped
    assert bumped and st.cell == cell


def test_a_move_that_cannot_finish_is_a_jam_the_report_names() -> None:
    """A forward move that does not finish within the step budget is taken as a bump (a jam) and a tick
    whose bodies do not settle puts them back: both are what the grid engine never does, so the world's
    report carries them (``physics``) and the summary says the run may differ; before, nothing did."""
    from misc_world.core.metrics import physics_note

    plan = plan_of("rooms")
    world = PhysicsWorld(plan)
    world.add_robot("1", (3, 1), 1)
    assert world.stats.figures() == {"jams": 0, "unsettled_ticks": 0, "unsettled_robots": []}
    assert physics_note(world.stats.figures()) == "" and physics_note(None) == ""
    world.max_steps = 2  # far fewer physics steps than a move takes
    st = world.step({"1": F})["1"]
    assert not st.moved and st.cell == (3, 1)
    fig = world.stats.figures()
    assert fig["jams"] == 1, fig
    note = physics_note(fig)
    assert note.startswith("physics: 1 move(s) jammed") and "--engine grid" in note
    assert "\n" not in note
    note = physics_note({"jams": 0, "unsettled_ticks": 2, "unsettled_robots": ["1", "3"]})
    assert "2 tick(s) whose bodies did not settle (robots 1, 3" in note
