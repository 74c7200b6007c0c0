"""Built-in scenarios: the paper's three-room plan (geometric) and ASCII maps that exercise MISC.

- ``paper``: after the paper's section 5 and Figure 4: a 900 x 700 room (robot diameter 20, so
  35 x 45 cells) inside an outer wall, divided by 10-unit walls into an upper-left room, an
  upper-right room and a big lower room; the upper rooms open into the lower one through doors of 3
  and 4 cells, narrower than the rooms.  A large triangular obstacle stands in the lower room and a
  few small box obstacles are spread over all three.  Starts at three corners: 1 bottom-left,
  2 bottom-right, 3 top-right.  1112 coverable cells (the paper counts 1117).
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

from misc_world.floorplan.ascii import DEFAULT_CELL_SIZE, parse_ascii
from misc_world.floorplan.errors import MapError
from misc_world.floorplan.geometric import build_plan
from misc_world.floorplan.plan import FloorPlan, Geometry, Point, Wall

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
    """The paper's 900 x 700 three-room environment, in world units (robot diameter 20)."""
    t = 10.0

    def wall(a: Point, b: Point) -> Wall:
        return Wall(a, b, t)

    walls = (
        # outer wall, inside the 900 x 700 floor
        wall((5, 5), (895, 5)), wall((895, 5), (895, 695)), wall((895, 695), (5, 695)), wall((5, 695), (5, 5)),
        # between the upper rooms and the lower room, with a 3-cell and a 4-cell door
        wall((0, 320), (140, 320)), wall((240, 320), (640, 320)), wall((760, 320), (900, 320)),
        # between the upper-left and the upper-right room
        wall((400, 0), (400, 320)),
    )
    polygons: tuple[tuple[Point, ...], ...] = (
        ((480, 405), (735, 620), (370, 620)),  # the triangle (vertices off cell borders: no thin-wall pairs)
        ((150, 120), (190, 120), (190, 160), (150, 160)),  # upper-left room
        ((540, 100), (580, 100), (580, 140), (540, 140)),  # upper-right room
        ((690, 140), (730, 140), (730, 180), (690, 180)),
        ((160, 470), (200, 470), (200, 510), (160, 510)),  # lower room
        ((790, 440), (830, 440), (830, 480), (790, 480)),
        ((240, 600), (280, 600), (280, 640), (240, 640)),
    )
    starts: dict[str, Point] = {"1": (30.0, 670.0), "2": (870.0, 670.0), "3": (870.0, 30.0)}
    return Geometry(900.0, 700.0, walls, polygons), starts


def _paper(robot_diameter: float | None) -> FloorPlan:
    geometry, starts = paper_geometry()
    size = DEFAULT_CELL_SIZE if robot_diameter is None else robot_diameter
    return build_plan(geometry, size, starts, name="paper", source="builtin:paper")


def _ascii(name: str, text: str) -> Callable[[float | None], FloorPlan]:
    def make(robot_diameter: float | None) -> FloorPlan:
        size = DEFAULT_CELL_SIZE if robot_diameter is None else robot_diameter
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
