"""The shared coverage map: a grid of cells whose states form a total order merged with ``max``.

``UNKNOWN(0) < PLANNED(1) < OBSTACLE(2) < COVERED(3)``

Every replica applies the same deltas in any order, any number of times, and ends identical: the
merge is a join-semilattice (commutative, associative, idempotent), so there are no locks and no
leader.  A plan that hits an obstacle is overridden by it, and a cell some robot has stood on is
COVERED whatever a bump said.

The grid keeps its cells in a ``bytearray`` (fast scalar access for the planner's hot path) with a
numpy view over the same memory for whole-grid work (snapshots, merges, metrics).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

CellWrite = tuple[int, int, int]  # (row, col, state)

WRITER_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,31}$")
WRITER_ID_RULE = "letters, digits, '_', '.', '-', starting with a letter or digit (at most 32)"  # said to the user


class CellState(IntEnum):
    UNKNOWN = 0
    PLANNED = 1
    OBSTACLE = 2
    COVERED = 3


UNKNOWN = int(CellState.UNKNOWN)
PLANNED = int(CellState.PLANNED)
OBSTACLE = int(CellState.OBSTACLE)
COVERED = int(CellState.COVERED)
MAX_STATE = COVERED


def valid_writer_id(writer: str) -> bool:
    return isinstance(writer, str) and WRITER_ID_RE.match(writer) is not None


@dataclass(frozen=True, slots=True)
class Delta:
    """A batch of cell writes from one writer, numbered by that writer (1, 2, 3, ...)."""

    writer: str
    seq: int
    cells: tuple[CellWrite, ...]


@dataclass(slots=True)
class Snapshot:
    """The whole grid plus the version vector (writer -> highest contiguous sequence applied)."""

    rows: int
    cols: int
    cells: bytes
    versions: dict[str, int] = field(default_factory=dict)

    def array(self) -> np.ndarray:
        return np.frombuffer(self.cells, dtype=np.uint8).reshape(self.rows, self.cols)


class Grid:
    """A rows x cols grid of cell states merged with max."""

    __slots__ = ("rows", "cols", "data", "_array")

    def __init__(self, rows: int, cols: int, data: bytes | bytearray | None = None) -> None:
        if rows <= 0 or cols <= 0:
            raise ValueError(f"grid must have positive size, got {rows} x {cols}")
        self.rows = rows
        self.cols = cols
        if data is None:
            self.data = bytearray(rows * cols)
        else:
            if len(data) != rows * cols:
                raise ValueError(f"grid data has {len(data)} bytes, expected {rows * cols}")
            if data and max(data) > MAX_STATE:
                raise ValueError("grid data holds a state above COVERED")
            self.data = bytearray(data)
        self._array = np.frombuffer(self.data, dtype=np.uint8).reshape(rows, cols)

    @property
    def array(self) -> np.ndarray:
        """A numpy view (rows, cols) sharing memory with the grid; treat it as read-only."""
        return self._array

    def copy(self) -> Grid:
        return Grid(self.rows, self.cols, self.data)

    def in_bounds(self, r: int, c: int) -> bool:
        return 0 <= r < self.rows and 0 <= c < self.cols

    def get(self, r: int, c: int) -> int:
        return self.data[r * self.cols + c]

    def raise_cell(self, r: int, c: int, state: int) -> bool:
        """Merge one write; True when the cell changed."""
        i = r * self.cols + c
        if state > self.data[i]:
            self.data[i] = state
            return True
        return False

    def apply(self, writes, changed: list[CellWrite] | None = None) -> list[CellWrite]:
        """Merge writes ``(row, col, state)``; return the writes that changed a cell (new states), appended
        to ``changed`` when given (``Replica.apply_pending``: one list for many deltas)."""
        data = self.data
        cols = self.cols
        if changed is None:
            changed = []
        append = changed.append
        for r, c, s in writes:
            i = r * cols + c
            if s > data[i]:
                data[i] = s
                append((r, c, s))
        return changed

    def merge_array(self, other: np.ndarray) -> int:
        """Merge a whole grid of states; return how many cells changed."""
        if other.shape != (self.rows, self.cols):
            raise ValueError(f"shape {other.shape} does not match grid {(self.rows, self.cols)}")
        before = self._array.copy()
        np.maximum(self._array, other.astype(np.uint8, copy=False), out=self._array)
        return int(np.count_nonzero(before != self._array))

    def count(self, state: int) -> int:
        return self.data.count(state)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Grid) and (self.rows, self.cols) == (other.rows, other.cols) and (
            self.data == other.data
        )

    def __repr__(self) -> str:
        return f"Grid({self.rows}x{self.cols})"


class Replica:
    """A grid plus the version vector of the deltas it holds.

    ``versions[w]`` is the highest sequence ``n`` such that deltas 1..n of writer ``w`` were all
    applied.  Deltas that arrive ahead of a gap are applied at once (the lattice does not care about
    order) and remembered, so the vector advances when the gap fills.
    """

    __slots__ = ("grid", "versions", "_ahead")

    def __init__(self, rows: int, cols: int) -> None:
        self.grid = Grid(rows, cols)
        self.versions: dict[str, int] = {}
        self._ahead: dict[str, set[int]] = {}

    def check(self, delta: Delta) -> None:
        """Raise ValueError when a delta does not fit this grid (nothing applied)."""
        rows, cols = self.grid.rows, self.grid.cols
        for r, c, s in delta.cells:
            if not (0 <= r < rows and 0 <= c < cols):
                raise ValueError(f"cell ({r}, {c}) outside the {rows} x {cols} grid")
            if not (0 <= s <= MAX_STATE):
                raise ValueError(f"state {s} out of range")

    def has(self, writer: str, seq: int) -> bool:
        return seq <= self.versions.get(writer, 0) or seq in self._ahead.get(writer, ())

    def apply(self, delta: Delta) -> list[CellWrite]:
        """Apply a delta (whole or not at all); return the cells it changed."""
        self.check(delta)
        return self.apply_checked(delta.writer, delta.seq, delta.cells)

    def apply_checked(self, writer: str, seq: int, cells) -> list[CellWrite]:
        """:meth:`apply` for delta ``seq`` of ``writer`` whose cells were already checked against this
        grid (``check``, or a decoder given its rows and cols): not checked a second time."""
        changed = self.grid.apply(cells)
        self._note(writer, seq)
        return changed

    def apply_pending(self, writer: str, top: int, pending: dict[int, tuple[CellWrite, ...]],
                      changed: list[CellWrite]) -> int:
        """Apply ``writer``'s deltas held in ``pending`` (sequence -> cells already checked against this
        grid) in order from the one after the contiguous prefix up to ``top``, stopping at a gap: each
        popped from ``pending``, the writes that changed a cell appended to ``changed`` (in the order
        :meth:`apply_checked` gives them, delta by delta); returns how many were applied.  The same as
        :meth:`apply_checked` for each in turn, in one loop (an agent applies K - 1 relayed deltas a tick)."""
        v = self.versions
        have = v.get(writer, 0)
        n = 0
        if writer in self._ahead:  # deltas held ahead of a gap: the prefix may jump, one by one
            while have < top:
                cells = pending.pop(have + 1, None)
                if cells is None:
                    break
                changed += self.apply_checked(writer, have + 1, cells)
                n += 1
                have = v.get(writer, 0)
            return n
        merge = self.grid.apply
        while have < top:
            cells = pending.pop(have + 1, None)
            if cells is None:
                break
            merge(cells, changed)
            have += 1
            n += 1
        if n:
            v[writer] = have
        return n

    def _note(self, writer: str, seq: int) -> None:
        have = self.versions.get(writer, 0)
        if seq <= have:
            return
        if seq == have + 1:
            self.versions[writer] = seq
            self._advance(writer)
        else:
            self._ahead.setdefault(writer, set()).add(seq)

    def holds(self, required: dict[str, int]) -> bool:
        """True when every writer's deltas up to the given sequence are applied."""
        v = self.versions
        return all(v.get(w, 0) >= s for w, s in required.items())

    def snapshot(self) -> Snapshot:
        return Snapshot(self.grid.rows, self.grid.cols, bytes(self.grid.data), dict(self.versions))

    def merge_snapshot(self, snap: Snapshot) -> int:
        """Merge a snapshot (grid and version vector); return how many cells changed."""
        if (snap.rows, snap.cols) != (self.grid.rows, self.grid.cols):
            raise ValueError("snapshot size does not match the replica")
        n = self.grid.merge_array(snap.array())
        for w, s in snap.versions.items():
            if s > self.versions.get(w, 0):
                self.versions[w] = s
                self._advance(w)
        return n

    def _advance(self, writer: str) -> None:
        """Fold deltas held ahead of a gap into the contiguous prefix once the gap is filled."""
        ahead = self._ahead.get(writer)
        if not ahead:
            return
        have = self.versions.get(writer, 0)
        for q in [q for q in ahead if q <= have]:
            ahead.discard(q)
        while have + 1 in ahead:
            have += 1
            ahead.discard(have)
        self.versions[writer] = have
        if not ahead:
            del self._ahead[writer]
