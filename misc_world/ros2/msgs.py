"""ROS 2 messages of a run, built and serialised with ``rosbags`` (CDR and RIHS01 type hashes without a
ROS installation).  Pure: no Zenoh, no files.

Frame ``map`` (REP 105), metres, x right and y up, z = 0.  The grid's bottom-left corner is the
origin: cell ``(row, col)`` (row 0 the top line of the plan) has its centre at
``((col + 0.5) * res, (rows - row - 0.5) * res)`` for ``res`` metres per cell.  Headings: north (row - 1)
is +y (yaw pi/2), east +x (yaw 0), south yaw -pi/2, west yaw pi.

``nav_msgs/msg/OccupancyGrid`` values (0..100 = occupancy probability in percent, -1 unknown), chosen so
that RViz and Nav2 read planned and covered cells as free (below the usual free threshold, 25) and
still tell them apart::

    UNKNOWN  -> -1     (nobody knows the cell yet)
    PLANNED  -> 20     (free: a robot planned to cover it; light grey)
    COVERED  ->  0     (free: a robot stood on it; white)
    OBSTACLE -> 100    (a bump said blocked; black)

``data`` is row-major from the origin (bottom row of the plan first), as OccupancyGrid wants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from misc_mapstore.protocol.lattice import COVERED, OBSTACLE, PLANNED, UNKNOWN
from misc_world.ros2 import rmw

OCCUPANCY = {UNKNOWN: -1, PLANNED: 20, COVERED: 0, OBSTACLE: 100}
MAP = "nav_msgs/msg/OccupancyGrid"
POSE = "geometry_msgs/msg/PoseStamped"
PATH = "nav_msgs/msg/Path"
COVERAGE = "std_msgs/msg/Float64MultiArray"
COVERAGE_LABEL = "coverage,repetition"  # data[0] covered / coverable, data[1] repeated moves / moves
FRAME_ID = "map"
TYPES = (MAP, POSE, PATH, COVERAGE)

_LUT = np.full(256, -1, dtype=np.int8)
for _state, _value in OCCUPANCY.items():
    _LUT[_state] = _value


def occupancy(grid: np.ndarray) -> np.ndarray:
    """OccupancyGrid ``data`` (int8, bottom row first) of a lattice grid (rows x cols, top row first)."""
    g = np.asarray(grid, dtype=np.uint8)
    return _LUT[g[::-1]].ravel()


def yaw_of(heading: int) -> float:
    return (1 - int(heading)) * math.pi / 2


def stamp_ns(sim_time: float) -> int:
    return int(round(float(sim_time) * 1e9))


@dataclass(frozen=True)
class Geometry:
    """Grid size and metres per cell of the run's map (see the module docstring)."""

    rows: int
    cols: int
    resolution: float

    def xy(self, cell) -> tuple[float, float]:
        r, c = cell
        return ((c + 0.5) * self.resolution, (self.rows - r - 0.5) * self.resolution)


class Ros:
    """Message classes, serialisation and type hashes of one ROS 2 distribution (``jazzy`` or
    ``humble``), from rosbags' typestore."""

    def __init__(self, distro: str = "jazzy") -> None:
        from rosbags.typesys import Stores, get_typestore

        if distro not in rmw.DISTROS:
            raise ValueError(f"ROS distro must be one of {', '.join(rmw.DISTROS)}, got {distro!r}")
        self.distro = distro
        self.store = get_typestore(Stores.ROS2_JAZZY if distro == "jazzy" else Stores.ROS2_HUMBLE)
        t = self.store.types
        self.Time = t["builtin_interfaces/msg/Time"]
        self.Header = t["std_msgs/msg/Header"]
        self.Point = t["geometry_msgs/msg/Point"]
        self.Quaternion = t["geometry_msgs/msg/Quaternion"]
        self.Pose = t["geometry_msgs/msg/Pose"]
        self.PoseStamped = t[POSE]
        self.Path = t[PATH]
        self.MapMetaData = t["nav_msgs/msg/MapMetaData"]
        self.OccupancyGrid = t[MAP]
        self.Float64MultiArray = t[COVERAGE]
        self.Layout = t["std_msgs/msg/MultiArrayLayout"]
        self.Dim = t["std_msgs/msg/MultiArrayDimension"]

    @cached_property
    def rihs01(self) -> dict[str, str]:
        """RIHS01 hash of each published type (rosbags computes it from the message definitions)."""
        return {ty: self.store.hash_rihs01(ty) for ty in TYPES}

    def key_hash(self, ros_type: str) -> str:
        """The type hash in rmw_zenoh's key expressions: RIHS01 on Jazzy, the placeholder on Humble."""
        return self.rihs01[ros_type] if self.distro == "jazzy" else rmw.HUMBLE_TYPE_HASH

    def serialize(self, msg, ros_type: str) -> bytes:
        return bytes(self.store.serialize_cdr(msg, ros_type))

    def deserialize(self, data: bytes, ros_type: str):
        return self.store.deserialize_cdr(data, ros_type)

    # -- builders -------------------------------------------------------------------------------

    def header(self, ns: int) -> object:
        return self.Header(stamp=self.Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
                           frame_id=FRAME_ID)

    def pose(self, x: float, y: float, yaw: float) -> object:
        return self.Pose(position=self.Point(x=float(x), y=float(y), z=0.0),
                         orientation=self.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))

    def pose_stamped(self, ns: int, x: float, y: float, yaw: float) -> object:
        return self.PoseStamped(header=self.header(ns), pose=self.pose(x, y, yaw))

    def occupancy_grid(self, ns: int, geo: Geometry, grid: np.ndarray, load_ns: int = 0) -> object:
        info = self.MapMetaData(
            map_load_time=self.header(load_ns).stamp, resolution=float(geo.resolution),
            width=geo.cols, height=geo.rows, origin=self.pose(0.0, 0.0, 0.0))
        return self.OccupancyGrid(header=self.header(ns), info=info, data=occupancy(grid))

    def coverage(self, coverage: float, repetition: float) -> object:
        layout = self.Layout(dim=[self.Dim(label=COVERAGE_LABEL, size=2, stride=2)], data_offset=0)
        return self.Float64MultiArray(layout=layout, data=np.array([coverage, repetition], dtype=np.float64))


def step_yaw(a, b) -> float:
    """The yaw of a step from cell ``a`` to cell ``b`` (rows grow downwards, y upwards)."""
    dr, dc = b[0] - a[0], b[1] - a[1]
    if (dr, dc) == (0, 0):
        return 0.0
    return math.atan2(-dr, dc)
