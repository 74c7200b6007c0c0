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

At rest, ``contacts`` are the sides (front/right/back/left, relative to the heading) in which the
robot feels fixed geometry: the plan's ground truth (``FloorPlan.feels``), one table for both engines.
On ASCII and ROS maps that is every side whose neighbouring cell or edge is blocked (a wall bordering
the cell); on geometric plans, every side where the body would touch geometry within the bumper's
travel.  A blocked move that is not felt is found by driving into it: a bump and a return, within the
tick.  Other robots at rest one cell away are not felt (there is a gap between bodies).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from misc_mapstore.protocol.cells import SIDES, STEPS, Cell
from misc_mapstore.protocol.frozen import fast_init
from misc_mapstore.protocol.messages import Action
from misc_world.floorplan.plan import FloorPlan


@fast_init
@dataclass(frozen=True, slots=True)
class BodyState:
    cell: Cell
    heading: int
    contacts: frozenset[str]
    bumped: bool = False  # the last forward move was aborted by a front bump
    moved: bool = False  # the last action moved the robot to a new cell
    # the bump's point of contact lies inside the cell it drove towards (FloorPlan.bump_proofs): that
    # cell is blocked, and the robot knows it
    bump_proof: bool = False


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


def felt_bits(plan: FloorPlan) -> np.ndarray:
    """``bits[r, c]``: bit ``d`` set where a robot at rest on free cell (r, c) feels fixed geometry in
    absolute direction ``d`` (N, E, S, W); the table both engines read their contacts from."""
    if plan.felt is not None:
        return plan.felt.astype(np.uint8, copy=True)
    rows, cols = plan.rows, plan.cols
    pad = np.ones((rows + 2, cols + 2), dtype=bool)
    pad[1:-1, 1:-1] = plan.blocked
    bits = np.zeros((rows, cols), dtype=np.uint8)
    for d, (dr, dc) in enumerate(STEPS):
        bits |= pad[1 + dr: 1 + dr + rows, 1 + dc: 1 + dc + cols].astype(np.uint8) << d
    for a, b in plan.edge_blocked:
        d = 1 if b[1] == a[1] + 1 else 2
        bits[a] |= 1 << d
        bits[b] |= 1 << ((d + 2) % 4)
    return bits


_SIDES_FELT: dict[tuple[int, int], frozenset[str]] = {}


def sides_felt(bits: int, heading: int) -> frozenset[str]:
    """The bumper sides (front, right, back, left) a robot facing ``heading`` feels, from its cell's bits."""
    key = (bits, heading)
    out = _SIDES_FELT.get(key)
    if out is None:
        out = frozenset(side for i, side in enumerate(SIDES) if bits >> ((heading + i) % 4) & 1)
        _SIDES_FELT[key] = out
    return out
