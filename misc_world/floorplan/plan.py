"""The floor-plan data model every part shares (parsers live in ``misc_world.floorplan``).

World coordinates: x to the right, y downwards, origin at the top-left corner of the grid; cell
``(r, c)`` spans ``[c*s, (c+1)*s] x [r*s, (r+1)*s]`` for cell size ``s``, its centre at
``((c + 0.5) * s, (r + 0.5) * s)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from misc_mapstore.protocol.cells import Cell

Point = tuple[float, float]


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
    """

    name: str
    blocked: np.ndarray
    cell_size: float
    starts: dict[str, Cell] = field(default_factory=dict)
    edge_blocked: frozenset[tuple[Cell, Cell]] = frozenset()
    geometry: Geometry | None = None
    source: str = ""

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

    def centre(self, cell: Cell) -> Point:
        s = self.cell_size
        return ((cell[1] + 0.5) * s, (cell[0] + 0.5) * s)
