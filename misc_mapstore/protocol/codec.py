"""The msgpack wire format of every message of a run, validated on the way in.

Each encoded message is a msgpack map carrying its schema name and version::

    {"schema": "misc-delta", "v": 1, "writer": "1", "seq": 7, "cells": [[3, 4, 3], [3, 5, 1]]}

``encode(msg)`` turns a message dataclass (``messages.py``, lattice ``Delta``/``Snapshot``)
into bytes; ``decode(data, Type)`` turns bytes into exactly that type or raises ``WireError(reason)``.
Decoding checks everything before it builds anything (types, with ``bool`` never taken for ``int``;
missing or extra fields; tuple shapes; cell bounds; state range; sizes; id formats; finite floats;
action and side names), so a bad message is never applied in part.

Nested values (the ``Announce`` of an action, the deltas and snapshot of a sync reply) are plain maps
without a schema header; only the outermost map carries ``schema`` and ``v``.
"""

from __future__ import annotations

import math
import threading
from typing import Any, TypeVar

import msgpack

from misc_mapstore.protocol.cells import SIDES, Cell
from misc_mapstore.protocol.keys import valid_run_id
from misc_mapstore.protocol.lattice import MAX_STATE, CellWrite, Delta, Snapshot, valid_writer_id
from misc_mapstore.protocol.messages import (
    MAX_SUSPECTS,
    Action,
    ActionMsg,
    Announce,
    Control,
    Gates,
    Observation,
    Progress,
    SpawnReply,
    SpawnRequest,
    SyncReply,
    SyncRequest,
    Tick,
    TickRobot,
)

T = TypeVar("T")

VERSION = 1
MAX_BYTES = 4 * 1024 * 1024  # default limit of one encoded message
# largest grid a distributed run takes (misc-sim, misc-world run, misc-mapstore refuse bigger maps at once):
# a snapshot carries a byte per cell in one message (below MAX_BYTES), and the world's ground truth and
# the agents' replicas are sized by it; 1000 x 1000 is what the system has been run on
MAX_GRID_CELLS = 1_000_000


def grid_size_error(rows: int, cols: int) -> str | None:
    """One line saying why a ``rows`` x ``cols`` grid is too large for a run, or None."""
    if rows * cols > MAX_GRID_CELLS:
        return (f"the map is {rows} x {cols} = {rows * cols:,} cells; the limit is {MAX_GRID_CELLS:,} cells "
                f"(e.g. 1000 x 1000): use a larger --robot-diameter or a smaller map")
    return None
MAX_DELTA_CELLS = 16384  # cells in one delta
MAX_WRITERS = 4096  # entries of a version vector, robots of a tick
MAX_INT = 2**62  # ticks, sequence numbers, counters
MAX_TEXT = 1024  # reason strings and the like
MAX_NAME = 64  # phase names, nonces
CONTROL_COMMANDS = ("status", "kill", "add")

_ACTIONS = frozenset(a.value for a in Action)
_SIDES = frozenset(SIDES)


