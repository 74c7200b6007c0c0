"""Floor plans: loaders for ASCII text, ROS map_server YAML + image, geometric JSON and built-in scenarios;
``plan`` (FloorPlan), ``starts`` (start cells), ``groundtruth`` (reachable, coverable cells) and ``mapgen``
(seeded random maps) beside them.

``load(spec)`` takes a built-in name (see ``builtin_names()``) or a file path (``.txt`` ASCII,
``.yaml``/``.yml`` ROS map_server, ``.json`` geometric) and returns a ``FloorPlan``.  Every bad
input raises ``MapError`` with one line ``FILE:ROW:COL: reason`` (1-based row and column, where
they apply).
"""

from __future__ import annotations

from pathlib import Path

from misc_world.floorplan.ascii import load_ascii, parse_ascii, to_ascii
from misc_world.floorplan.builtin import builtin_description, builtin_names, load_builtin
from misc_world.floorplan.errors import MapError
from misc_world.floorplan.geometric import build_plan, load_geometric, parse_json_text
from misc_world.floorplan.plan import FloorPlan
from misc_world.floorplan.ros import load_ros

__all__ = [
    "MapError", "load", "builtin_names", "builtin_description", "parse_ascii", "parse_json_text",
    "build_plan", "to_ascii", "load_ascii", "load_ros", "load_geometric", "grid_shape_of",
]

LOADERS = {".txt": load_ascii, ".yaml": load_ros, ".yml": load_ros, ".json": load_geometric}


def load(spec: str, robot_diameter: float | None = None) -> FloorPlan:
    """Load a built-in scenario by name or a map file by path; raises MapError on bad input."""
    spec = str(spec)
    if robot_diameter is not None and not robot_diameter > 0:
        raise MapError(spec, f"robot diameter must be positive, got {robot_diameter}")
    if spec in builtin_names():
        return load_builtin(spec, robot_diameter)
    if not spec:  # Path('') is '.': it read ': is a directory, not a map file'
        raise MapError("", f"the map name is empty: give a built-in map ({', '.join(builtin_names())}) "
                       "or a map file (.txt, .yaml, .json)")
    path = Path(spec)
    loader = LOADERS.get(path.suffix.lower())
    if not path.exists():
        if loader is None:
            raise MapError(spec, f"no such map file or built-in map (built-ins: {', '.join(builtin_names())})")
        raise MapError(spec, "no such map file")
    if path.is_dir():
        raise MapError(spec, "is a directory, not a map file")
    if loader is None:
        raise MapError(spec, f"unknown map file type {path.suffix!r} (use .txt, .yaml or .json)")
    try:
        return loader(path, robot_diameter)
    except MapError:
        raise
    except (OSError, ValueError, MemoryError) as exc:  # defensive: never let a raw exception escape
        raise MapError(spec, f"cannot load map: {exc.__class__.__name__}: {exc}") from None


def grid_shape_of(spec: str, robot_diameter: float | None = None) -> tuple[int, int] | None:
    """The rows and columns of a geometric plan (the built-in ``paper`` or a ``.json`` file) for a robot of
    ``robot_diameter``, known before ``load`` computes its ground truth (seconds a million cells), so a
    program can refuse a grid too large for it at once.  None for the other maps (their cells are their
    file's characters or pixels) and for input ``load`` refuses: it says why."""
    from misc_world.floorplan.builtin import builtin_geometry
    from misc_world.floorplan.errors import read_map_text
    from misc_world.floorplan.geometric import grid_shape, parse_geometry
    from misc_world.floorplan.plan import cell_size_of

    spec = str(spec)
    if robot_diameter is not None and not robot_diameter > 0:
        return None
    size = cell_size_of(robot_diameter)
    try:
        if spec in builtin_names():
            geometry = builtin_geometry(spec)
            if geometry is None:
                return None
        elif Path(spec).suffix.lower() == ".json" and Path(spec).is_file():
            import json

            geometry = parse_geometry(json.loads(read_map_text(spec, "JSON")), spec)[0]
        else:
            return None
    except Exception:  # noqa: BLE001 - any input load refuses (deep nesting, huge numbers...): load says why
        return None
    try:
        return grid_shape(geometry, size)
    except (OverflowError, ValueError):  # a size of 1e12 over a tiny cell: load says why
        return None
