"""Searches kept across ticks: a search is a function of the values it reads, so where those are all as
they were, it gives the same answer and is not made again (``switches.MEMO``).  ``Reads`` keeps what a
breadth-first search over a grid read: for the cells it took from its queue and their neighbours, the
bytes of some per-cell arrays (the states, work flags) and which of them were in some sets (blocked
cells, robots).  Pure data; the planner holds one per search it keeps."""

from __future__ import annotations

import numpy as np


def read_cells(popped: list[int], rows: int, cols: int) -> np.ndarray:
    """The cells a search that took ``popped`` (flat indices) from its queue can have read: those and
    their neighbours inside the grid, sorted (a cell too many, across a row's end, is only stricter)."""
    n = rows * cols
    p = np.array(popped, dtype=np.int64)
    near = np.concatenate((p, p - cols, p + 1, p + cols, p - 1))
    return np.unique(near[(near >= 0) & (near < n)])


def members(cells: np.ndarray, items) -> list[int]:
    """The items of ``items`` (ints) that are among the sorted ``cells``, in order."""
    if not items or not cells.size:
        return []
    b = np.array(sorted(items), dtype=np.int64)
    pos = np.minimum(np.searchsorted(cells, b), cells.size - 1)
    return b[cells[pos] == b].tolist()


class Reads:
    """What a search read at ``cells``: the values of ``arrays`` (buffers of one byte a cell) there and
    the members of ``sets`` among them."""

    __slots__ = ("cells", "values", "marked")

    def __init__(self, cells: np.ndarray, arrays, sets) -> None:
        self.cells = cells
        self.values = [np.frombuffer(a, dtype=np.uint8)[cells] for a in arrays]
        self.marked = [members(cells, s) for s in sets]

    def holds(self, arrays, sets) -> bool:
        """Are the values and members at ``cells`` the same now?"""
        cells = self.cells
        return (all(np.array_equal(np.frombuffer(a, dtype=np.uint8)[cells], v)
                    for a, v in zip(arrays, self.values, strict=True))
                and all(members(cells, s) == m for s, m in zip(sets, self.marked, strict=True)))