class WireError(ValueError):
    """A message that does not decode to a valid value of the expected type."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


# ----------------------------------------------------------------------------------------- checks


class _Ctx:
    __slots__ = ("rows", "cols", "max_cells")

    def __init__(self, rows: int | None, cols: int | None, max_cells: int) -> None:
        self.rows = rows
        self.cols = cols
        self.max_cells = max_cells


def _fields(d: Any, names: frozenset[str], what: str) -> None:
    if type(d) is not dict:
        raise WireError(f"{what}: expected a map, got {type(d).__name__}")
    if d.keys() != names:
        keys = set(d.keys())
        missing = sorted(names - keys)
        extra = sorted(str(k) for k in keys - names)
        raise WireError(f"{what}: missing fields {missing}, unexpected fields {extra}")


def _int(v: Any, what: str, lo: int = 0, hi: int = MAX_INT) -> int:
    if type(v) is not int:
        raise WireError(f"{what}: expected an integer, got {type(v).__name__}")
    if not lo <= v <= hi:
        raise WireError(f"{what}: {v} outside {lo}..{hi}")
    return v


def _bool(v: Any, what: str) -> bool:
    if type(v) is not bool:
        raise WireError(f"{what}: expected a boolean, got {type(v).__name__}")
    return v


def _float(v: Any, what: str, lo: float = -math.inf) -> float:
    if type(v) is float or type(v) is int:
        f = float(v)
        if not math.isfinite(f):
            raise WireError(f"{what}: not a finite number")
        if f < lo:
            raise WireError(f"{what}: {f} below {lo}")
        return f
    raise WireError(f"{what}: expected a number, got {type(v).__name__}")


def _str(v: Any, what: str, max_len: int = MAX_TEXT) -> str:
    if type(v) is not str:
        raise WireError(f"{what}: expected a string, got {type(v).__name__}")
    if len(v) > max_len:
        raise WireError(f"{what}: longer than {max_len} characters")
    return v


# ids seen valid (a run's robot ids come back in every Tick): a set lookup instead of the pattern
_VALID_IDS: set[str] = set()


def _id(v: Any, what: str) -> str:
    if type(v) is str and v in _VALID_IDS:
        return v
    if not (type(v) is str and valid_writer_id(v)):
        raise WireError(f"{what}: bad id {v!r} (letters, digits, '_', '.', '-', at most 32)")
    if len(_VALID_IDS) < MAX_WRITERS:
        _VALID_IDS.add(v)
    return v


def _list(v: Any, what: str, max_len: int) -> list:
    if type(v) is not list:
        raise WireError(f"{what}: expected a list, got {type(v).__name__}")
    if len(v) > max_len:
        raise WireError(f"{what}: more than {max_len} entries")
    return v


def _ids(v: Any, what: str) -> tuple[str, ...]:
    if type(v) is list and len(v) <= MAX_WRITERS:  # ids seen before, all distinct: at once
        try:
            if _VALID_IDS.issuperset(v) and all(type(x) is str for x in v) and len(set(v)) == len(v):
                return tuple(v)
        except TypeError:  # an unhashable entry: the checks below say what is wrong
            pass
    items = _list(v, what, MAX_WRITERS)
    out = tuple(_id(x, what) for x in items)
    if len(set(out)) != len(out):
        raise WireError(f"{what}: duplicate ids")
    return out


def _cell(v: Any, ctx: _Ctx, what: str) -> Cell:
    if type(v) is not list or len(v) != 2:
        raise WireError(f"{what}: expected [row, col]")
    r, c = v
    if type(r) is not int or type(c) is not int:
        raise WireError(f"{what}: row and col must be integers")
    rows = MAX_INT if ctx.rows is None else ctx.rows
    cols = MAX_INT if ctx.cols is None else ctx.cols
    if not (0 <= r < rows and 0 <= c < cols):
        raise WireError(f"{what}: cell ({r}, {c}) outside the grid")
    return (r, c)


def _opt_cell(v: Any, ctx: _Ctx, what: str) -> Cell | None:
    return None if v is None else _cell(v, ctx, what)


def _versions(v: Any, what: str) -> dict[str, int]:
    if type(v) is not dict:
        raise WireError(f"{what}: expected a map, got {type(v).__name__}")
    if len(v) > MAX_WRITERS:
        raise WireError(f"{what}: more than {MAX_WRITERS} writers")
    for w, s in v.items():
        _id(w, f"{what} writer")
        _int(s, f"{what}[{w}]")
    return dict(v)


def _heading(v: Any, what: str) -> int:
    return _int(v, what, 0, 3)


# ------------------------------------------------------------------------------- body codecs
# Each type has fields (the body keys), to_body(obj) -> dict and from_body(d, ctx) -> obj; from_body
# is called after the key set was checked.


def _delta_from(d: dict, ctx: _Ctx) -> Delta:
    writer = d["writer"]
    if not (type(writer) is str and valid_writer_id(writer)):
        raise WireError(f"delta writer: bad id {writer!r}")
    seq = d["seq"]
    if type(seq) is not int or not 1 <= seq <= MAX_INT:
        raise WireError(f"delta seq: expected an integer 1..{MAX_INT}")
    return Delta(writer, seq, _cells(d["cells"], ctx, "delta cells"))


def _cells(cells: Any, ctx: _Ctx, what: str) -> tuple[CellWrite, ...]:
    """A list of ``[row, col, state]`` cell writes inside the grid."""
    if type(cells) is not list:
        raise WireError(f"{what}: expected a list")
    if len(cells) > ctx.max_cells:
        raise WireError(f"{what}: more than {ctx.max_cells} cells")
    rows = MAX_INT if ctx.rows is None else ctx.rows
    cols = MAX_INT if ctx.cols is None else ctx.cols
    out = []
    append = out.append
    for w in cells:
        if type(w) is list and len(w) == 3:  # the checks below, at once for a good cell
            r, c, s = w
            if (type(r) is int and type(c) is int and type(s) is int and 0 <= r < rows and 0 <= c < cols
                    and 0 <= s <= MAX_STATE):
                append((r, c, s))
                continue
        if type(w) is not list or len(w) != 3:
            raise WireError("delta cell: expected [row, col, state]")
        r, c, s = w
        if type(r) is not int or type(c) is not int or type(s) is not int:
            raise WireError("delta cell: row, col and state must be integers")
        if not (0 <= r < rows and 0 <= c < cols):
            raise WireError(f"delta cell ({r}, {c}) outside the grid")
        if not 0 <= s <= MAX_STATE:
            raise WireError(f"delta cell state {s} outside 0..{MAX_STATE}")
        out.append((r, c, s))
    return tuple(out)


def _delta_to(x: Delta) -> dict:
    return {"writer": x.writer, "seq": x.seq, "cells": [list(w) for w in x.cells]}


def _snapshot_from(d: dict, ctx: _Ctx) -> Snapshot:
    rows = _int(d["rows"], "snapshot rows", 1, MAX_BYTES)
    cols = _int(d["cols"], "snapshot cols", 1, MAX_BYTES)
    if ctx.rows is not None and rows != ctx.rows or ctx.cols is not None and cols != ctx.cols:
        raise WireError(f"snapshot size {rows} x {cols} does not match the grid {ctx.rows} x {ctx.cols}")
    cells = d["cells"]
    if type(cells) is not bytes:
        raise WireError("snapshot cells: expected bytes")
    if len(cells) != rows * cols:
        raise WireError(f"snapshot cells: {len(cells)} bytes, expected {rows * cols}")
    if cells and max(cells) > MAX_STATE:
        raise WireError(f"snapshot cells: a state above {MAX_STATE}")
    return Snapshot(rows, cols, cells, _versions(d["versions"], "snapshot versions"))


def _snapshot_to(x: Snapshot) -> dict:
    return {"rows": x.rows, "cols": x.cols, "cells": bytes(x.cells), "versions": dict(x.versions)}


def _announce_from(d: dict, ctx: _Ctx) -> Announce:
    a = _announce_fast(d, MAX_INT if ctx.rows is None else ctx.rows, MAX_INT if ctx.cols is None else ctx.cols)
    return a if a is not None else _announce_checked(d, ctx)


def _fast_cell(v: Any, rows: int, cols: int) -> Cell | None:
    """``_cell`` for a good cell (None for anything else, which ``_cell`` then reports)."""
    if type(v) is list and len(v) == 2:
        r, c = v
        if type(r) is int and type(c) is int and 0 <= r < rows and 0 <= c < cols:
            return (r, c)
    return None


def _announce_fast(d: dict, rows: int, cols: int) -> Announce | None:
    """The announce when every check of ``_announce_checked`` passes, else None (that one then says
    what is wrong): the same checks, without a call per field."""
    robot, start, cell, target = d["robot"], d["start"], d["cell"], d["target"]
    heading, phase, moving, goal = d["heading"], d["phase"], d["moving"], d["goal"]
    if not (type(robot) is str and robot in _VALID_IDS and type(heading) is int and 0 <= heading <= 3
            and type(phase) is str and len(phase) <= MAX_NAME and type(moving) is bool):
        return None
    start = _fast_cell(start, rows, cols)
    cell = _fast_cell(cell, rows, cols)
    if start is None or cell is None:
        return None
    if target is not None:
        target = _fast_cell(target, rows, cols)
        if target is None:
            return None
    if goal is not None:
        goal = _fast_cell(goal, rows, cols)
        if goal is None:
            return None
    sus = d["suspects"]
    if type(sus) is not list or len(sus) > MAX_SUSPECTS:
        return None
    if sus:
        pairs = []
        for x in sus:
            if type(x) is not list or len(x) != 2:
                return None
            n, m = _fast_cell(x[0], rows, cols), _fast_cell(x[1], rows, cols)
            if n is None or m is None:
                return None
            pairs.append((n, m))
        return Announce(robot, start, cell, target, heading, phase, moving, goal, tuple(pairs))
    return Announce(robot, start, cell, target, heading, phase, moving, goal)


def _announce_checked(d: dict, ctx: _Ctx) -> Announce:
    return Announce(
        robot=_id(d["robot"], "announce robot"),
        start=_cell(d["start"], ctx, "announce start"),
        cell=_cell(d["cell"], ctx, "announce cell"),
        target=_opt_cell(d["target"], ctx, "announce target"),
        heading=_heading(d["heading"], "announce heading"),
        phase=_str(d["phase"], "announce phase", MAX_NAME),
        moving=_bool(d["moving"], "announce moving"),
        goal=_opt_cell(d["goal"], ctx, "announce goal"),
        suspects=_suspects(d["suspects"], ctx),
    )


def _suspects(v: Any, ctx: _Ctx) -> tuple[tuple[Cell, Cell], ...]:
    if type(v) is not list or len(v) > MAX_SUSPECTS:
        raise WireError(f"announce suspects: expected a list of at most {MAX_SUSPECTS} [cell, side] pairs")
    out = []
    for x in v:
        if type(x) is not list or len(x) != 2:
            raise WireError("announce suspects: expected [cell, side] pairs")
        out.append((_cell(x[0], ctx, "announce suspect cell"), _cell(x[1], ctx, "announce suspect side")))
    return tuple(out)


def _announce_to(x: Announce) -> dict:
    return {
        "robot": x.robot,
        "start": list(x.start),
        "cell": list(x.cell),
        "target": None if x.target is None else list(x.target),
        "heading": x.heading,
        "phase": str(x.phase),
        "moving": bool(x.moving),
        "goal": None if x.goal is None else list(x.goal),
        "suspects": [[list(n), list(m)] for n, m in x.suspects],
    }


def _nested(v: Any, ctx: _Ctx, codec: _Codec, what: str) -> Any:
    _fields(v, codec.fields, what)
    return codec.from_body(v, ctx)


def _obs_fast(d: dict, ctx: _Ctx) -> Observation | None:
    """The observation when every check of ``_obs_from`` passes, else None (that one then says what
    is wrong): the same checks, with fewer calls for the message every robot gets every tick."""
    robot, tick, heading, contacts = d["robot"], d["tick"], d["heading"], d["contacts"]
    bumped, proof = d["bumped"], d.get("bump_proof", False)
    if not (type(robot) is str and robot in _VALID_IDS and type(tick) is int and 0 <= tick <= MAX_INT
            and type(heading) is int and 0 <= heading <= 3 and type(bumped) is bool and type(proof) is bool
            and type(contacts) is list and len(contacts) <= 4):
        return None
    for c in contacts:
        if type(c) is not str or c not in _SIDES:
            return None
    cell = _fast_cell(d["cell"], MAX_INT if ctx.rows is None else ctx.rows, MAX_INT if ctx.cols is None else ctx.cols)
    if cell is None:
        return None
    sides = frozenset(contacts)
    if len(sides) != len(contacts):
        return None
    return Observation(robot, tick, cell, heading, sides, bumped, proof)


def _obs_from(d: dict, ctx: _Ctx) -> Observation:
    fast = _obs_fast(d, ctx)
    if fast is not None:
        return fast
    contacts = _list(d["contacts"], "obs contacts", 4)
    for s in contacts:
        if type(s) is not str or s not in _SIDES:
            raise WireError(f"obs contacts: bad side {s!r} (one of {', '.join(SIDES)})")
    if len(set(contacts)) != len(contacts):
        raise WireError("obs contacts: duplicate side")
    return Observation(
        robot=_id(d["robot"], "obs robot"),
        tick=_int(d["tick"], "obs tick"),
        cell=_cell(d["cell"], ctx, "obs cell"),
        heading=_heading(d["heading"], "obs heading"),
        contacts=frozenset(contacts),
        bumped=_bool(d["bumped"], "obs bumped"),
        bump_proof=_bool(d.get("bump_proof", False), "obs bump_proof"),
    )


def _obs_to(x: Observation) -> dict:
    return {
        "robot": x.robot,
        "tick": x.tick,
        "cell": list(x.cell),
        "heading": x.heading,
        "contacts": sorted(x.contacts, key=SIDES.index),
        "bumped": x.bumped,
        "bump_proof": x.bump_proof,
    }


def _action_from(d: dict, ctx: _Ctx) -> ActionMsg:
    fast = _action_fast(d, ctx)
    if fast is not None:
        return fast
    robot = _id(d["robot"], "action robot")
    action = d["action"]
    if type(action) is not str or action not in _ACTIONS:
        raise WireError(f"action: bad action {action!r} (one of {', '.join(sorted(_ACTIONS))})")
    announce = _nested(d["announce"], ctx, ANNOUNCE, "action announce")
    if announce.robot != robot:
        raise WireError(f"action: announce of robot {announce.robot!r} in an action of {robot!r}")
    return ActionMsg(
        robot=robot,
        tick=_int(d["tick"], "action tick"),
        action=action,
        delta_seq=_int(d["delta_seq"], "action delta_seq"),
        announce=announce,
        fallback=_bool(d["fallback"], "action fallback"),
        events=_events(d["events"]),
        cells=_cells(d.get("cells", []), ctx, "action cells"),
    )


# planner events in one action: a robot at a dead end closes every GATE of its stack whose sides are done
# in one tick, one event each (17 on a 9,080-cell plan of rooms with 8 robots; the limit was 16, and
# such an action was refused as malformed: the robot missed its deadline and was failed, QA session 14);
# as many as the cells of a delta (16384 events of at most MAX_NAME characters stay well below MAX_BYTES)
MAX_EVENTS = MAX_DELTA_CELLS


def _action_fast(d: dict, ctx: _Ctx) -> ActionMsg | None:
    """The action when every check of ``_action_from`` passes, else None (that one then says what is
    wrong): the same checks, with fewer calls for the message every robot sends every tick."""
    robot, action, a, tick, seq = d["robot"], d["action"], d["announce"], d["tick"], d["delta_seq"]
    fallback, events = d["fallback"], d["events"]
    if not (type(robot) is str and robot in _VALID_IDS and type(action) is str and action in _ACTIONS
            and type(a) is dict and a.keys() == ANNOUNCE.fields and type(tick) is int and 0 <= tick <= MAX_INT
            and type(seq) is int and 0 <= seq <= MAX_INT and type(fallback) is bool
            and type(events) is list and len(events) <= MAX_EVENTS):
        return None
    for e in events:
        if type(e) is not str or len(e) > MAX_NAME:
            return None
    ann = _announce_fast(a, MAX_INT if ctx.rows is None else ctx.rows, MAX_INT if ctx.cols is None else ctx.cols)
    if ann is None or ann.robot != robot:
        return None
    return ActionMsg(robot, tick, action, seq, ann, fallback, tuple(events),
                     _cells(d.get("cells", []), ctx, "action cells"))


def _events(v: Any) -> tuple[str, ...]:
    if type(v) is not list or len(v) > MAX_EVENTS:
        raise WireError(f"action events: expected a list of at most {MAX_EVENTS} strings")
    return tuple(_str(e, "action event", MAX_NAME) for e in v)


def _action_to(x: ActionMsg) -> dict:
    return {
        "robot": x.robot,
        "tick": x.tick,
        "action": str(x.action),
        "delta_seq": x.delta_seq,
        "announce": _announce_to(x.announce),
        "fallback": bool(x.fallback),
        "events": list(x.events),
        "cells": [list(w) for w in x.cells],
    }


_TICK_ROBOT_FIELDS = frozenset(("delta_seq", "announce", "deltas"))
_TICK_ROBOT_REQUIRED = frozenset(("delta_seq", "announce"))
MAX_RELAYED = 64  # deltas of one robot in one Tick


def _relayed(v: Any, ctx: _Ctx, rid: str) -> tuple[tuple[int, tuple], ...]:
    """A Tick's relayed deltas of one robot: a list of ``[seq, cells]``."""
    if type(v) is not list or len(v) > MAX_RELAYED:
        raise WireError(f"tick robot {rid} deltas: expected a list of at most {MAX_RELAYED} [seq, cells]")
    out = []
    for x in v:
        if type(x) is not list or len(x) != 2:
            raise WireError(f"tick robot {rid} delta: expected [seq, cells]")
        seq = _int(x[0], f"tick robot {rid} delta seq", 1)
        out.append((seq, _cells(x[1], ctx, f"tick robot {rid} delta cells")))
    return tuple(out)


