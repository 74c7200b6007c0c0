"""Cells, headings and robot ids: the small vocabulary every part of a run shares.

A cell is ``(row, col)``, row 0 being the top line of the map.  A heading is 0 north (row - 1), 1 east
(col + 1), 2 south, 3 west; ``STEPS[h]`` is the cell step heading ``h`` makes.  A robot's sides
(front, right, back, left) are relative to its heading: side ``i`` faces heading ``h + i (mod 4)``.

Robot ids are short strings; numeric ids order as numbers and come before the others
(:func:`robot_order`), so ``"2" < "10" < "a"``: the order of priority between robots, of tables and
of reports.  ``ROW,COL`` is a cell's text form on command lines and in planner events
(:func:`parse_cell`).
"""

from __future__ import annotations

import re

Cell = tuple[int, int]

# headings and the cell step each one makes
NORTH, EAST, SOUTH, WEST = 0, 1, 2, 3
STEPS: tuple[Cell, ...] = ((-1, 0), (0, 1), (1, 0), (0, -1))
HEADING_NAMES = ("N", "E", "S", "W")
SIDES = ("front", "right", "back", "left")  # side i is heading + i (mod 4)

_CELL_RE = re.compile(r"^\s*(\d+)\s*,\s*(\d+)\s*$")


def step(cell: Cell, heading: int) -> Cell:
    """The neighbour of ``cell`` one step towards ``heading``."""
    dr, dc = STEPS[heading]
    return (cell[0] + dr, cell[1] + dc)


def side_heading(heading: int, side: str) -> int:
    """Absolute heading of a robot's side ('front', 'right', 'back', 'left')."""
    return (heading + SIDES.index(side)) % 4


def robot_order(rid: str) -> tuple[int, int, str]:
    """Sort key of a robot id: numeric ids by value first, then the others by name."""
    return (0, int(rid), rid) if rid.isdigit() else (1, 0, rid)


def parse_cell(text: str) -> Cell:
    """``"ROW,COL"`` (0-based, spaces allowed) -> ``(row, col)``; ValueError with the reason otherwise."""
    m = _CELL_RE.match(text or "")
    if m is None:
        raise ValueError(f"bad cell {text!r}: expected ROW,COL, two non-negative integers (0-based row and column)")
    return (int(m.group(1)), int(m.group(2)))
