"""The colours of a run, shared by the Rerun views and the PNG figure (``misc_world.viz.figure``).

Plain data and numpy only (no Rerun): cell states in the lattice's order (unknown, planned, obstacle,
covered) with a label and a colour each; one colour per robot id, stable across processes and runs
("1" is the first palette colour, other ids by a stable hash); the colour of a failed robot; and the
outline of the blocked cells as merged straight segments (world units, x right, y down).
"""

from __future__ import annotations

import zlib

import numpy as np

# cell states (misc_mapstore.protocol.lattice) -> label, colour; shared with misc_world.viz.figure
STATE_LABELS = ("unknown", "planned", "obstacle", "covered")
STATE_COLOURS: tuple[tuple[int, int, int], ...] = (
    (235, 235, 235),  # unknown: very light grey
    (250, 214, 120),  # planned: light amber
    (110, 110, 110),  # obstacle: grey
    (150, 210, 150),  # covered: light green
)
ROBOT_COLOURS: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),  # blue
    (214, 39, 40),  # red
    (44, 160, 44),  # green
    (148, 103, 189),  # purple
    (255, 127, 14),  # orange
    (23, 190, 207),  # cyan
    (140, 86, 75),  # brown
    (227, 119, 194),  # pink
    (188, 189, 34),  # olive
)
FAILED_COLOUR = (60, 60, 60)


def robot_colour(robot: str) -> tuple[int, int, int]:
    """A stable colour per robot id: "1" is the first palette colour, others by a stable hash."""
    r = str(robot)
    index = int(r) - 1 if r.isdigit() and int(r) > 0 else zlib.crc32(r.encode())
    return ROBOT_COLOURS[index % len(ROBOT_COLOURS)]


def map_window(blocked: np.ndarray) -> tuple[int, int, int, int]:
    """``(r0, r1, c0, c1)``: the rows ``r0:r1`` and columns ``c0:c1`` a picture of the map shows (the PNG figure; the viewer opens on it), the free cells'
    bounding box and one cell around it (the whole map when nothing is free; a geometric plan is
    always drawn whole)."""
    b = np.asarray(blocked, dtype=bool)
    rows, cols = b.shape
    free_r, free_c = np.flatnonzero(~b.all(axis=1)), np.flatnonzero(~b.all(axis=0))
    if not len(free_r):
        return 0, rows, 0, cols
    return (max(0, int(free_r[0]) - 1), min(rows, int(free_r[-1]) + 2),
            max(0, int(free_c[0]) - 1), min(cols, int(free_c[-1]) + 2))


def blocked_outline_segments(blocked: np.ndarray, cell_size: float) -> list[np.ndarray]:
    """Outlines of the blocked cells (outside counts as blocked) as merged straight segments.

    Each maximal run of cell edges between a blocked and a free cell becomes one segment, so a map
    gives a few hundred segments, not one entity per cell.
    """
    b = np.pad(np.asarray(blocked, dtype=bool), 1, constant_values=True)
    s = float(cell_size)
    segs: list[np.ndarray] = []
    # horizontal edges: between padded rows i and i+1 -> y = i * s (grid row i is padded row i+1)
    horiz = b[:-1, 1:-1] != b[1:, 1:-1]
    for i, row in enumerate(horiz):
        for start, stop in _runs(row):
            segs.append(np.array([[start * s, i * s], [stop * s, i * s]]))
    vert = b[1:-1, :-1] != b[1:-1, 1:]
    for j, col in enumerate(vert.T):
        for start, stop in _runs(col):
            segs.append(np.array([[j * s, start * s], [j * s, stop * s]]))
    return segs


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of True as (start, stop) index pairs."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))