def _tick_from(d: dict, ctx: _Ctx) -> Tick:
    robots_in = d["robots"]
    if type(robots_in) is not dict:
        raise WireError("tick robots: expected a map")
    if len(robots_in) > MAX_WRITERS:
        raise WireError(f"tick robots: more than {MAX_WRITERS}")
    rows = MAX_INT if ctx.rows is None else ctx.rows
    cols = MAX_INT if ctx.cols is None else ctx.cols
    robots = _tick_robots_checked(robots_in, ctx, rows, cols)
    return Tick(**_clock_from(d, "tick"), robots=robots, done=_bool(d["done"], "tick done"))


_TICK_HEADER = frozenset(("tick", "sim_time", "robots", "live", "failed", "done", "schema", "v"))


def _tick_fast(data: Any, max_bytes: int, rows: int | None, cols: int | None, max_cells: int) -> Tick | None:
    """``decode(data, Tick)`` when every check passes, else None (``decode`` then takes the checked path,
    which says what is wrong): the bytes unpacked with msgpack arrays as tuples, so that the cells,
    writes and deltas of the message are the decoded value's own tuples, checked, not built again (a
    Tick carries every robot's announce and deltas, decoded by every agent: K x K a tick)."""
    buf = _as_bytes(data)
    if len(buf) > max_bytes:
        return None
    try:
        d = msgpack.unpackb(buf, raw=False, use_list=False, strict_map_key=True)
    except Exception:  # noqa: BLE001 - the checked path says what is wrong
        return None
    if type(d) is not dict or d.keys() != _TICK_HEADER or d["schema"] != "misc-tick":
        return None
    v, tick, sim_time, robots_in = d["v"], d["tick"], d["sim_time"], d["robots"]
    live, failed, done = d["live"], d["failed"], d["done"]
    if not (type(v) is int and v == VERSION and type(tick) is int and 0 <= tick <= MAX_INT and type(done) is bool
            and (type(sim_time) is float or type(sim_time) is int) and type(robots_in) is dict
            and len(robots_in) <= MAX_WRITERS and type(live) is tuple and len(live) <= MAX_WRITERS
            and type(failed) is tuple and len(failed) <= MAX_WRITERS):
        return None
    sim_time = float(sim_time)
    if not (math.isfinite(sim_time) and sim_time >= 0.0):
        return None
    try:  # ids seen before (checked against their pattern then), all distinct
        if not (_VALID_IDS.issuperset(live) and _VALID_IDS.issuperset(failed)):
            return None
    except TypeError:  # an unhashable entry
        return None
    for ids in (live, failed):
        for x in ids:
            if type(x) is not str:
                return None
        if len(set(ids)) != len(ids):
            return None
    robots = _tick_robots_fast(robots_in, MAX_INT if rows is None else rows, MAX_INT if cols is None else cols,
                               max_cells)
    if robots is None:
        return None
    return Tick(tick, sim_time, robots, live, failed, done)


