"""The run specification: the floor plan, the start cells and the kill/add events of one run, checked
once, whatever engine runs it.

``misc-sim`` builds one :class:`RunSpec` from its options (:func:`run_spec`) and hands it to the
in-process engine or to the distributed system.  Checked here, with one line each (:class:`SpecError`,
exit status 2): the map loads; the starts resolve (the map's marks, ``--start ID=ROW,COL``, spread
cells); a kill names a robot of the run (a start or an add); an add names a new robot and, when it
gives a cell, a free one.  Whether a cell is occupied when the add happens is the world's to say (the
report records an ``add-refused`` event).
"""

from __future__ import annotations

from argparse import ArgumentTypeError
from collections.abc import Sequence
from dataclasses import dataclass

from misc_mapstore.protocol.cells import Cell
from misc_world.floorplan.plan import FloorPlan


@dataclass(frozen=True, slots=True)
class Kill:
    """Robot ``robot`` fails at tick ``tick`` (before the robots plan that tick)."""

    robot: str
    tick: int


@dataclass(frozen=True, slots=True)
class Add:
    """Robot ``robot`` joins at tick ``tick``, on ``cell`` or (None) on a free cell the world picks."""

    robot: str
    tick: int
    cell: Cell | None = None


class SpecError(ValueError):
    """A run that cannot be specified: one line saying why."""


@dataclass(frozen=True)
class RunSpec:
    map_name: str
    plan: FloorPlan
    starts: dict[str, Cell]
    kills: tuple[Kill, ...] = ()
    adds: tuple[Add, ...] = ()
    notes: tuple[str, ...] = ()  # one line each, said before the run (``metrics.out_of_reach_note``)


def run_spec(map_name: str, robots: int, *, robot_diameter: float | None = None, starts: Sequence[str] = (),
             kills: Sequence[Kill] = (), adds: Sequence[Add] = ()) -> RunSpec:
    """Load and check a run (see the module doc); SpecError with one line otherwise."""
    from misc_world.floorplan import MapError, load
    from misc_world.floorplan.starts import parse_start, resolve_starts

    try:
        plan = load(map_name, robot_diameter)
        overrides = dict(parse_start(s) for s in starts)
        cells = resolve_starts(plan, robots, overrides)
    except (MapError, ArgumentTypeError, ValueError) as e:
        raise SpecError(str(e)) from None
    for a in adds:
        if a.cell is not None and not plan.is_free(a.cell):
            raise SpecError(f"--add {a.robot}@{a.tick}: cell {list(a.cell)} is blocked or outside the map")
        if a.robot in cells:
            raise SpecError(f"--add {a.robot}@{a.tick}: robot {a.robot} is already in the run")
    known = set(cells) | {a.robot for a in adds}
    for k in kills:
        if k.robot not in known:
            raise SpecError(f"--kill {k.robot}@{k.tick}: no robot {k.robot} in this run")
    from misc_world.core.metrics import out_of_reach_note
    from misc_world.floorplan.groundtruth import coverable

    sources = list(cells.values()) + [a.cell for a in adds if a.cell is not None]
    free = plan.rows * plan.cols - int(plan.blocked.sum())
    note = out_of_reach_note(free, int(coverable(plan, sources).sum())) if sources else ""
    return RunSpec(str(map_name), plan, cells, tuple(kills), tuple(adds), (note,) if note else ())
