"""The exact grid engine: robots' bodies on the rasterised grid, bumps from ground truth."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from misc_mapstore.protocol.cells import STEPS, Cell
from misc_mapstore.protocol.messages import Action
from misc_world.engines.engine import BodyState, felt_bits, sides_felt
from misc_world.floorplan.plan import FloorPlan

_FORWARD, _LEFT, _RIGHT = Action.FORWARD, Action.LEFT, Action.RIGHT
# the sides felt, by a cell's felt bits (N, E, S, W) and the robot's heading
_FELT = tuple(tuple(sides_felt(bits, h) for h in range(4)) for bits in range(16))


def _clear_tables(blocked: np.ndarray, felt: np.ndarray, edges) -> tuple[bytes, ...]:
    """Per heading, by flat cell index: the number of cells in a row ahead that are free, felt
    nothing at (no blocked neighbour, no blocked edge) and on no blocked edge (capped at 255)."""
    rows, cols = blocked.shape
    ok = ~blocked & (felt == 0)
    for a, b in edges:
        ok[a] = ok[b] = False
    out = []
    for dr, dc in STEPS:
        run = np.zeros((rows, cols), dtype=np.int16)
        if dr:  # along the columns: row by row, from the far side
            rng = range(rows - 1, -1, -1) if dr > 0 else range(rows)
            for r in rng:
                rn = r + dr
                if 0 <= rn < rows:
                    run[r] = np.where(ok[rn], np.minimum(run[rn] + 1, 255), 0)
        else:
            rng = range(cols - 1, -1, -1) if dc > 0 else range(cols)
            for c in rng:
                cn = c + dc
                if 0 <= cn < cols:
                    run[:, c] = np.where(ok[:, cn], np.minimum(run[:, cn] + 1, 255), 0)
        out.append(run.astype(np.uint8).tobytes())
    return tuple(out)


class GridWorld:
    """Bodies on an exact grid, following the move rules of ``misc_world.engines.engine``."""

    def __init__(self, plan: FloorPlan) -> None:
        self.plan = plan
        self._felt = felt_bits(plan).tolist()  # what a robot at rest feels, per cell (ground truth)
        self._proofs = plan.bump_proofs  # bumps that prove their destination blocked (ground truth)
        self._rows, self._cols = plan.rows, plan.cols
        # the hot path's copies of the plan: free cells (flat), blocked edges, contacts by (bits, heading)
        self._free = (~plan.blocked).reshape(-1).tolist()
        self._edges = plan.edge_blocked
        self._cell: dict[str, Cell] = {}
        self._heading: dict[str, int] = {}
        self._failed: set[str] = set()
        self._last: dict[str, BodyState] = {}
        self._clear: tuple[bytes, ...] | None = None  # ``clear_ahead``'s tables, built on first use

    # -- queries -------------------------------------------------------------------------------

    def occupied(self) -> dict[str, Cell]:
        return dict(self._cell)

    def state(self, robot: str) -> BodyState:
        return self._last[robot]

    def contacts(self, cell: Cell, heading: int) -> frozenset[str]:
        return _FELT[self._felt[cell[0]][cell[1]]][heading]

    def _can_move(self, a: Cell, b: Cell) -> bool:
        """``plan.can_move`` on the engine's own copies (the same answer, without the plan's properties)."""
        rows, cols = self._rows, self._cols
        if not (0 <= a[0] < rows and 0 <= a[1] < cols and 0 <= b[0] < rows and 0 <= b[1] < cols):
            return False
        free = self._free
        if not (free[a[0] * cols + a[1]] and free[b[0] * cols + b[1]]):
            return False
        edges = self._edges
        return not edges or ((a, b) if a < b else (b, a)) not in edges

    def alone_step(self, cell: Cell, heading: int, action: Action) -> tuple[Cell, int, bool, frozenset[str]]:
        """(cell, heading, moved, contacts) after ``action`` from ``cell``/``heading`` for a robot that
        no other robot is within two cells of (so none takes part in its move): what ``step`` gives
        it then (a FORWARD that does not move bumped; ``alone_state`` makes its ``BodyState``)."""
        if action == _FORWARD:
            dr, dc = STEPS[heading]
            r, c = cell[0] + dr, cell[1] + dc
            rows, cols, free = self._rows, self._cols, self._free
            if 0 <= r < rows and 0 <= c < cols and free[r * cols + c] and free[cell[0] * cols + cell[1]] and (
                    not self._edges or ((cell, (r, c)) if cell < (r, c) else ((r, c), cell)) not in self._edges):
                return (r, c), heading, True, _FELT[self._felt[r][c]][heading]
            return cell, heading, False, _FELT[self._felt[cell[0]][cell[1]]][heading]
        if action == _LEFT:
            heading = (heading + 3) % 4
        elif action == _RIGHT:
            heading = (heading + 1) % 4
        return cell, heading, False, _FELT[self._felt[cell[0]][cell[1]]][heading]

    def clear_ahead(self, cell: Cell, heading: int) -> int:
        """How many FORWARDs in a row from ``cell`` facing ``heading`` a robot alone makes, each one
        moving to a cell where nothing is felt (``alone_step`` gives ``moved`` and no contacts; at most
        255): the cells ahead free, with no blocked edge and no felt geometry.  From a table per
        heading, built on first use."""
        if self._clear is None:
            self._clear = _clear_tables(self.plan.blocked, felt_bits(self.plan), self._edges)
        return self._clear[heading][cell[0] * self._cols + cell[1]]

    def alone_state(self, cell: Cell, heading: int, action: Action, moved: bool, contacts: frozenset[str]) -> BodyState:
        """The ``BodyState`` that ``step`` leaves after ``alone_step`` gave these."""
        if action == _FORWARD:
            return BodyState(cell, heading, contacts, not moved, moved, not moved and (cell, heading) in self._proofs)
        return BodyState(cell, heading, contacts)

    def place(self, robot: str, state: BodyState) -> None:
        """Set a live body's state (``alone_state``'s, after a run of ticks advanced at once)."""
        self._cell[robot] = state.cell
        self._heading[robot] = state.heading
        self._last[robot] = state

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
        failed = self._failed
        # turns first (they never collide)
        movers: dict[str, Cell] = {}
        acting = []
        for robot, action in actions.items():
            if robot in failed or robot not in cells:
                continue
            acting.append(robot)
            if action == _LEFT:
                heads[robot] = (heads[robot] + 3) % 4
            elif action == _RIGHT:
                heads[robot] = (heads[robot] + 1) % 4
            elif action == _FORWARD:
                c = cells[robot]
                dr, dc = STEPS[heads[robot]]
                movers[robot] = (c[0] + dr, c[1] + dc)
        ok = self._resolve(movers) if movers else set()
        for robot in ok:
            cells[robot] = movers[robot]
        result: dict[str, BodyState] = {}
        last = self._last
        felt = self._felt
        for robot in acting:
            cell = cells[robot]
            h = heads[robot]
            contacts = _FELT[felt[cell[0]][cell[1]]][h]
            if robot in movers:
                moved = robot in ok
                st = BodyState(cell, h, contacts, not moved, moved, not moved and (cell, h) in self._proofs)
            else:
                st = BodyState(cell, h, contacts)
            last[robot] = st
            result[robot] = st
        return result

    def _resolve(self, movers: dict[str, Cell]) -> set[str]:
        """Which forward moves succeed this tick (the rules in ``misc_world.engines.engine``)."""
        cells = self._cell
        heads = self._heading
        # moves blocked by geometry bump (felt at rest or found on the way: the robot is back either way)
        rows, cols, free, edges = self._rows, self._cols, self._free, self._edges
        cand = {}
        for r, t in movers.items():  # self._can_move(cells[r], t), inline
            a = cells[r]
            if 0 <= a[0] < rows and 0 <= a[1] < cols and 0 <= t[0] < rows and 0 <= t[1] < cols \
                    and free[a[0] * cols + a[1]] and free[t[0] * cols + t[1]] \
                    and (not edges or ((a, t) if a < t else (t, a)) not in edges):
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
        if len(set(cand.values())) < len(cand):  # (some cell has two or more)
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
