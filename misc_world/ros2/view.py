"""The ROS 2 view of a run as pure state: what the run did (robots' observations, the shared map, the
world's progress and report) in, serialised ROS 2 messages out.  No Zenoh, no files; the caller
passes the wall time, the stamps are the run's clock, and ``clock`` only meters what frames cost.

Topics (namespace ``ns``, default ``/misc``):

| topic | type | when |
|---|---|---|
| ``ns/map`` | ``nav_msgs/msg/OccupancyGrid`` | at most ``map_rate`` per second while it changes (and less when building the map and path messages would take more than ``budget``, 5 %, of the time: they grow with the map and the run), and at the end |
| ``ns/robot_<id>/pose`` | ``geometry_msgs/msg/PoseStamped`` | at most ``rate`` per second per robot that moved, and at the end (``every_tick``: also every tick it moved, kept for a recording) |
| ``ns/robot_<id>/path`` | ``nav_msgs/msg/Path`` | with the map, for robots whose path grew, and at the end (the report's paths) |
| ``ns/coverage`` | ``std_msgs/msg/Float64MultiArray`` | ``[coverage, repetition]`` (covered / coverable cells; repeated moves / moves, as the report's ``repetition_rate``) at most ``rate`` per second while it changes, and at the end (the report's figures) |

Stamps are the run's clock: tick x ``TICK_SECONDS`` (0.5 s), so a recording replays at the run's
simulated pace whatever the wall time.  Positions are cell centres (``msgs.Geometry``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from misc_world.ros2 import msgs, rmw

TICK_SECONDS = 0.5  # misc_world.core.world.TICK_SECONDS (a test checks; not imported: the view needs no world core)


@dataclass(frozen=True)
class Out:
    """One message to publish / record."""

    topic: str
    ros_type: str
    data: bytes
    stamp_ns: int


@dataclass
class RobotView:
    tick: int = -1
    cell: tuple[int, int] | None = None
    heading: int = 0
    path: list[tuple[int, int]] = field(default_factory=list)
    path_ticks: list[int] = field(default_factory=list)  # the tick each path cell was reached
    path_poses: list = field(default_factory=list)  # PoseStamped of path[:n], built once each
    start_heading: int | None = None
    pose_dirty: bool = False
    path_dirty: bool = False


class Topics:
    """The view's topic names under one namespace, and each one's type and QoS."""

    def __init__(self, namespace: str = "/misc") -> None:
        self.namespace = rmw.check_namespace(namespace)
        self.map = rmw.join(self.namespace, "map")
        self.coverage = rmw.join(self.namespace, "coverage")

    def pose(self, robot: str) -> str:
        return rmw.join(self.namespace, rmw.robot_token(robot), "pose")

    def path(self, robot: str) -> str:
        return rmw.join(self.namespace, rmw.robot_token(robot), "path")

    def qos(self, topic: str) -> rmw.Qos:
        """The map is transient local, depth 1 (like a map server: a late subscriber gets the last map);
        everything else volatile, depth 10."""
        if topic == self.map:
            return rmw.Qos(durability=rmw.TRANSIENT_LOCAL, depth=1)
        return rmw.Qos(depth=10)


class RunView:
    """See the module docstring.  Feed it with :meth:`observe`, :meth:`progress` and the map grid;
    take messages from :meth:`frame` (throttled) and :meth:`finish` (everything, once)."""

    def __init__(self, ros: msgs.Ros, geo: msgs.Geometry, topics: Topics, *, rate: float = 10.0,
                 map_rate: float = 2.0, every_tick: bool = False, budget: float = 0.05,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        if rate <= 0 or map_rate <= 0 or not 0 < budget <= 1:
            raise ValueError("rates must be positive, the budget in (0, 1]")
        self.budget = budget
        self.clock = clock
        self.ros = ros
        self.geo = geo
        self.topics = topics
        self.pose_period = 1.0 / rate
        self.map_period = 1.0 / map_rate
        self.every_tick = every_tick
        self.tick_poses: list[tuple[str, int, tuple[int, int], int]] = []  # every_tick: not serialised yet
        self.robots: dict[str, RobotView] = {}
        self.tick = 0
        self.coverage: tuple[float, float] | None = None
        self.covered_fraction: float | None = None  # the world's covered / coverable (progress)
        self.moves = 0  # cell-to-cell steps seen in the observations
        self.repeated = 0  # of which into a cell some robot had stood on already
        self._visited: set[tuple[int, int]] = set()
        self._coverage_sent: tuple[float, float] | None = None
        self._map_sent = None  # the grid version last sent
        self._next_pose = 0.0
        self._next_map = 0.0
        self.finished = False

    @property
    def stamp(self) -> int:
        return msgs.stamp_ns(self.tick * TICK_SECONDS)

    # -- input ----------------------------------------------------------------------------------

    def observe(self, robot: str, tick: int, cell, heading: int) -> None:
        """A robot's observation (its cell and heading at the start of ``tick``).  With ``every_tick``
        (recordings) the pose of every tick it moved or turned is kept, to be serialised later by
        :meth:`take_tick_poses` (after the run: no CPU taken from it meanwhile)."""
        rv = self.robots.get(robot)
        if rv is None:
            rv = self.robots[robot] = RobotView()
        if tick <= rv.tick:
            return  # a re-sent observation
        cell = (int(cell[0]), int(cell[1]))
        rv.tick = tick
        self.tick = max(self.tick, tick)
        moved = cell != rv.cell or heading != rv.heading
        if rv.start_heading is None:
            rv.start_heading = int(heading)
        if not rv.path or rv.path[-1] != cell:
            if rv.path:
                self.moves += 1
                self.repeated += cell in self._visited
            self._visited.add(cell)
            rv.path.append(cell)
            rv.path_ticks.append(tick)
            rv.path_dirty = True
        rv.cell, rv.heading = cell, int(heading)
        if moved:
            rv.pose_dirty = True
        if self.every_tick and moved:
            self.tick_poses.append((robot, tick, cell, rv.heading))

    def take_tick_poses(self) -> list[Out]:
        """The poses kept by :meth:`observe` (``every_tick``), serialised, in tick order; then forgets them."""
        out = []
        for robot, tick, cell, heading in self.tick_poses:
            stamp = msgs.stamp_ns(tick * TICK_SECONDS)
            x, y = self.geo.xy(cell)
            msg = self.ros.pose_stamped(stamp, x, y, msgs.yaw_of(heading))
            out.append(Out(self.topics.pose(robot), msgs.POSE, self.ros.serialize(msg, msgs.POSE), stamp))
        self.tick_poses = []
        return out

    def progress(self, tick: int, covered: int, coverable: int, total_moves: int = 0) -> None:
        """The world's progress: coverage = covered / coverable; repetition = repeated moves / moves,
        counted from the observations (as the world's recorder counts them; a view that joined late
        counts the moves it saw)."""
        self.tick = max(self.tick, int(tick))
        if coverable > 0:
            self.covered_fraction = covered / coverable
        self._update_coverage()

    def _update_coverage(self) -> None:
        if self.covered_fraction is not None:
            self.coverage = (self.covered_fraction, self.repeated / self.moves if self.moves else 0.0)

    # -- output ---------------------------------------------------------------------------------

    def frame(self, now: float, grid: np.ndarray | None = None, version=None) -> list[Out]:
        """Messages due at wall time ``now`` (seconds, any monotonic clock).  ``grid`` is the shared
        map and ``version`` anything that changes when it does (the replica's version vector)."""
        out: list[Out] = []
        if now >= self._next_pose:
            self._next_pose = now + self.pose_period
            for rid, rv in sorted(self.robots.items()):
                if rv.pose_dirty and rv.cell is not None:
                    out.append(self._pose(rid, rv, self.stamp))
                    rv.pose_dirty = False
            self._update_coverage()
            out += self._coverage()
        if now >= self._next_map:
            t0 = self.clock()
            if grid is not None and version != self._map_sent:
                self._map_sent = version
                out.append(self._map(grid))
            for rid, rv in sorted(self.robots.items()):
                if rv.path_dirty:
                    out.append(self._path(rid, rv))
                    rv.path_dirty = False
            # the map and the paths grow with the run: their frames take at most ``budget`` of the time
            self._next_map = now + max(self.map_period, (self.clock() - t0) / self.budget)
        return out

    def finish(self, grid: np.ndarray | None, report: dict | None = None) -> list[Out]:
        """Everything, once, at the end of the run: the final map, every robot's pose and path (the
        report's paths and coverage figures when there is a report: they are the world's own)."""
        self.finished = True
        if report:
            self.tick = max(self.tick, int(report.get("ticks") or 0))
            n = int(report.get("coverable_cells") or 0)
            if n:
                self.coverage = (float(report.get("covered_cells") or 0) / n, float(report.get("repetition_rate") or 0.0))
            for rid, info in (report.get("robots") or {}).items():
                path = [tuple(int(v) for v in c) for c in info.get("path") or ()]
                rv = self.robots.setdefault(str(rid), RobotView())
                if path:
                    n = len(rv.path_poses)
                    if path[:n] != rv.path[:n]:  # not the path seen: rebuild its poses
                        rv.path_poses, rv.path_ticks = [], []
                    rv.path = path
                    if rv.cell != path[-1]:
                        rv.cell = path[-1]
        out: list[Out] = []
        if grid is not None:
            out.append(self._map(grid))
        stamp = self.stamp
        for rid, rv in sorted(self.robots.items()):
            if rv.cell is not None:
                out.append(self._pose(rid, rv, stamp))
            if rv.path:
                out.append(self._path(rid, rv))
            rv.pose_dirty = rv.path_dirty = False
        self._coverage_sent = None
        out += self._coverage()
        return out

    # -- messages -------------------------------------------------------------------------------

    def _pose(self, rid: str, rv: RobotView, stamp: int) -> Out:
        x, y = self.geo.xy(rv.cell)
        msg = self.ros.pose_stamped(stamp, x, y, msgs.yaw_of(rv.heading))
        return Out(self.topics.pose(rid), msgs.POSE, self.ros.serialize(msg, msgs.POSE), stamp)

    def _path(self, rid: str, rv: RobotView) -> Out:
        """The robot's path: one pose per cell, stamped with the tick it got there (the message's stamp
        where unknown), facing the way it came in (the first: its start heading, else the way out).
        Each pose is built once; a message only wraps the list."""
        stamp = self.stamp
        cells = rv.path
        for i in range(len(rv.path_poses), len(cells)):
            if i > 0:
                yaw = msgs.step_yaw(cells[i - 1], cells[i])
            elif rv.start_heading is not None:
                yaw = msgs.yaw_of(rv.start_heading)
            else:
                yaw = msgs.step_yaw(cells[0], cells[1]) if len(cells) > 1 else 0.0
            t = msgs.stamp_ns(rv.path_ticks[i] * TICK_SECONDS) if i < len(rv.path_ticks) else stamp
            x, y = self.geo.xy(cells[i])
            rv.path_poses.append(self.ros.pose_stamped(t, x, y, yaw))
        msg = self.ros.Path(header=self.ros.header(stamp), poses=rv.path_poses)
        return Out(self.topics.path(rid), msgs.PATH, self.ros.serialize(msg, msgs.PATH), stamp)

    def _map(self, grid: np.ndarray) -> Out:
        stamp = self.stamp
        msg = self.ros.occupancy_grid(stamp, self.geo, grid)
        return Out(self.topics.map, msgs.MAP, self.ros.serialize(msg, msgs.MAP), stamp)

    def _coverage(self) -> list[Out]:
        if self.coverage is None or self.coverage == self._coverage_sent:
            return []
        self._coverage_sent = self.coverage
        msg = self.ros.coverage(*self.coverage)
        return [Out(self.topics.coverage, msgs.COVERAGE, self.ros.serialize(msg, msgs.COVERAGE), self.stamp)]
