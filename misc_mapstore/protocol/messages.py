"""Typed messages exchanged by the parts of a run (world, agents, store, control).

These dataclasses are the contract between processes; ``misc_mapstore.protocol.codec`` encodes and decodes them
(msgpack, with a schema name and version, validated on the way in).  Cells are ``(row, col)``, row 0
being the top line of the map.  Headings: 0 north (row - 1), 1 east (col + 1), 2 south, 3 west.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

from misc_mapstore.protocol.cells import Cell
from misc_mapstore.protocol.frozen import fast_init
from misc_mapstore.protocol.lattice import CellWrite, Delta, Snapshot


class Action(StrEnum):
    FORWARD = "forward"
    LEFT = "left"
    RIGHT = "right"
    WAIT = "wait"
    STOP = "stop"


class Phase(StrEnum):
    BOUNDARY = "boundary"
    ONLINE = "online"
    DETOUR = "detour"
    TO_GATE = "to-gate"
    TO_PLANNED = "to-planned"
    FALLBACK = "fallback"
    WAITING = "waiting"
    STOPPED = "stopped"
    DONE = "done"
    FAILED = "failed"


class Status(StrEnum):
    DONE = "done"
    STOPPED = "stopped"
    FAILED = "failed"
    RUNNING = "running"


MAX_SUSPECTS = 64  # (cell, side) pairs an announce carries at most


@fast_init
@dataclass(frozen=True, slots=True)
class Announce:
    """What a robot tells the others about itself: where it started, is, and goes next."""

    robot: str
    start: Cell
    cell: Cell
    target: Cell | None
    heading: int
    phase: str
    moving: bool = False  # True when this tick's action drives into ``target``
    goal: Cell | None = None  # where a trip in progress ends (the work it goes to)
    # cells it marked OBSTACLE by a bump that proved the move blocked, not the cell, each with the
    # covered side it will try it from before it ends: (cell, side) pairs.  Said so that a survivor
    # tries them if this robot fails first (nobody else knows them); () for nearly every robot
    suspects: tuple[tuple[Cell, Cell], ...] = ()


@fast_init
@dataclass(frozen=True, slots=True)
class Observation:
    """What a robot's own sensors say at the start of a tick.

    ``contacts`` are the bumper switches pressed at rest (subset of front/right/back/left);
    ``bumped`` is True when the last forward move was aborted by a front bump (the robot is back at
    the centre of the cell it left); ``bump_proof`` when, besides, the point where the bumper was pressed
    lies inside the body's place in the cell it drove towards (from the bumper's angle and how far the
    robot drove): that cell is blocked for sure.  A bump without it proves the move blocked, not the
    cell (geometry can stand between the two cells).
    """

    robot: str
    tick: int
    cell: Cell
    heading: int
    contacts: frozenset[str]
    bumped: bool = False
    bump_proof: bool = False


@fast_init
@dataclass(frozen=True, slots=True)
class ActionMsg:
    """A robot's action for one tick, with the sequence number of its last map delta."""

    robot: str
    tick: int
    action: str
    delta_seq: int
    announce: Announce
    fallback: bool = False  # this action is a move beyond the paper's rules (counted in the report)
    events: tuple[str, ...] = ()  # planner events: "hand-over", "gate-set R,C", "gate-closed R,C"
    cells: tuple[CellWrite, ...] = ()  # the cells of delta ``delta_seq`` when this tick wrote it (the world relays them)


@fast_init
@dataclass(frozen=True, slots=True)
class TickRobot:
    """Per robot in a Tick: its last delta sequence and announcement, and the deltas it wrote since the
    previous Tick (``(seq, cells)`` pairs, relayed by the world so an agent needs no other message)."""

    delta_seq: int
    announce: Announce | None
    deltas: tuple[tuple[int, tuple[CellWrite, ...]], ...] = ()


@fast_init
@dataclass(frozen=True, slots=True)
class Tick:
    """The world's clock message: who is alive, and what each robot declared last tick.

    An agent plans for ``tick`` only once its replica holds every robot's deltas up to
    ``robots[id].delta_seq``; ``announce`` relays what each robot said with its last action, so every
    agent plans on the same view, whatever the network.
    """

    tick: int
    sim_time: float
    robots: dict[str, TickRobot]
    live: tuple[str, ...]
    failed: tuple[str, ...]
    done: bool = False


@dataclass(frozen=True, slots=True)
class SpawnRequest:
    robot: str
    start: Cell | None
    nonce: str = ""


KILLED_BY_OPERATOR = "killed by the operator"
"""How a ``SpawnReply`` refusal's ``reason`` starts for a robot the operator killed (``misc-ctl kill``): the
agent of a killed robot, listed ``failed`` in a Tick, asks to rejoin and learns why from it."""


@dataclass(frozen=True, slots=True)
class SpawnReply:
    robot: str
    ok: bool
    cell: Cell | None
    heading: int
    reason: str = ""
    tick: int = 0
    rows: int = 0
    cols: int = 0
    cell_size: float = 0.0
    run: str = ""


@dataclass(frozen=True, slots=True)
class Progress:
    tick: int
    sim_time: float
    covered: int
    coverable: int
    live: tuple[str, ...]
    failed: tuple[str, ...]
    total_moves: int
    finished: bool = False


@dataclass(frozen=True, slots=True)
class SyncRequest:
    """Ask the store for what a replica misses: deltas above ``versions``, or a whole snapshot."""

    versions: dict[str, int] = field(default_factory=dict)
    want_snapshot: bool = True


@dataclass(frozen=True, slots=True)
class SyncReply:
    """The store's answer: a snapshot (when asked for, or when it lacks the history) and/or deltas.

    ``versions`` is the store's version vector when it answered (what it holds durably), so a replica
    knows which of its own deltas the store lacks and pushes them again.
    """

    snapshot: Snapshot | None
    deltas: tuple[Delta, ...] = ()
    versions: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Control:
    """A command from misc-ctl (or misc-sim) to the world: status, kill, add."""

    command: str  # "status" | "kill" | "add"
    robot: str = ""
    cell: Cell | None = None


@dataclass(frozen=True, slots=True)
class Gates:
    """A robot's private GATE cells (not part of the shared lattice), published for the viewer."""

    robot: str
    cells: tuple[Cell, ...]