def _tick_robots_checked(robots_in: dict, ctx: _Ctx, rows: int, cols: int) -> dict[str, TickRobot]:
    """A Tick's robot entries one by one, field by field (where ``_tick_robots_fast`` declined): raises
    ``WireError`` saying what is wrong."""
    robots: dict[str, TickRobot] = {}
    for rid, tr in robots_in.items():
        _id(rid, "tick robot id")
        if type(tr) is not dict or not _TICK_ROBOT_REQUIRED <= tr.keys() <= _TICK_ROBOT_FIELDS:
            _fields(tr, _TICK_ROBOT_FIELDS, f"tick robot {rid}")
        a = tr["announce"]
        ann = None if a is None else _nested(a, ctx, ANNOUNCE, f"tick robot {rid} announce")
        if ann is not None and ann.robot != rid:
            raise WireError(f"tick robot {rid}: announce of robot {ann.robot!r}")
        robots[rid] = TickRobot(_int(tr["delta_seq"], f"tick robot {rid} delta_seq"), ann,
                                _relayed(tr.get("deltas", []), ctx, rid))
    return robots


def _tick_robots_fast(robots_in: dict, rows: int, cols: int, max_cells: int) -> dict[str, TickRobot] | None:
    """Every robot entry of a Tick unpacked with arrays as tuples (``_tick_fast``) when each passes every
    check of ``_tick_robots_checked`` (which takes arrays as lists), else None (that one then says what
    is wrong): the same checks written out in one function, no call per entry, announce or cell, and
    the message's own tuples kept (a cell, a write, a delta's cells, the deltas), none built again."""
    out: dict[str, TickRobot] = {}
    ids, fields, required, ann_fields = _VALID_IDS, _TICK_ROBOT_FIELDS, _TICK_ROBOT_REQUIRED, ANNOUNCE.fields
    t_str, t_int, t_tuple, t_dict, t_bool = str, int, tuple, dict, bool
    max_int, max_name, max_state = MAX_INT, MAX_NAME, MAX_STATE
    mk_robot, mk_announce = TickRobot, Announce
    for rid, tr in robots_in.items():
        if type(rid) is not t_str or rid not in ids or type(tr) is not t_dict:
            return None
        n = len(tr)
        if not (n == 3 and tr.keys() == fields or n == 2 and tr.keys() == required):
            return None
        seq = tr["delta_seq"]
        if type(seq) is not t_int or not 0 <= seq <= max_int:
            return None
        a = tr["announce"]
        if a is None:
            ann = None
        else:
            if type(a) is not t_dict or a.keys() != ann_fields:
                return None
            robot, start, cell, target = a["robot"], a["start"], a["cell"], a["target"]
            heading, phase, moving, goal = a["heading"], a["phase"], a["moving"], a["goal"]
            # robot == rid: rid is a str known valid, so robot is that id (the announce of robot rid)
            if not (type(robot) is t_str and robot == rid and type(heading) is t_int and 0 <= heading <= 3
                    and type(phase) is t_str and len(phase) <= max_name and type(moving) is t_bool
                    and type(start) is t_tuple and len(start) == 2 and type(cell) is t_tuple and len(cell) == 2):
                return None
            sr, sc = start
            cr, cc = cell
            if not (type(sr) is t_int and type(sc) is t_int and type(cr) is t_int and type(cc) is t_int
                    and 0 <= sr < rows and 0 <= sc < cols and 0 <= cr < rows and 0 <= cc < cols):
                return None
            if target is not None:
                if type(target) is not t_tuple or len(target) != 2:
                    return None
                x, y = target
                if not (type(x) is t_int and type(y) is t_int and 0 <= x < rows and 0 <= y < cols):
                    return None
            if goal is not None:
                if type(goal) is not t_tuple or len(goal) != 2:
                    return None
                x, y = goal
                if not (type(x) is t_int and type(y) is t_int and 0 <= x < rows and 0 <= y < cols):
                    return None
            sus = a["suspects"]
            if type(sus) is not t_tuple or len(sus) > MAX_SUSPECTS:
                return None
            for pair in sus:  # ((row, col), (row, col)) pairs, kept as they are
                if type(pair) is not t_tuple or len(pair) != 2:
                    return None
                for x in pair:
                    if type(x) is not t_tuple or len(x) != 2:
                        return None
                    r, c = x
                    if not (type(r) is t_int and type(c) is t_int and 0 <= r < rows and 0 <= c < cols):
                        return None
            ann = mk_announce(robot, start, cell, target, heading, phase, moving, goal, sus)
        if n == 2:
            out[rid] = mk_robot(seq, ann, ())
            continue
        deltas = tr["deltas"]
        if type(deltas) is not t_tuple or len(deltas) > MAX_RELAYED:
            return None
        for x in deltas:
            if type(x) is not t_tuple or len(x) != 2:
                return None
            dseq, cells = x
            if type(dseq) is not t_int or not 1 <= dseq <= max_int or type(cells) is not t_tuple \
                    or len(cells) > max_cells:
                return None
            for w in cells:
                if type(w) is not t_tuple or len(w) != 3:
                    return None
                r, c, st = w
                if not (type(r) is t_int and type(c) is t_int and type(st) is t_int and 0 <= r < rows
                        and 0 <= c < cols and 0 <= st <= max_state):
                    return None
        out[rid] = mk_robot(seq, ann, deltas)
    return out


