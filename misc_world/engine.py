"""The body-simulation interface shared by the exact grid engine and the pymunk physics world.

An engine owns robots' bodies only: where they are, which way they face, what their bumpers feel.
It never decides where a robot goes.  One ``step`` runs one tick: every listed robot performs one
motion primitive (forward one cell, turn left, turn right, wait) at the same time.

Move rules (the grid engine follows what the physics does):
- a forward move into a blocked cell, across a blocked edge, or into a cell a body occupies and
  does not leave, is aborted by a front bump: the robot stays in (returns to) its cell;
- two robots entering the same cell in one tick both bump;
- a robot may follow another into the cell it leaves only moving in the same direction as that
  robot (and only if that robot's move succeeds); crossing, perpendicular and head-on moves bump;
- failed robots' bodies are static obstacles that never move.

At rest, ``contacts`` are the sides (front/right/back/left, relative to the heading) whose
neighbouring cell is blocked or whose edge is blocked: the bumper ring feels a wall bordering the
cell.  Other robots at rest one cell away are not felt (there is a gap between bodies).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

from misc_mapstore.frozen import fast_init
from misc_mapstore.lattice import Cell
from misc_mapstore.messages import Action


@fast_init
@dataclass(frozen=True, slots=True)
class BodyState:
    cell: Cell
    heading: int
    contacts: frozenset[str]
    bumped: bool = False  # the last forward move was aborted by a front bump
    moved: bool = False  # the last action moved the robot to a new cell


class Engine(Protocol):
    def add_robot(self, robot: str, cell: Cell, heading: int) -> BodyState:
        """Place a body; raise ValueError (with a reason) for a blocked or occupied cell."""
        ...

    def fail_robot(self, robot: str) -> None:
        """The robot stops forever where it is; its body stays as a static obstacle."""
        ...

    def step(self, actions: Mapping[str, Action]) -> dict[str, BodyState]:
        """Run one tick; return the new state of every robot that acted."""
        ...

    def state(self, robot: str) -> BodyState: ...

    def occupied(self) -> dict[str, Cell]:
        """Cell of every body (live or failed)."""
        ...
