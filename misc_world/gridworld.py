"""The exact grid engine: robots' bodies on the rasterised grid, bumps from ground truth."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from misc_mapstore.lattice import Cell
from misc_mapstore.messages import SIDES, STEPS, Action
from misc_world.engine import BodyState
from misc_world.plan import FloorPlan


def _sides(heading: int, bits: int) -> frozenset[str]:
    return frozenset(side for i, side in enumerate(SIDES) if bits >> ((heading + i) % 4) & 1)


# the contact set (front/right/back/left) of every heading and blocked-ways bit mask
_BY_BITS: tuple[tuple[frozenset[str], ...], ...] = tuple(tuple(_sides(h, m) for m in range(16)) for h in range(4))


class GridWorld:
    """Bodies on an exact grid, following the move rules of ``misc_world.engine``."""

    def __init__(self, plan: FloorPlan) -> None:
        self.plan = plan
        # free cells as a padded byte grid (a border of blocked cells) for fast contact queries
        self._cols = plan.cols
        self._pcols = plan.cols + 2
        pad = bytearray((plan.rows + 2) * self._pcols)
        free = (~plan.blocked).astype("uint8")
        for r in range(plan.rows):
            i = (r + 1) * self._pcols + 1
            pad[i:i + plan.cols] = free[r].tobytes()
        self._free = pad
        self._steps = tuple(dr * self._pcols + dc for dr, dc in STEPS)
        # per cell, bit h: the way in absolute heading h is blocked (a blocked or outside cell, or a
        # thin wall on that border); contacts are a table look-up from it
        padded = np.frombuffer(bytes(pad), dtype=np.uint8).reshape(plan.rows + 2, plan.cols + 2)
        bits = np.zeros((plan.rows, plan.cols), dtype=np.uint8)
        for h, (dr, dc) in enumerate(STEPS):
            bits |= (padded[1 + dr:plan.rows + 1 + dr, 1 + dc:plan.cols + 1 + dc] == 0).astype(np.uint8) << h
        for a, b in plan.edge_blocked:
            d = (b[0] - a[0], b[1] - a[1])
            if d in STEPS and plan.in_bounds(a) and plan.in_bounds(b):
                bits[a] |= 1 << STEPS.index(d)
                bits[b] |= 1 << STEPS.index((-d[0], -d[1]))
        self._wall_bits = bytearray(bits.tobytes())
        self._cell: dict[str, Cell] = {}
        self._heading: dict[str, int] = {}
        self._failed: set[str] = set()
        self._last: dict[str, BodyState] = {}

    # -- queries -------------------------------------------------------------------------------

    def occupied(self) -> dict[str, Cell]:
        return dict(self._cell)

    def state(self, robot: str) -> BodyState:
        return self._last[robot]

    def contacts(self, cell: Cell, heading: int) -> frozenset[str]:
        return _BY_BITS[heading][self._wall_bits[cell[0] * self._cols + cell[1]]]

    # -- membership ----------------------------------------------------------------------------

    def add_robot(self, robot: str, cell: Cell, heading: int) -> BodyState:
        if robot in self._cell:
            raise ValueError(f"robot {robot} already has a body")
        if not self.plan.is_free(cell):
            raise ValueError(f"cell {list(cell)} is blocked or outside the map")
        for other, c in self._cell.items():
            if c == cell:
                raise ValueError(f"cell {list(cell)} is occupied by robot {other}")
        self._cell[robot] = cell
        self._heading[robot] = heading % 4
        st = BodyState(cell, heading % 4, self.contacts(cell, heading % 4))
        self._last[robot] = st
        return st

    def fail_robot(self, robot: str) -> None:
        if robot in self._cell:
            self._failed.add(robot)

    # -- one tick ------------------------------------------------------------------------------

    def step(self, actions: Mapping[str, Action]) -> dict[str, BodyState]:
        cells = self._cell
        heads = self._heading
        # turns first (they never collide)
        movers: dict[str, Cell] = {}
        for robot, action in actions.items():
            if robot in self._failed or robot not in cells:
                continue
            if action == Action.LEFT:
                heads[robot] = (heads[robot] + 3) % 4
            elif action == Action.RIGHT:
                heads[robot] = (heads[robot] + 1) % 4
            elif action == Action.FORWARD:
                c = cells[robot]
                dr, dc = STEPS[heads[robot]]
                movers[robot] = (c[0] + dr, c[1] + dc)
        ok = self._resolve(movers)
        result: dict[str, BodyState] = {}
        for robot, target in movers.items():
            if robot in ok:
                cells[robot] = target
        for robot in actions:
            if robot in self._failed or robot not in cells:
                continue
            moving = robot in movers
            st = BodyState(
                cells[robot],
                heads[robot],
                self.contacts(cells[robot], heads[robot]),
                bumped=moving and robot not in ok,
                moved=moving and robot in ok,
            )
            self._last[robot] = st
            result[robot] = st
        return result

    def _resolve(self, movers: dict[str, Cell]) -> set[str]:
        """Which forward moves succeed this tick (the rules in ``misc_world.engine``)."""
        plan = self.plan
        cells = self._cell
        heads = self._heading
        # moves blocked by geometry (the wall is within the bumper margin at rest: no move at all)
        free, pcols, edges = self._free, self._pcols, plan.edge_blocked
        cand = {}
        for r, t in movers.items():
            # the target's cell in the padded grid (the robot's own cell is free: it stands there)
            if free[(t[0] + 1) * pcols + t[1] + 1] and (not edges or plan.can_move(cells[r], t)):
                cand[r] = t
        started = set(cand)
        by_cell = {c: r for r, c in cells.items()}
        # at once (a few hundredths of a cell in, as the physics does it): a move into an occupied
        # cell whose occupant does not start to leave in the same direction bumps, so such a robot
        # never competes for a cell with a robot following the occupant
        for r in list(cand):
            occ = by_cell.get(cand[r])
            if occ is not None and occ != r and (occ not in started or heads[occ] != heads[r]):
                del cand[r]
        # later (a third to a half of a cell in): two or more robots still driving into one cell
        # all bump
        entering: dict[Cell, list[str]] = {}
        for r, t in cand.items():
            entering.setdefault(t, []).append(r)
        for rs in entering.values():
            if len(rs) > 1:
                for r in rs:
                    del cand[r]
        # a robot following another into the cell it leaves bumps when that robot turns back:
        # resolve chains by fixed-point elimination
        changed = True
        while changed:
            changed = False
            for r in list(cand):
                occ = by_cell.get(cand[r])
                if occ is not None and occ != r and occ not in cand:
                    del cand[r]
                    changed = True
        return set(cand)