def _clock_from(d: dict, what: str) -> dict:
    """The clock's fields a Tick and a Progress share, checked alike: tick, sim_time, live, failed."""
    return {"tick": _int(d["tick"], f"{what} tick"), "sim_time": _float(d["sim_time"], f"{what} sim_time", 0.0),
            "live": _ids(d["live"], f"{what} live"), "failed": _ids(d["failed"], f"{what} failed")}


def _tick_to(x: Tick) -> dict:
    return {
        "tick": x.tick,
        "sim_time": float(x.sim_time),
        "robots": {
            rid: {
                "delta_seq": tr.delta_seq,
                "announce": None if tr.announce is None else _announce_to(tr.announce),
                "deltas": [[seq, [list(w) for w in cells]] for seq, cells in tr.deltas],
            }
            for rid, tr in x.robots.items()
        },
        "live": list(x.live),
        "failed": list(x.failed),
        "done": x.done,
    }


def _spawn_from(d: dict, ctx: _Ctx) -> SpawnRequest:
    return SpawnRequest(
        robot=_id(d["robot"], "spawn robot"),
        start=_opt_cell(d["start"], ctx, "spawn start"),
        nonce=_str(d["nonce"], "spawn nonce", MAX_NAME),
    )


def _spawn_to(x: SpawnRequest) -> dict:
    return {"robot": x.robot, "start": None if x.start is None else list(x.start), "nonce": x.nonce}


