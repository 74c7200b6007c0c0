"""Built-in scenarios: the paper's three-room plan (geometric) and ASCII maps that exercise MISC.

- ``paper``: after the paper's section 5 and Figure 4: a 900 x 700 room (cells of 20 for robots of
  diameter 18, so 35 x 45 cells) inside an outer wall, divided by walls on cell borders into an
  upper-left room, an upper-right room and a big lower room; the upper rooms open into the lower one
  through doors of 3 and 4 cells, narrower than the rooms.  A large triangular obstacle stands in the
  lower room and six 3 x 3 boxes are spread over all three.  Starts at three corners: 1 bottom-left,
  2 bottom-right, 3 top-right.  1119 coverable cells for the robot's body (the paper counts 1117).
- ``gates``: four rooms joined by doors of 1, 2 and 3 cells (GATE cells).
- ``tee1``, ``tee2``, ``tee3``: a room with a protrusion 1, 2 or 3 cells wide on its top side, the
  T-shaped dead ends of the paper's Figure 2; ``tees`` has several on one map.
- ``pillars``: a room with 1x1 and 2x2 pillars.
- ``maze``: a maze of one-cell corridors, with loops.
- ``cave``: an irregular cave (no start marks; starts are spread along its boundary).
- ``spiral``: one spiral corridor one cell wide.
- ``open``: an open 12 x 20 room without walls.
"""

from __future__ import annotations

from collections.abc import Callable

from misc_world.floorplan.ascii import parse_ascii
from misc_world.floorplan.errors import MapError
from misc_world.floorplan.geometric import build_plan
from misc_world.floorplan.plan import FloorPlan, Geometry, Point, cell_size_of

GATES = """\
###############################
#..............#.............3#
#..............#..............#
#..............#..............#
#.............................#
#..............#..............#
#..............#..............#
#..............#..............#
#..............#..............#
######..#######################
#..............#..............#
#..............#..............#
#.............................#
#.............................#
#.............................#
#..............#..............#
#..............#..............#
#1.............#.............2#
###############################
"""

TEE1 = """\
####################
#########.##########
#########.##########
#########.##########
#########.##########
#..................#
#..................#
#..................#
#..................#
#..................#
#..................#
#..................#
#..................#
#..................#
#1................2#
####################
"""

TEE2 = """\
####################
#########..#########
#########..#########
#########..#########
#########..#########
#..................#
#..................#
#..................#
#..................#
#..................#
#..................#
#..................#
#..................#
#..................#
#1................2#
####################
"""

TEE3 = """\
####################
########...#########
########...#########
########...#########
########...#########
#..................#
#..................#
#..................#
#..................#
#..................#
#..................#
#..................#
#..................#
#..................#
#1................2#
####################
"""

TEES = """\
####################################
####.######..######...##############
####.######..######...##############
####.######..######...##############
####.######..######...##############
####.######..######...##############
#3............................######
#.............................######
#..................................#
#..................................#
#..................................#
#.............................######
#.............................######
#.............................######
#.............................######
#.............................######
#.............................######
#1...........................2######
####################################
####################################
"""

PILLARS = """\
##########################
#.......................3#
#........................#
#...#.......##...........#
#...........##......#....#
#........................#
#........................#
#......##............##..#
#......##.......#....##..#
#........................#
#........................#
#...#......#.............#
#.................##.....#
#.................##.....#
#1......................2#
##########################
"""

MAZE = """\
#########################
#...#...#.........#....2#
#.#.#.#.###.#.###.#####.#
#.#...#.....#...#.......#
#.#.#######.###.#######.#
#.....#...#.....#.......#
#.###.#.#########.####.##
#...#.#.#.........#.....#
#.#...#.#.#########.###.#
#...#.....#...#...#.#.#.#
#.###.#.###.#.#.#.#.#.#.#
#.#.#.#.....#...#.#.#...#
#.#.#.###########.#.#.###
#1..#...........#.......#
#########################
"""

CAVE = """\
#######...#####...###..########..#######
######.....###..........######......####
######...................####........###
######...................####........###
#######...........##......##..........##
#######...........##..................##
#######...............................##
#######...............................##
#######................###......###...##
########..............####.....#####...#
########.............#####....#####....#
########....##.......###.....#####.....#
########....##.......###....######.....#
########.............###....#####.....##
#######...............#.....#####....###
######......................#####....###
...###.......................####.....##
..............#.........###...###......#
.............###.......#####...###.....#
#...........####.......#####...###....##
#################.....#############..###
########################################
"""

SPIRAL = """\
1....................
####################.
...................#.
.#################.#.
.#...............#.#.
.#.#############.#.#.
.#.#...........#.#.#.
.#.#.#########.#.#.#.
.#.#.#.........#.#.#.
.#.#.###########.#.#.
.#.#.............#.#.
.#.###############.#.
.#.................#.
.###################.
2....................
"""

