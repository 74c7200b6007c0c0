"""The pymunk contact-physics world: robots' bodies as discs among the true walls, with bumpers.

It implements the ``Engine`` protocol of ``misc_world.engines.engine`` with real rigid-body physics:

- static geometry: the walls (segments with their thickness) and polygons of a geometric plan, or
  the blocked cells of an ASCII/ROS map merged into rectangles, plus a boundary around the map;
- robots: dynamic discs of the robot's diameter (``BODY_FRACTION`` of a cell, the body the plan's
  ground truth is computed for), driven by a velocity servo run inside pymunk's ``velocity_func`` (so
  the contact solver always has the last word: nothing passes through a wall or another body),
  frictionless and inelastic;
- fixed geometry, sensed: a robot at rest feels what the plan's ground truth says it feels
  (``FloorPlan.feels``: geometry it would touch within the bumper's travel), the same table the grid
  engine reads.  A forward move the ground truth blocks (the swept body touches geometry) is driven
  until the body touches: at the ground truth's contact distance (``bump_travel``; continuous
  collision detection, computed once from the geometry, so no grazing contact is missed between two
  physics steps) or at the first contact pymunk reports, whichever comes first.  A move the ground
  truth allows never touches fixed geometry (the body keeps its clearance the whole way), so moves are
  possible both ways or neither;
- bumpers against bodies: a ring of four contact switches (front/right/back/left relative to the
  heading) read by a shape query with a disc ``sensing_margin_frac`` cells larger than the body.  Each
  switch covers 100 degrees, so neighbouring switches overlap by 10 degrees and a contact on a seam
  closes both.  The margin is less than the gap between bodies at rest in adjacent cells
  (``1 - BODY_FRACTION``): at rest a robot never feels its neighbours;
- primitives: forward drives to the centre of the next cell; the controller reads the bumpers before
  every physics step and the first time the front switch closes on another body (or the body reaches
  fixed geometry) it cuts the motors and drives back to the centre of the cell it left (``bumped``).
  Turns rotate 90 degrees in place.  One ``step`` is one tick: physics runs at a fixed ``dt`` until
  every primitive has finished, then the tiny floating-point residuals are snapped away so every tick
  starts from exact cell centres;
- a failed robot's body turns static where it stands.

Speed: one physics step may move a body at most the gap between neighbours at rest and a quarter
of its diameter (checked at construction), so a follower never sinks into a leader that stops and
nothing ever tunnels; the default 2 cells/s at 20 Hz is a move in 10 steps (+1 to start).

Everything is deterministic: fixed ``dt``, fixed solver iterations, robots handled in sorted order.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pymunk
import pymunk.autogeometry

from misc_mapstore.protocol.cells import SIDES, STEPS, Cell, robot_order
from misc_mapstore.protocol.messages import Action
from misc_world.engines.engine import BodyState, felt_bits, sides_felt
from misc_world.floorplan.geometric import wall_radius
from misc_world.floorplan.plan import BODY_FRACTION, FloorPlan

CAT_WALL = 0b001
CAT_BODY = 0b010
CAT_SENSOR = 0b100
SHELL_AHEAD_COS = math.cos(math.radians(75.0))  # the shell bumps on fixed geometry within 75 deg of ahead
CT_ROBOT = 1  # collision type of robots' bodies
SWITCH_HALF_ARC_DEG = 50.0  # each of the four switches covers 100 degrees (10 degrees of overlap)
SOLVER_ITERATIONS = 10
SETTLE_TOL = 1e-6  # in cells / radians: a primitive has finished within this of its target
MAX_STEP_FACTOR = 30  # physics steps allowed per tick, in units of one nominal move + turn


@dataclass(frozen=True, slots=True)
class Rect:
    """An axis-aligned rectangle of blocked cells, rows r0..r1-1, columns c0..c1-1."""

    r0: int
    c0: int
    r1: int
    c1: int


def blocked_rects(blocked: np.ndarray) -> list[Rect]:
    """Cover the blocked cells with few rectangles: row runs, merged downwards while they line up."""
    rows = blocked.shape[0]
    out: list[Rect] = []
    open_: dict[tuple[int, int], int] = {}  # (c0, c1) -> first row
    for r in range(rows + 1):
        runs: set[tuple[int, int]] = set()
        if r < rows:
            line = np.concatenate(([0], blocked[r].astype(np.int8), [0]))
            d = np.diff(line)
            starts = np.flatnonzero(d == 1)
            ends = np.flatnonzero(d == -1)
            runs = set(zip(starts.tolist(), ends.tolist(), strict=True))
        for key in sorted(open_):
            if key not in runs:
                out.append(Rect(open_.pop(key), key[0], r, key[1]))
        for key in sorted(runs):
            open_.setdefault(key, r)
    out.sort(key=lambda q: (q.r0, q.c0))
    return out


def _is_convex(points: tuple[tuple[float, float], ...]) -> bool:
    n = len(points)
    sign = 0
    for i in range(n):
        (ax, ay), (bx, by), (cx, cy) = points[i], points[(i + 1) % n], points[(i + 2) % n]
        cross = (bx - ax) * (cy - by) - (by - ay) * (cx - bx)
        if abs(cross) < 1e-12:
            continue
        s = 1 if cross > 0 else -1
        if sign and s != sign:
            return False
        sign = s
    return True


def heading_angle(heading: int) -> float:
    """Body angle of a heading (x right, y down: east 0, south pi/2, west pi, north -pi/2)."""
    return (heading - 1) * math.pi / 2


@dataclass
class _Robot:
    name: str
    body: pymunk.Body
    shape: pymunk.Circle
    sensor: pymunk.Circle  # query shape, not in the space
    cell: Cell
    heading: int
    tx: float = 0.0  # servo target position and angle
    ty: float = 0.0
    ta: float = 0.0
    origin: Cell = (0, 0)
    target: Cell = (0, 0)
    driving: bool = False  # a forward move in progress, not aborted
    bump_at: float | None = None  # a move the ground truth blocks: the body touches geometry this far in
    ux: float = 0.0  # the direction of the forward move
    uy: float = 0.0
    bumped: bool = False
    bump_proof: bool = False  # the bump was on the geometry, inside the cell driven to (plan.bump_proofs)
    moved: bool = False
    failed: bool = False
    servo: object = None  # the body's velocity_func while it has something to do


@dataclass
class PhysicsStats:
    ticks: int = 0
    physics_steps: int = 0
    sim_time: float = 0.0
    jams: int = 0  # forward moves aborted because they could not finish within the step budget
    unsettled: int = 0  # ticks in which some body did not settle within the step budget
    unsettled_robots: list[str] = field(default_factory=list)

    def figures(self) -> dict:
        """What the report's ``physics`` field holds: the moves that jammed and the ticks that did not
        settle, the two things the physics did that the grid engine never does."""
        return {"jams": self.jams, "unsettled_ticks": self.unsettled,
                "unsettled_robots": sorted(set(self.unsettled_robots), key=robot_order)}


class PhysicsWorld:
    """Robots as pymunk discs among the plan's true geometry (see the module docstring)."""

    def __init__(
        self,
        plan: FloorPlan,
        *,
        diameter_frac: float = BODY_FRACTION,
        speed_cells_per_s: float = 2.0,
        physics_hz: float = 20.0,
        turn_deg_per_s: float = 360.0,
        sensing_margin_frac: float | None = None,
        seed: int = 0,
    ) -> None:
        if not 0.5 <= diameter_frac < 1.0:
            raise ValueError(f"diameter_frac must be in [0.5, 1), got {diameter_frac}")
        wall_gap = (1.0 - diameter_frac) / 2
        body_gap = 1.0 - diameter_frac
        if sensing_margin_frac is None:
            sensing_margin_frac = 0.75 * body_gap
        if not wall_gap < sensing_margin_frac < body_gap:
            raise ValueError(
                f"sensing_margin_frac must lie between the wall gap {wall_gap:g} and the gap between "
                f"neighbours {body_gap:g} (cells), got {sensing_margin_frac}")
        if speed_cells_per_s <= 0 or physics_hz <= 0 or turn_deg_per_s <= 0:
            raise ValueError("speed, turn rate and physics_hz must be positive")
        per_step = speed_cells_per_s / physics_hz
        max_step = min(body_gap, diameter_frac / 4)
        if per_step > max_step * (1 + 1e-9):
            raise ValueError(
                f"{per_step:g} cells per physics step is too far (at most the gap between neighbours "
                f"and a quarter of the diameter, {max_step:g} here, i.e. {max_step * physics_hz:g} cells/s "
                f"at {physics_hz:g} Hz): raise physics_hz or lower the speed")
        self.plan = plan
        self.seed = seed  # the physics draws no random numbers; kept for the run record
        s = float(plan.cell_size)
        self.cell_size = s
        self.radius = diameter_frac * s / 2
        self.sensor_radius = self.radius + sensing_margin_frac * s
        self.dt = 1.0 / physics_hz
        self.vmax = speed_cells_per_s * s
        self.wmax = math.radians(turn_deg_per_s)
        self._cos_switch = math.cos(math.radians(SWITCH_HALF_ARC_DEG))
        nominal = math.ceil(1.0 / per_step) + math.ceil(90.0 / (turn_deg_per_s / physics_hz))
        self.max_steps = MAX_STEP_FACTOR * nominal
        self.stats = PhysicsStats()
        self.space = space = pymunk.Space()
        space.iterations = SOLVER_ITERATIONS
        space.gravity = (0.0, 0.0)
        # a body at rest has no servo running: its velocity is zeroed every step (damping 0), so a
        # push displaces it by at most one step before the contact wakes its servo up
        space.damping = 0.0
        space.sleep_time_threshold = float("inf")
        self._wall_filter = pymunk.ShapeFilter(categories=CAT_WALL, mask=CAT_BODY | CAT_SENSOR)
        self.static_shapes = self._build_static()
        self._fixed: set[pymunk.Shape] = set(self.static_shapes)  # walls and failed robots' bodies
        self._static: frozenset[pymunk.Shape] = frozenset(self.static_shapes)
        # the sensor disc overlaps a shape this deep when the body itself touches it
        self._shell_depth = -(self.sensor_radius - self.radius) + 1e-6 * s
        self._felt = felt_bits(plan).tolist()
        space.add(*self.static_shapes)
        self._robots: dict[str, _Robot] = {}
        self._by_shape: dict[pymunk.Shape, _Robot] = {}
        self._last: dict[str, BodyState] = {}
        self._groups = 0
        self._jostled: set[str] = set()
        space.on_collision(CT_ROBOT, CT_ROBOT, begin=self._touch)

    # -- static geometry -------------------------------------------------------------------------

    def _build_static(self) -> list[pymunk.Shape]:
        plan, s = self.plan, self.cell_size
        sb = self.space.static_body
        shapes: list[pymunk.Shape] = []

        def box(x0: float, y0: float, x1: float, y1: float) -> None:
            shapes.append(pymunk.Poly(sb, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]))

        geo = plan.geometry
        if geo is None:
            for q in blocked_rects(plan.blocked):
                box(q.c0 * s, q.r0 * s, q.c1 * s, q.r1 * s)
            thin = 0.02 * s
            for a, b in sorted(plan.edge_blocked):
                (r0, c0), (r1, c1) = a, b
                if r0 == r1:  # east-west neighbours: wall on the vertical border
                    x = max(c0, c1) * s
                    p, q = (x, r0 * s), (x, (r0 + 1) * s)
                else:
                    y = max(r0, r1) * s
                    p, q = (c0 * s, y), ((c0 + 1) * s, y)
                shapes.append(pymunk.Segment(sb, p, q, thin))
        else:
            for w in geo.walls:
                shapes.append(pymunk.Segment(sb, w.a, w.b, wall_radius(w, s)))
            for poly in geo.polygons:
                pts = tuple((float(x), float(y)) for x, y in poly)
                if _is_convex(pts):
                    shapes.append(pymunk.Poly(sb, pts))
                else:  # its edges, exactly the ground truth's (a convex decomposition would round it)
                    for a, b in zip(pts, pts[1:] + pts[:1], strict=True):
                        shapes.append(pymunk.Segment(sb, a, b, 0.0))
        # a boundary around the grid (and around the geometry when it is larger)
        w, h = plan.cols * s, plan.rows * s
        frames = [(w, h)]
        if geo is not None and (geo.width, geo.height) != (w, h):
            frames.append((max(geo.width, w), max(geo.height, h)))
        for fw, fh in frames:
            box(-s, -s, fw + s, 0.0)
            box(-s, fh, fw + s, fh + s)
            box(-s, 0.0, 0.0, fh)
            box(fw, 0.0, fw + s, fh)
        for sh in shapes:
            sh.friction = 0.0
            sh.elasticity = 0.0
            sh.filter = self._wall_filter
        return shapes

    # -- queries ---------------------------------------------------------------------------------

    def occupied(self) -> dict[str, Cell]:
        return {name: rob.cell for name, rob in self._robots.items()}

    def state(self, robot: str) -> BodyState:
        return self._last[robot]

    def pose(self, robot: str) -> tuple[float, float, float]:
        """The body's exact pose (x, y, angle) in world units (odometry)."""
        b = self._robots[robot].body
        return (float(b.position.x), float(b.position.y), float(b.angle))

    def switches(self, robot: str) -> frozenset[str]:
        """The bumper switches closed right now (front/right/back/left)."""
        rob = self._robots[robot]
        return frozenset(SIDES[i] for i in range(4) if self._pressed(rob)[i])

    def _pressed(self, rob: _Robot, bodies_only: bool = False) -> list[bool]:
        """Switches front, right, back, left, and whether the body's own shell presses against
        fixed geometry ahead (a wall or failed robot it cannot slide past: a bump even off the front
        switch's arc, e.g. a corner grazing the shoulder)."""
        sensor = rob.sensor
        sensor.cache_bb()
        out = [False, False, False, False, False]
        hits = self.space.shape_query(sensor)
        if not hits:
            return out
        body = rob.body
        a = body.angle
        cx, cy = body.position
        fx, fy = math.cos(a), math.sin(a)  # front; right is (-fy, fx) with y down
        cs = self._cos_switch
        static = self._static
        for info in hits:
            if bodies_only and info.shape in static:
                continue
            # the direction from the body's centre to the touched point (the reported normal is
            # unreliable when the disc's centre lines up with a polygon's vertex)
            cps = info.contact_point_set
            q = cps.points[0].point_b
            nx, ny = q.x - cx, q.y - cy
            d = math.hypot(nx, ny)
            if d > 1e-9:
                nx, ny = nx / d, ny / d
            else:
                nx, ny = cps.normal
            f = nx * fx + ny * fy
            r = -nx * fy + ny * fx
            if f >= cs:
                out[0] = True
            if r >= cs:
                out[1] = True
            if -f >= cs:
                out[2] = True
            if -r >= cs:
                out[3] = True
            if f > SHELL_AHEAD_COS and info.shape in self._fixed and cps.points[0].distance <= self._shell_depth:
                out[4] = True
        return out

    def _contacts(self, rob: _Robot) -> frozenset[str]:
        """What the robot at rest feels: fixed geometry from the ground truth (bodies at rest are never
        within the bumper's reach)."""
        return sides_felt(self._felt[rob.cell[0]][rob.cell[1]], rob.heading)

    # -- membership ------------------------------------------------------------------------------

    def add_robot(self, robot: str, cell: Cell, heading: int) -> BodyState:
        if robot in self._robots:
            raise ValueError(f"robot {robot} already has a body")
        cell = (int(cell[0]), int(cell[1]))
        if not self.plan.is_free(cell):
            raise ValueError(f"cell {list(cell)} is blocked or outside the map")
        for other, rob in self._robots.items():
            if rob.cell == cell:
                raise ValueError(f"cell {list(cell)} is occupied by robot {other}")
        heading %= 4
        self._groups += 1
        mass = 1.0
        body = pymunk.Body(mass, pymunk.moment_for_circle(mass, 0.0, self.radius))
        x, y = self.plan.centre(cell)
        body.position = (x, y)
        body.angle = heading_angle(heading)
        shape = pymunk.Circle(body, self.radius)
        shape.friction = 0.0
        shape.elasticity = 0.0
        shape.collision_type = CT_ROBOT
        shape.filter = pymunk.ShapeFilter(group=self._groups, categories=CAT_BODY,
                                          mask=CAT_WALL | CAT_BODY | CAT_SENSOR)
        sensor = pymunk.Circle(body, self.sensor_radius)
        sensor.sensor = True
        sensor.filter = pymunk.ShapeFilter(group=self._groups, categories=CAT_SENSOR, mask=CAT_WALL | CAT_BODY)
        rob = _Robot(robot, body, shape, sensor, cell, heading, tx=x, ty=y, ta=body.angle,
                     origin=cell, target=cell)
        rob.servo = self._servo(rob)
        self.space.add(body, shape)
        self._robots[robot] = rob
        self._by_shape[shape] = rob
        st = BodyState(cell, heading, self._contacts(rob))
        self._last[robot] = st
        return st

    def fail_robot(self, robot: str) -> None:
        rob = self._robots.get(robot)
        if rob is None or rob.failed:
            return
        rob.failed = True
        rob.driving = False
        b = rob.body
        b.velocity = (0.0, 0.0)
        b.angular_velocity = 0.0
        b.velocity_func = pymunk.Body.update_velocity
        b.body_type = pymunk.Body.STATIC
        self._fixed.add(rob.shape)
        self.space.reindex_shapes_for_body(b)

    # -- the controller --------------------------------------------------------------------------

    def _servo(self, rob: _Robot):
        """A velocity servo towards the robot's target pose (run as the body's ``velocity_func``).

        pymunk calls it after collision detection and before the contact solver, so the solver
        corrects whatever it asks for: the robot is driven, never teleported.
        """
        vmax, wmax = self.vmax, self.wmax

        def velocity(body: pymunk.Body, gravity, damping, dt: float) -> None:
            p = body.position
            dx, dy = rob.tx - p.x, rob.ty - p.y
            d = math.hypot(dx, dy)
            k = vmax / d if d > vmax * dt else 1.0 / dt
            body.velocity = (dx * k, dy * k)
            w = (rob.ta - body.angle) / dt
            body.angular_velocity = wmax if w > wmax else (-wmax if w < -wmax else w)

        return velocity

    def _touch(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        """Two bodies touched: both run their servos until they are back on their targets."""
        for shape in arbiter.shapes:
            rob = self._by_shape.get(shape)
            if rob is not None and not rob.failed:
                self._jostled.add(rob.name)

    def _settled(self, rob: _Robot) -> bool:
        p = rob.body.position
        tol = SETTLE_TOL * self.cell_size
        return abs(rob.tx - p.x) <= tol and abs(rob.ty - p.y) <= tol and abs(rob.ta - rob.body.angle) <= SETTLE_TOL

    def _wake(self, rob: _Robot, active: dict[str, _Robot]) -> None:
        if rob.name not in active:
            active[rob.name] = rob
            rob.body.velocity_func = rob.servo

    def _rest(self, rob: _Robot) -> None:
        b = rob.body
        b.velocity_func = pymunk.Body.update_velocity
        b.velocity = (0.0, 0.0)
        b.angular_velocity = 0.0

    def _abort(self, rob: _Robot, into: dict[Cell, list[_Robot]], active: dict[str, _Robot]) -> None:
        """Front bump: cut the motors, head back to the centre of the cell the robot left; and so does
        every follower that already reached that cell (a robot follows another only if that robot's
        move succeeds: in a long train the last ones arrive before the bump in front reaches them, and
        left there two bodies ended the tick on one cell)."""
        self._abort_one(rob)
        back = [rob]
        while back:
            leader = back.pop()
            for f in into.get(leader.origin, ()):
                if f.moved and not f.bumped:
                    f.moved = False
                    self._abort_one(f)
                    self._wake(f, active)
                    back.append(f)

    def _abort_one(self, rob: _Robot) -> None:
        rob.driving = False
        rob.bump_proof = rob.bump_at is not None and (rob.origin, rob.heading) in self.plan.bump_proofs
        rob.bump_at = None
        rob.bumped = True
        rob.body.velocity = (0.0, 0.0)  # stopping can never push a body through anything
        rob.tx, rob.ty = self.plan.centre(rob.origin)
        rob.target = rob.origin

    # -- one tick --------------------------------------------------------------------------------

    def step(self, actions: Mapping[str, Action]) -> dict[str, BodyState]:
        robots = self._robots
        acting = sorted(r for r in actions if r in robots and not robots[r].failed)
        active: dict[str, _Robot] = {}
        drivers: list[_Robot] = []
        for name in acting:
            rob = robots[name]
            rob.bumped = rob.moved = rob.driving = rob.bump_proof = False
            rob.origin = rob.target = rob.cell
            action = actions[name]
            if action == Action.FORWARD:
                dr, dc = STEPS[rob.heading]
                rob.target = (rob.cell[0] + dr, rob.cell[1] + dc)
                rob.tx, rob.ty = self.plan.centre(rob.target)
                rob.ux, rob.uy = float(dc), float(dr)
                rob.bump_at = None
                if not self.plan.can_move(rob.cell, rob.target):
                    # drive to where the body first touches the geometry, no further
                    rob.bump_at = self.plan.bump_travel.get((rob.cell, rob.heading), 0.0)
                    ox, oy = self.plan.centre(rob.cell)
                    rob.tx, rob.ty = ox + rob.ux * rob.bump_at, oy + rob.uy * rob.bump_at
                rob.driving = True
                drivers.append(rob)
            elif action == Action.LEFT:
                rob.heading = (rob.heading + 3) % 4
                rob.ta -= math.pi / 2
            elif action == Action.RIGHT:
                rob.heading = (rob.heading + 1) % 4
                rob.ta += math.pi / 2
            else:
                continue
            self._wake(rob, active)
        # who drives into each cell a robot may leave: a follower that arrived before the robot ahead
        # bumped goes back too (``_abort``)
        into: dict[Cell, list[_Robot]] = {}
        leaving: dict[Cell, _Robot] = {}
        for rob in drivers:
            leaving[rob.origin] = rob
            if rob.bump_at is None:
                into.setdefault(rob.target, []).append(rob)
        steps = 0
        budget = self.max_steps
        tol = SETTLE_TOL * self.cell_size
        jostled = self._jostled
        jostled.clear()
        while True:
            for rob in drivers:
                if not rob.driving:
                    continue
                p = rob.body.position
                if rob.bump_at is not None:  # blocked by fixed geometry: drive until the body touches
                    ox, oy = self.plan.centre(rob.origin)
                    if (p.x - ox) * rob.ux + (p.y - oy) * rob.uy >= rob.bump_at - tol:
                        self._abort(rob, into, active)
                        continue
                    sw = self._pressed(rob)
                    if sw[0] or sw[4]:
                        self._abort(rob, into, active)
                elif abs(rob.tx - p.x) <= tol and abs(rob.ty - p.y) <= tol:
                    ahead = leaving.get(rob.target)
                    if ahead is not None and ahead.bumped:  # the robot it follows goes back there
                        self._abort(rob, into, active)
                        continue
                    rob.driving = False
                    rob.moved = True
                else:
                    sw = self._pressed(rob, bodies_only=True)
                    if sw[0] or sw[4]:
                        self._abort(rob, into, active)
            for name in sorted(jostled):
                self._wake(robots[name], active)
            jostled.clear()
            for name in sorted(active):
                rob = active[name]
                if not rob.driving and self._settled(rob):
                    self._rest(rob)
                    del active[name]
            if not active:
                break
            if steps >= budget:
                stuck = sorted(active)
                if any(active[n].driving for n in stuck) and budget == self.max_steps:
                    for n in stuck:  # a move that cannot finish is a bump (a jam, not a wall)
                        if active[n].driving:
                            self.stats.jams += 1
                            self._abort(active[n], into, active)
                    budget += self.max_steps
                    continue
                self.stats.unsettled += 1
                self.stats.unsettled_robots.extend(stuck)
                for n in stuck:
                    self._rest(active[n])
                break
            self.space.step(self.dt)
            steps += 1
        self.stats.ticks += 1
        self.stats.physics_steps += steps
        self.stats.sim_time += steps * self.dt
        # snap residuals so the next tick starts from exact centres and right angles
        s = self.cell_size
        for name in sorted(robots):
            rob = robots[name]
            if rob.failed:
                continue
            b = rob.body
            p = b.position
            cell = (int(math.floor(p.y / s)), int(math.floor(p.x / s)))
            heading = (round(b.angle / (math.pi / 2)) + 1) % 4
            x, y = self.plan.centre(cell)
            a = heading_angle(heading)
            rob.cell, rob.heading, rob.driving = cell, heading, False
            if (x, y) != (p.x, p.y) or a != b.angle:
                b.position = (x, y)
                b.angle = a
                self.space.reindex_shapes_for_body(b)
            rob.tx, rob.ty, rob.ta = x, y, a
        result: dict[str, BodyState] = {}
        for name in acting:
            rob = robots[name]
            moved = rob.moved and rob.cell != rob.origin
            st = BodyState(rob.cell, rob.heading, self._contacts(rob), bumped=rob.bumped, moved=moved,
                           bump_proof=rob.bump_proof)
            self._last[name] = st
            result[name] = st
        return result