def _spawn_reply_from(d: dict, ctx: _Ctx) -> SpawnReply:
    run = _str(d["run"], "spawn-reply run", MAX_NAME)
    if run and not valid_run_id(run):
        raise WireError(f"spawn-reply run: bad run id {run!r}")
    return SpawnReply(
        robot=_id(d["robot"], "spawn-reply robot"),
        ok=_bool(d["ok"], "spawn-reply ok"),
        cell=_opt_cell(d["cell"], ctx, "spawn-reply cell"),
        heading=_heading(d["heading"], "spawn-reply heading"),
        reason=_str(d["reason"], "spawn-reply reason"),
        tick=_int(d["tick"], "spawn-reply tick"),
        rows=_int(d["rows"], "spawn-reply rows", 0, MAX_BYTES),
        cols=_int(d["cols"], "spawn-reply cols", 0, MAX_BYTES),
        cell_size=_float(d["cell_size"], "spawn-reply cell_size", 0.0),
        run=run,
    )


def _spawn_reply_to(x: SpawnReply) -> dict:
    return {
        "robot": x.robot,
        "ok": x.ok,
        "cell": None if x.cell is None else list(x.cell),
        "heading": x.heading,
        "reason": x.reason,
        "tick": x.tick,
        "rows": x.rows,
        "cols": x.cols,
        "cell_size": float(x.cell_size),
        "run": x.run,
    }


def _progress_from(d: dict, ctx: _Ctx) -> Progress:
    return Progress(
        **_clock_from(d, "progress"),
        covered=_int(d["covered"], "progress covered"),
        coverable=_int(d["coverable"], "progress coverable"),
        total_moves=_int(d["total_moves"], "progress total_moves"),
        finished=_bool(d["finished"], "progress finished"),
    )


def _progress_to(x: Progress) -> dict:
    return {
        "tick": x.tick,
        "sim_time": float(x.sim_time),
        "covered": x.covered,
        "coverable": x.coverable,
        "live": list(x.live),
        "failed": list(x.failed),
        "total_moves": x.total_moves,
        "finished": x.finished,
    }


def _sync_request_from(d: dict, ctx: _Ctx) -> SyncRequest:
    return SyncRequest(
        versions=_versions(d["versions"], "sync-request versions"),
        want_snapshot=_bool(d["want_snapshot"], "sync-request want_snapshot"),
    )


def _sync_request_to(x: SyncRequest) -> dict:
    return {"versions": dict(x.versions), "want_snapshot": x.want_snapshot}