OPEN = """\
...................3
....................
....................
....................
....................
....................
....................
....................
....................
....................
....................
1..................2
"""


def paper_geometry() -> tuple[Geometry, dict[str, Point]]:
    """The paper's 900 x 700 three-room environment, in world units (cells of 20, robots of 18).

    Walls and boxes stand on cell borders, so a robot beside a wall feels it at rest, as the paper's
    robots do (they sense an obstacle on contact); the triangle's sides are diagonal, so a robot finds
    most of them by bumping into them.
    """
    s = 20.0

    def block(r0: int, c0: int, r1: int, c1: int) -> tuple[Point, ...]:
        """Rows r0..r1-1 and columns c0..c1-1 of cells, as a rectangle."""
        return ((c0 * s, r0 * s), (c1 * s, r0 * s), (c1 * s, r1 * s), (c0 * s, r1 * s))

    polygons: tuple[tuple[Point, ...], ...] = (
        # the outer wall, one cell thick, inside the 900 x 700 floor
        block(0, 0, 1, 45), block(34, 0, 35, 45), block(0, 0, 35, 1), block(0, 44, 35, 45),
        # between the upper rooms and the lower room, with a 3-cell and a 4-cell door
        block(15, 0, 17, 7), block(15, 10, 17, 32), block(15, 36, 17, 45),
        # between the upper-left and the upper-right room
        block(0, 19, 15, 21),
        # the triangle in the lower room
        ((475.2, 390.7), (755.7, 627.2), (354.2, 627.2)),
        # boxes of 3 x 3 cells: one in the upper-left room, two upper right, three in the lower room
        block(6, 7, 9, 10), block(5, 27, 8, 30), block(7, 34, 10, 37),
        block(23, 8, 26, 11), block(22, 39, 25, 42), block(30, 12, 33, 15),
    )
    starts: dict[str, Point] = {"1": (30.0, 670.0), "2": (870.0, 670.0), "3": (870.0, 30.0)}
    return Geometry(900.0, 700.0, (), polygons), starts


def _paper(robot_diameter: float | None) -> FloorPlan:
    geometry, starts = paper_geometry()
    size = cell_size_of(robot_diameter)
    return build_plan(geometry, size, starts, name="paper", source="builtin:paper", snap_starts=True)


def _ascii(name: str, text: str) -> Callable[[float | None], FloorPlan]:
    def make(robot_diameter: float | None) -> FloorPlan:
        size = cell_size_of(robot_diameter)
        return parse_ascii(text, source=f"builtin:{name}", cell_size=size, name=name)

    return make


_BUILTINS: dict[str, tuple[str, Callable[[float | None], FloorPlan]]] = {
    "paper": ("the paper's 900 x 700 three-room plan with a triangle (geometric)", _paper),
    "gates": ("four rooms joined by 1-, 2- and 3-cell doors", _ascii("gates", GATES)),
    "tee1": ("a room with a 1-cell-wide T-shaped dead end", _ascii("tee1", TEE1)),
    "tee2": ("a room with a 2-cell-wide T-shaped dead end", _ascii("tee2", TEE2)),
    "tee3": ("a room with a 3-cell-wide T-shaped dead end", _ascii("tee3", TEE3)),
    "tees": ("a room with dead ends 1, 2 and 3 cells wide and one on its side", _ascii("tees", TEES)),
    "pillars": ("a room with pillars", _ascii("pillars", PILLARS)),
    "maze": ("a maze of one-cell corridors with loops", _ascii("maze", MAZE)),
    "cave": ("an irregular cave", _ascii("cave", CAVE)),
    "spiral": ("a one-cell spiral corridor", _ascii("spiral", SPIRAL)),
    "open": ("an open 12 x 20 room", _ascii("open", OPEN)),
}


def builtin_geometry(name: str) -> Geometry | None:
    """The geometry of a geometric built-in (``paper``), before its ground truth is computed; None for
    the others (ASCII: their cells are their characters)."""
    return paper_geometry()[0] if name == "paper" else None


def builtin_names() -> list[str]:
    """Names of the built-in scenarios, in a stable order."""
    return list(_BUILTINS)


def builtin_description(name: str) -> str:
    return _BUILTINS[name][0]


def load_builtin(name: str, robot_diameter: float | None = None) -> FloorPlan:
    """Build a built-in scenario; ``robot_diameter`` sets the cell size (default 20)."""
    if name not in _BUILTINS:
        raise MapError(name, f"no such built-in map (built-ins: {', '.join(_BUILTINS)})")
    return _BUILTINS[name][1](robot_diameter)
