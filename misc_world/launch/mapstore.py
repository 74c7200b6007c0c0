"""``misc-mapstore``: the store service (:mod:`misc_mapstore.store.service`) with the world's floor plans
for ``--map``.

The store knows no floor plan: it is handed :func:`map_shape`, which loads ``--map`` (a built-in name
or a file, cells of ``--robot-diameter``) and gives the grid's rows, columns and cell size.  Everything
else, the options included, is the service's.
"""

from __future__ import annotations

import sys

from misc_mapstore.store.service import GridShape
from misc_mapstore.store.service import main as store_main


def map_shape(name: str, robot_diameter: float | None) -> GridShape:
    """The grid of map ``name``; MapError (one line) for a bad map.  A geometric plan too large for a run
    gets its shape at once (the service refuses it), not after its ground truth is computed."""
    from misc_mapstore.protocol import codec as wire
    from misc_world.floorplan import grid_shape_of, load
    from misc_world.floorplan.plan import cell_size_of

    shape = grid_shape_of(name, robot_diameter)
    if shape is not None and wire.grid_size_error(*shape) is not None:
        return GridShape(shape[0], shape[1], cell_size_of(robot_diameter))
    plan = load(name, robot_diameter)
    return GridShape(plan.rows, plan.cols, float(plan.cell_size))


def main(argv: list[str] | None = None) -> int:
    try:
        return store_main(argv, map_shape=map_shape)
    except KeyboardInterrupt:  # Ctrl-C while --map loads (a large plan): one line, no traceback
        print("misc-mapstore: interrupted", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