def _sync_reply_from(d: dict, ctx: _Ctx) -> SyncReply:
    s = d["snapshot"]
    snap = None if s is None else _nested(s, ctx, SNAPSHOT, "sync-reply snapshot")
    items = d["deltas"]
    if type(items) is not list:
        raise WireError("sync-reply deltas: expected a list")
    deltas = tuple(_nested(x, ctx, DELTA, "sync-reply delta") for x in items)
    return SyncReply(snapshot=snap, deltas=deltas, versions=_versions(d["versions"], "sync-reply versions"))


def _sync_reply_to(x: SyncReply) -> dict:
    return {
        "snapshot": None if x.snapshot is None else _snapshot_to(x.snapshot),
        "deltas": [_delta_to(y) for y in x.deltas],
        "versions": dict(x.versions),
    }


def _control_from(d: dict, ctx: _Ctx) -> Control:
    command = d["command"]
    if type(command) is not str or command not in CONTROL_COMMANDS:
        raise WireError(f"control: bad command {command!r} (one of {', '.join(CONTROL_COMMANDS)})")
    robot = _str(d["robot"], "control robot", MAX_NAME)
    if robot:
        _id(robot, "control robot")
    return Control(command=command, robot=robot, cell=_opt_cell(d["cell"], ctx, "control cell"))


def _control_to(x: Control) -> dict:
    return {"command": x.command, "robot": x.robot, "cell": None if x.cell is None else list(x.cell)}


def _gates_from(d: dict, ctx: _Ctx) -> Gates:
    items = _list(d["cells"], "gates cells", ctx.max_cells)
    return Gates(robot=_id(d["robot"], "gates robot"), cells=tuple(_cell(x, ctx, "gates cell") for x in items))


def _gates_to(x: Gates) -> dict:
    return {"robot": x.robot, "cells": [list(c) for c in x.cells]}


# ---------------------------------------------------------------------------------- registry


class _Codec:
    __slots__ = ("type", "schema", "fields", "header_fields", "optional", "to_body", "from_body")

    def __init__(self, typ: type, schema: str, fields: tuple[str, ...], to_body, from_body,
                 optional: tuple[str, ...] = ()) -> None:
        self.type = typ
        self.schema = schema
        self.fields = frozenset(fields)
        self.header_fields = frozenset(fields) | {"schema", "v"}
        self.optional = frozenset(optional)  # fields added within version 1: always written, may be absent
        self.to_body = to_body
        self.from_body = from_body


DELTA = _Codec(Delta, "misc-delta", ("writer", "seq", "cells"), _delta_to, _delta_from)
SNAPSHOT = _Codec(Snapshot, "misc-snapshot", ("rows", "cols", "cells", "versions"), _snapshot_to, _snapshot_from)
ANNOUNCE = _Codec(
    Announce, "misc-announce", ("robot", "start", "cell", "target", "heading", "phase", "moving", "goal",
                                "suspects"),
    _announce_to, _announce_from
)
_CODECS: tuple[_Codec, ...] = (
    DELTA,
    SNAPSHOT,
    ANNOUNCE,
    _Codec(SyncRequest, "misc-sync-request", ("versions", "want_snapshot"), _sync_request_to, _sync_request_from),
    _Codec(
        SyncReply,
        "misc-sync-reply",
        ("snapshot", "deltas", "versions"),
        _sync_reply_to,
        _sync_reply_from,
    ),
    _Codec(Observation, "misc-obs", ("robot", "tick", "cell", "heading", "contacts", "bumped", "bump_proof"),
           _obs_to, _obs_from, optional=("bump_proof",)),
    _Codec(ActionMsg, "misc-action", ("robot", "tick", "action", "delta_seq", "announce", "fallback", "events",
                                       "cells"), _action_to, _action_from, optional=("cells",)),
    _Codec(Tick, "misc-tick", ("tick", "sim_time", "robots", "live", "failed", "done"), _tick_to, _tick_from),
    _Codec(SpawnRequest, "misc-spawn", ("robot", "start", "nonce"), _spawn_to, _spawn_from),
    _Codec(
        SpawnReply,
        "misc-spawn-reply",
        ("robot", "ok", "cell", "heading", "reason", "tick", "rows", "cols", "cell_size", "run"),
        _spawn_reply_to,
        _spawn_reply_from,
    ),
    _Codec(
        Progress,
        "misc-progress",
        ("tick", "sim_time", "covered", "coverable", "live", "failed", "total_moves", "finished"),
        _progress_to,
        _progress_from,
    ),
    _Codec(Control, "misc-control", ("command", "robot", "cell"), _control_to, _control_from),
    _Codec(Gates, "misc-gates", ("robot", "cells"), _gates_to, _gates_from),
)
_BY_TYPE: dict[type, _Codec] = {c.type: c for c in _CODECS}
_BY_SCHEMA: dict[str, _Codec] = {c.schema: c for c in _CODECS}

MESSAGE_TYPES: tuple[type, ...] = tuple(c.type for c in _CODECS)
SCHEMAS: dict[type, str] = {c.type: c.schema for c in _CODECS}


def schema_of(typ: type) -> str:
    """The schema name of a message type (e.g. ``Delta`` -> ``"misc-delta"``)."""
    return _BY_TYPE[typ].schema


# -------------------------------------------------------------------------------------- API


def encode(msg: Any) -> bytes:
    """Encode a message dataclass as a msgpack map with ``schema`` and ``v``."""
    codec = _BY_TYPE.get(type(msg))
    if codec is None:
        raise WireError(f"no wire format for {type(msg).__name__}")
    body = codec.to_body(msg)
    body["schema"] = codec.schema
    body["v"] = VERSION
    try:
        packer = _PACKERS.packer
    except AttributeError:
        packer = _PACKERS.packer = msgpack.Packer(use_bin_type=True)
    return packer.pack(body)


