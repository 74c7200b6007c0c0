"""ASCII floor plans (``.txt``).

``#`` is a blocked cell, ``.`` a free cell and a digit ``1``-``9`` the free cell where that robot
starts.  All rows have the same length; everything outside the map is blocked.  A trailing newline
and trailing blank lines are ignored, and so are Windows line endings.  Row 0 is the first line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from misc_mapstore.protocol.cells import Cell
from misc_world.floorplan.errors import MapError
from misc_world.floorplan.plan import DEFAULT_CELL_SIZE, FloorPlan, cell_size_of


def parse_ascii(text: str, source: str = "<text>", cell_size: float = DEFAULT_CELL_SIZE,
                name: str | None = None) -> FloorPlan:
    """Parse ASCII map text; raises MapError (1-based row and column) on any bad input."""
    if text.startswith("\ufeff"):  # a UTF-8 byte-order mark some editors write
        text = text[1:]
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    while lines and lines[-1].strip() == "":
        lines.pop()
    if not lines:
        raise MapError(source, "empty map file (no rows)")
    width = len(lines[0])
    if width == 0:
        raise MapError(source, "first row is empty", row=1)
    blocked = np.zeros((len(lines), width), dtype=bool)
    starts: dict[str, Cell] = {}
    for r, line in enumerate(lines):
        if len(line) != width:
            raise MapError(source, f"ragged rows: row has {len(line)} characters, first row has {width}",
                           row=r + 1, col=min(len(line), width) + 1)
        for c, ch in enumerate(line):
            if ch == "#":
                blocked[r, c] = True
            elif ch == ".":
                pass
            elif ch in "123456789":
                if ch in starts:
                    pr, pc = starts[ch]
                    raise MapError(source, f"duplicate start {ch} (first at row {pr + 1}, column {pc + 1})",
                                   row=r + 1, col=c + 1)
                starts[ch] = (r, c)
            else:
                raise MapError(source, f"unknown character {ch!r} (expected '#', '.' or 1-9)",
                               row=r + 1, col=c + 1)
    if blocked.all():
        raise MapError(source, "map has no free cell")
    if not cell_size > 0:
        raise MapError(source, f"robot diameter must be positive, got {cell_size}")
    starts = dict(sorted(starts.items()))
    return FloorPlan(name=name or Path(source).stem, blocked=blocked, cell_size=float(cell_size),
                     starts=starts, source=source)


def load_ascii(path: str | Path, robot_diameter: float | None = None) -> FloorPlan:
    """Load an ASCII map file for a robot of ``robot_diameter`` (default 18: cells of 20)."""
    source = str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise MapError(source, f"cannot read map file: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MapError(source, f"not a text file (invalid UTF-8 at byte {exc.start})") from None
    size = cell_size_of(robot_diameter)
    return parse_ascii(text, source=source, cell_size=size)


def to_ascii(plan: FloorPlan, starts: dict[str, Cell] | None = None) -> str:
    """Render a plan as ASCII (``#``, ``.``, start ids; ids longer than one character show as ``*``)."""
    rows = [["#" if b else "." for b in row] for row in plan.blocked.tolist()]
    for rid, (r, c) in (plan.starts if starts is None else starts).items():
        rows[r][c] = rid if len(rid) == 1 else "*"
    return "\n".join("".join(row) for row in rows)
