"""The floor-plan data model every part shares (parsers live in ``misc_world.floorplan``).

World coordinates: x to the right, y downwards, origin at the top-left corner of the grid; cell
``(r, c)`` spans ``[c*s, (c+1)*s] x [r*s, (r+1)*s]`` for cell size ``s``, its centre at
``((c + 0.5) * s, (r + 0.5) * s)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from misc_mapstore.protocol.cells import STEPS, Cell

Point = tuple[float, float]

# The robot model every engine and the ground truth share (in cells of the plan):
BODY_FRACTION = 0.9  # the body's diameter over the cell's side: ``--robot-diameter`` D gives cells of D / 0.9
BUMPER_TRAVEL = 0.075  # a robot at rest feels fixed geometry it would touch within this much travel
TOUCH_EPS = 1e-6  # touching (within this, in cells) counts as overlap
N, E, S, W = 0, 1, 2, 3  # absolute directions (the order of ``STEPS``)


def cell_size_for(robot_diameter: float) -> float:
    """The side of the cells for a robot of this diameter: the body plus the clearance between bodies at
    rest in neighbouring cells (``1 - BODY_FRACTION`` of a cell, more than the bumper's travel, so robots
    at rest never feel each other)."""
    return float(robot_diameter) / BODY_FRACTION


DEFAULT_CELL_SIZE = 20.0  # the cells of the default robot, of diameter 18


def cell_size_of(robot_diameter: float | None) -> float:
    """The cell size for ``--robot-diameter`` (None, not given: the default robot's cells)."""
    return DEFAULT_CELL_SIZE if robot_diameter is None else cell_size_for(robot_diameter)


def robot_diameter_for(cell_size: float) -> float:
    return float(cell_size) * BODY_FRACTION


@dataclass(frozen=True)
class Wall:
    """A straight wall from ``a`` to ``b`` with a thickness, in world units."""

    a: Point
    b: Point
    thickness: float


@dataclass(frozen=True)
class Geometry:
    """The true geometry of a geometric floor plan, kept for the physics."""

    width: float
    height: float
    walls: tuple[Wall, ...] = ()
    polygons: tuple[tuple[Point, ...], ...] = ()


@dataclass
class FloorPlan:
    """A floor plan rasterised to cells of the robot's diameter.

    ``blocked[r, c]`` is True where a robot cannot stand.  ``edge_blocked`` holds pairs of free,
    4-adjacent cells a robot cannot drive between (a thin wall on their border); each pair is stored
    once, smaller cell first.  ``starts`` maps robot ids ("1".."9") to the cells the map marks.
    ``geometry`` is the true geometry of a geometric plan (None for ASCII and ROS maps, whose
    blocked cells are the geometry).

    The ground truth of a geometric plan (``misc_world.floorplan.geometric.robot_truth``) is computed
    once from the geometry for the robot's body (diameter ``BODY_FRACTION`` cells): a cell is free where
    the body centred on it touches no geometry; a move between 4-adjacent free cells is possible where the
    body swept from centre to centre touches none (so a move is possible both ways or neither).
    ``felt[r, c]`` has bit ``d`` (N, E, S, W) set where a robot at rest on the cell feels fixed geometry
    in direction ``d`` (it would touch it within ``BUMPER_TRAVEL`` of a cell); a blocked move it does not
    feel is found by driving into it: a bump at ``bump_travel[(cell, d)]`` (world units) and a return;
    ``bump_proofs`` holds the bumps whose point of contact lies inside the body's disc at the destination
    (that cell is blocked, and the robot knows it from where its bumper was pressed).
    ``felt`` is None where every blocked move is felt (ASCII and ROS maps: the walls are cell borders).
    ``notes`` are lines a program loading the plan shows its user (a ROS map whose whole-pixel cells make
    the body differ from the diameter asked for).
    """

    name: str
    blocked: np.ndarray
    cell_size: float
    starts: dict[str, Cell] = field(default_factory=dict)
    edge_blocked: frozenset[tuple[Cell, Cell]] = frozenset()
    geometry: Geometry | None = None
    source: str = ""
    felt: np.ndarray | None = None
    bump_travel: dict[tuple[Cell, int], float] = field(default_factory=dict)
    bump_proofs: frozenset[tuple[Cell, int]] = frozenset()
    notes: tuple[str, ...] = ()

    @property
    def rows(self) -> int:
        return int(self.blocked.shape[0])

    @property
    def cols(self) -> int:
        return int(self.blocked.shape[1])

    def in_bounds(self, cell: Cell) -> bool:
        return 0 <= cell[0] < self.rows and 0 <= cell[1] < self.cols

    def is_free(self, cell: Cell) -> bool:
        return self.in_bounds(cell) and not bool(self.blocked[cell])

    def can_move(self, a: Cell, b: Cell) -> bool:
        """True when a robot can drive from the centre of ``a`` to the centre of 4-adjacent ``b``."""
        if not (self.is_free(a) and self.is_free(b)):
            return False
        if not self.edge_blocked:
            return True
        return ((a, b) if a < b else (b, a)) not in self.edge_blocked

    @property
    def robot_diameter(self) -> float:
        return robot_diameter_for(self.cell_size)

    def feels(self, cell: Cell, direction: int) -> bool:
        """True when a robot at rest on free ``cell`` feels fixed geometry in absolute ``direction``."""
        if self.felt is not None:
            return bool(int(self.felt[cell]) >> direction & 1)
        dr, dc = STEPS[direction]
        return not self.can_move(cell, (cell[0] + dr, cell[1] + dc))

    def centre(self, cell: Cell) -> Point:
        s = self.cell_size
        return ((cell[1] + 0.5) * s, (cell[0] + 0.5) * s)