# one msgpack Packer per thread, made once (``msgpack.packb`` makes one, and its buffer, per call; a
# Packer resets itself after each pack and after a failed one)
_PACKERS = threading.local()


def _as_bytes(data: Any) -> bytes | bytearray | memoryview:
    if isinstance(data, bytes | bytearray | memoryview):
        return data
    to_bytes = getattr(data, "to_bytes", None)  # zenoh.ZBytes
    if to_bytes is not None and not isinstance(data, int):
        try:
            out = to_bytes()
        except Exception as e:  # noqa: BLE001
            raise WireError(f"payload not readable as bytes: {e}") from None
        if isinstance(out, bytes):
            return out
    raise WireError(f"expected bytes, got {type(data).__name__}")


def _unpack(data: Any, max_bytes: int) -> dict:
    buf = _as_bytes(data)
    if len(buf) > max_bytes:
        raise WireError(f"message of {len(buf)} bytes exceeds the limit of {max_bytes}")
    try:
        d = msgpack.unpackb(buf, raw=False, use_list=True, strict_map_key=True)
    except Exception as e:  # noqa: BLE001 - any failure of the unpacker is a bad message
        if buf[:1] in (b"{", b"["):  # the JSON form of a message, sent where msgpack is expected
            raise WireError("not msgpack: a JSON payload? this key takes the msgpack form of the message "
                            "(JSON is taken by the ctl queryable only; docs/protocol.md)") from None
        raise WireError(f"not msgpack: {type(e).__name__}: {e}") from None
    if type(d) is not dict:
        raise WireError(f"expected a msgpack map, got {type(d).__name__}")
    return d


def _body(d: dict, codec: _Codec, ctx: _Ctx) -> Any:
    schema = d.get("schema")
    if schema != codec.schema:
        raise WireError(f"expected schema {codec.schema!r}, got {schema!r}")
    v = d.get("v")
    if type(v) is not int or v != VERSION:
        raise WireError(f"{codec.schema}: unsupported version {v!r} (expected {VERSION})")
    if d.keys() != codec.header_fields and not (
            codec.optional and codec.header_fields - codec.optional <= d.keys() <= codec.header_fields):
        _fields(d, codec.header_fields, codec.schema)
    try:
        return codec.from_body(d, ctx)
    except WireError:
        raise
    except Exception as e:  # noqa: BLE001 - a validator bug must still surface as a bad message
        raise WireError(f"{codec.schema}: {type(e).__name__}: {e}") from None


def decode(
    data: bytes | bytearray | memoryview,
    expected: type[T],
    *,
    max_bytes: int = MAX_BYTES,
    rows: int | None = None,
    cols: int | None = None,
    max_cells: int = MAX_DELTA_CELLS,
) -> T:
    """Decode and fully validate a message of type ``expected``; raise ``WireError`` otherwise.

    ``rows``/``cols`` bound every cell (cells are always non-negative); ``max_cells`` bounds the cells
    of a delta (and of a gates message).  ``data`` may also be a ``zenoh.ZBytes``.
    """
    if expected is Tick:  # every agent's message of every tick: the tuple-form fast path first
        tick = _tick_fast(data, max_bytes, rows, cols, max_cells)
        if tick is not None:
            return tick
    codec = _BY_TYPE.get(expected)
    if codec is None:
        raise WireError(f"no wire format for {getattr(expected, '__name__', expected)!r}")
    return _body(_unpack(data, max_bytes), codec, _Ctx(rows, cols, max_cells))


def decode_any(
    data: bytes | bytearray | memoryview,
    *,
    max_bytes: int = MAX_BYTES,
    rows: int | None = None,
    cols: int | None = None,
    max_cells: int = MAX_DELTA_CELLS,
) -> Any:
    """Decode a message of any known schema (for tools and viewers)."""
    d = _unpack(data, max_bytes)
    schema = d.get("schema")
    codec = _BY_SCHEMA.get(schema) if type(schema) is str else None
    if codec is None:
        raise WireError(f"unknown schema {schema!r}")
    return _body(d, codec, _Ctx(rows, cols, max_cells))


def robot_delta(
    data: bytes | bytearray | memoryview,
    kind: type[Delta] | type[ActionMsg],
    key_robot: str | None,
    *,
    max_bytes: int = MAX_BYTES,
    rows: int | None = None,
    cols: int | None = None,
) -> Delta | None:
    """The delta a robot's message carries, decoded and checked against the key it came on: a
    ``misc-delta/1`` from ``misc/R/robot/<id>/delta``, or the ``cells`` of a ``misc-action/1`` from
    ``misc/R/robot/<id>/action`` (delta ``delta_seq`` of that robot; None when it has no cells).
    ``key_robot`` is the ``<id>`` of the key.  Raises ``WireError``: a bad message, a key without a
    valid robot id, a message for another robot, or cells with ``delta_seq`` 0."""
    msg = decode(data, kind, max_bytes=max_bytes, rows=rows, cols=cols)
    what = "delta" if kind is Delta else "action"
    if key_robot is None or not valid_writer_id(key_robot):
        raise WireError(f"{what} on a key without a valid robot id ({key_robot!r})")
    if isinstance(msg, Delta):
        if msg.writer != key_robot:
            raise WireError(f"writer {msg.writer!r} claims a delta on robot {key_robot!r}'s key")
        return msg
    if msg.robot != key_robot:
        raise WireError(f"robot {msg.robot!r} claims an action on robot {key_robot!r}'s key")
    if not msg.cells:
        return None
    if msg.delta_seq < 1:
        raise WireError("action: cells with delta_seq 0")
    return Delta(msg.robot, msg.delta_seq, msg.cells)
