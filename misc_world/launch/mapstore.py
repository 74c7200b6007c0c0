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
    """The grid of map ``name``; MapError (one line) for a bad map."""
    from misc_world.floorplan import load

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
