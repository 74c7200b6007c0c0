"""The wire format: round trips for every message type, and a decoder that never accepts garbage."""

from __future__ import annotations

import math

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.cells import SIDES
from misc_mapstore.protocol.codec import WireError, decode, decode_any, encode
from misc_mapstore.protocol.lattice import Delta, Snapshot
from misc_mapstore.protocol.messages import (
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

ROWS, COLS = 12, 9

ids = st.from_regex(r"\A[A-Za-z0-9][A-Za-z0-9_.-]{0,8}\Z")
cells = st.tuples(st.integers(0, ROWS - 1), st.integers(0, COLS - 1))
opt_cells = st.none() | cells
counts = st.integers(0, 2**40)
finite = st.floats(min_value=0, max_value=1e9, allow_nan=False, allow_infinity=False)
versions = st.dictionaries(ids, counts, max_size=5)

deltas = st.builds(
    Delta,
    writer=ids,
    seq=st.integers(1, 2**40),
    cells=st.lists(st.tuples(st.integers(0, ROWS - 1), st.integers(0, COLS - 1), st.integers(0, 3)), max_size=20).map(
        tuple
    ),
)
snapshots = st.builds(
    lambda data, v: Snapshot(ROWS, COLS, bytes(data), v),
    st.lists(st.integers(0, 3), min_size=ROWS * COLS, max_size=ROWS * COLS),
    versions,
)


def announce_of(robot: str):
    return st.builds(
        Announce,
        robot=st.just(robot),
        start=cells,
        cell=cells,
        target=opt_cells,
        heading=st.integers(0, 3),
        phase=st.sampled_from(["boundary", "online", "to-gate", ""]),
        suspects=st.lists(st.tuples(cells, cells), max_size=3).map(tuple),
    )


announces = ids.flatmap(announce_of)
cell_writes = st.lists(st.tuples(st.integers(0, ROWS - 1), st.integers(0, COLS - 1), st.integers(0, 3)),
                       max_size=6).map(tuple)
observations = st.builds(
    Observation,
    robot=ids,
    tick=counts,
    cell=cells,
    heading=st.integers(0, 3),
    contacts=st.frozensets(st.sampled_from(SIDES)),
    bumped=st.booleans(),
)
actions = ids.flatmap(
    lambda r: st.builds(
        ActionMsg,
        robot=st.just(r),
        tick=counts,
        action=st.sampled_from([a.value for a in Action]),
        delta_seq=counts,
        announce=announce_of(r),
        cells=cell_writes,
    )
)
tick_robots = st.dictionaries(ids, st.just(None), max_size=4).flatmap(
    lambda d: st.fixed_dictionaries(
        {r: st.builds(TickRobot, delta_seq=counts, announce=st.none() | announce_of(r),
                      deltas=st.lists(st.tuples(st.integers(1, 10**6), cell_writes), max_size=3).map(tuple))
         for r in d}
    )
)
ticks = st.builds(
    Tick,
    tick=counts,
    sim_time=finite,
    robots=tick_robots,
    live=st.lists(ids, unique=True, max_size=4).map(tuple),
    failed=st.lists(ids, unique=True, max_size=4).map(tuple),
    done=st.booleans(),
)
spawns = st.builds(SpawnRequest, robot=ids, start=opt_cells, nonce=st.text(max_size=10))
spawn_replies = st.builds(
    SpawnReply,
    robot=ids,
    ok=st.booleans(),
    cell=opt_cells,
    heading=st.integers(0, 3),
    reason=st.text(max_size=20),
    tick=counts,
    rows=st.integers(0, 100),
    cols=st.integers(0, 100),
    cell_size=finite,
    run=st.sampled_from(["", "misc", "run-1"]),
)
progresses = st.builds(
    Progress,
    tick=counts,
    sim_time=finite,
    covered=counts,
    coverable=counts,
    live=st.lists(ids, unique=True, max_size=4).map(tuple),
    failed=st.lists(ids, unique=True, max_size=4).map(tuple),
    total_moves=counts,
    finished=st.booleans(),
)
sync_requests = st.builds(SyncRequest, versions=versions, want_snapshot=st.booleans())
sync_replies = st.builds(
    SyncReply, snapshot=st.none() | snapshots, deltas=st.lists(deltas, max_size=4).map(tuple), versions=versions
)
controls = st.builds(
    Control, command=st.sampled_from(["status", "kill", "add"]), robot=st.just("") | ids, cell=opt_cells
)
gates = st.builds(Gates, robot=ids, cells=st.lists(cells, max_size=10).map(tuple))

STRATEGIES = {
    Delta: deltas,
    Snapshot: snapshots,
    Announce: announces,
    Observation: observations,
    ActionMsg: actions,
    Tick: ticks,
    SpawnRequest: spawns,
    SpawnReply: spawn_replies,
    Progress: progresses,
    SyncRequest: sync_requests,
    SyncReply: sync_replies,
    Control: controls,
    Gates: gates,
}
TYPES = list(STRATEGIES)
any_message = st.one_of(*STRATEGIES.values())


def test_every_message_type_has_a_strategy():
    assert set(TYPES) == set(wire.MESSAGE_TYPES)


@pytest.mark.parametrize("typ", TYPES, ids=lambda t: t.__name__)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_round_trip(typ, data):
    msg = data.draw(STRATEGIES[typ])
    raw = encode(msg)
    back = decode(raw, typ, rows=ROWS, cols=COLS)
    assert back == msg
    assert type(back) is typ
    d = msgpack.unpackb(raw)
    assert d["schema"] == wire.schema_of(typ) and d["v"] == 1
    assert decode_any(raw) == msg


@settings(max_examples=100, deadline=None)
@given(msg=any_message)
def test_wrong_expected_type_is_rejected(msg):
    raw = encode(msg)
    for typ in TYPES:
        if typ is not type(msg):
            with pytest.raises(WireError):
                decode(raw, typ)


def _valid(obj, typ) -> bool:
    """A decoded value is valid when it is of the type and re-encodes to itself."""
    return type(obj) is typ and decode(encode(obj), typ, rows=ROWS, cols=COLS) == obj


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(blob=st.binary(max_size=200))
def test_fuzz_random_bytes(blob):
    for typ in TYPES:
        try:
            obj = decode(blob, typ, rows=ROWS, cols=COLS)
        except WireError:
            continue
        assert _valid(obj, typ)


scalars = (
    st.none()
    | st.booleans()
    | st.integers(-(2**64), 2**64 - 1)
    | st.floats()
    | st.text(max_size=12)
    | st.binary(max_size=12)
    | st.sampled_from(["misc-delta", "schema", "v", "writer", "seq", "cells", 1, 0, 3, True])
)
values = st.recursive(
    scalars, lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=5),
    max_leaves=25,
)


def _pack(v) -> bytes:
    try:
        return msgpack.packb(v, use_bin_type=True)
    except (OverflowError, ValueError):
        return b"\xc1"


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(v=values)
def test_fuzz_random_msgpack_values(v):
    blob = _pack(v)
    for typ in TYPES:
        try:
            obj = decode(blob, typ, rows=ROWS, cols=COLS)
        except WireError:
            continue
        assert _valid(obj, typ)


def _paths(v, prefix=()):
    """Every (path, value) inside a decoded msgpack tree."""
    yield prefix, v
    if isinstance(v, dict):
        for k, x in v.items():
            yield from _paths(x, (*prefix, k))
    elif isinstance(v, list):
        for i, x in enumerate(v):
            yield from _paths(x, (*prefix, i))


def _replace(tree, path, new):
    if not path:
        return new
    head, rest = path[0], path[1:]
    if isinstance(tree, dict):
        out = dict(tree)
    else:
        out = list(tree)
    out[head] = _replace(tree[head], rest, new)
    return out


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(msg=any_message, data=st.data())
def test_fuzz_mutated_valid_messages(msg, data):
    """Replace one node of a valid message with a random value: valid result or WireError."""
    tree = msgpack.unpackb(encode(msg))
    paths = list(_paths(tree))
    path, _ = data.draw(st.sampled_from(paths))
    mutated = _replace(tree, path, data.draw(values))
    blob = _pack(mutated)
    typ = type(msg)
    try:
        obj = decode(blob, typ, rows=ROWS, cols=COLS)
    except WireError:
        return
    assert _valid(obj, typ)


def _delta_map(**over):
    d = {"schema": "misc-delta", "v": 1, "writer": "1", "seq": 1, "cells": [[0, 0, 3]]}
    d.update(over)
    return msgpack.packb(d)


@pytest.mark.parametrize(
    "blob,needle",
    [
        (b"", "not msgpack"),
        (b"\xc1", "not msgpack"),
        (msgpack.packb([1, 2]), "map"),
        (_delta_map() + b"\x00", "not msgpack"),
        (_delta_map(schema="misc-snapshot"), "schema"),
        (_delta_map(v=2), "version"),
        (_delta_map(v=True), "version"),
        (_delta_map(writer="a/b"), "writer"),
        (_delta_map(writer="x" * 40), "writer"),
        (_delta_map(writer=7), "writer"),
        (_delta_map(seq=0), "seq"),
        (_delta_map(seq=True), "seq"),
        (_delta_map(seq=1.0), "seq"),
        (_delta_map(cells=[[0, 0, 4]]), "state"),
        (_delta_map(cells=[[0, 0, -1]]), "state"),
        (_delta_map(cells=[[0, 0, True]]), "integers"),
        (_delta_map(cells=[[-1, 0, 1]]), "outside"),
        (_delta_map(cells=[[ROWS, 0, 1]]), "outside"),
        (_delta_map(cells=[[0, COLS, 1]]), "outside"),
        (_delta_map(cells=[[0, 0]]), "[row, col, state]"),
        (_delta_map(cells=[(0, 0, 1, 1)]), "[row, col, state]"),
        (_delta_map(cells={"a": 1}), "list"),
        (_delta_map(extra=1), "unexpected"),
        (msgpack.packb({"schema": "misc-delta", "v": 1, "writer": "1", "seq": 1}), "missing"),
        (_delta_map(cells=[[0, 0, 1]] * (wire.MAX_DELTA_CELLS + 1)), "more than"),
    ],
)
def test_delta_rejections(blob, needle):
    with pytest.raises(WireError) as e:
        decode(blob, Delta, rows=ROWS, cols=COLS)
    assert needle in e.value.reason
    assert isinstance(e.value, ValueError)


def test_size_limit_and_other_rejections():
    big = encode(Delta("1", 1, ((0, 0, 1),) * 1000))
    with pytest.raises(WireError, match="exceeds"):
        decode(big, Delta, max_bytes=100)
    with pytest.raises(WireError, match="bytes"):
        decode("text", Delta)  # type: ignore[arg-type]
    obs = msgpack.unpackb(encode(Observation("1", 0, (0, 0), 0, frozenset({"front"}))))
    for field, value, needle in [
        ("contacts", ["up"], "side"),
        ("contacts", ["front", "front"], "duplicate"),
        ("heading", 4, "heading"),
        ("bumped", 1, "boolean"),
        ("tick", -1, "tick"),
    ]:
        with pytest.raises(WireError, match=needle):
            decode(msgpack.packb({**obs, field: value}), Observation)
    tick = msgpack.unpackb(encode(Tick(1, 0.5, {}, ("1",), ())))
    for value in (math.nan, math.inf, -1.0, "1"):
        with pytest.raises(WireError, match="sim_time"):
            decode(msgpack.packb({**tick, "sim_time": value}), Tick)
    act = msgpack.unpackb(encode(ActionMsg("1", 0, "forward", 0, Announce("1", (0, 0), (0, 0), None, 0, "x"))))
    with pytest.raises(WireError, match="bad action"):
        decode(msgpack.packb({**act, "action": "jump"}), ActionMsg)
    with pytest.raises(WireError, match="announce of robot"):
        decode(msgpack.packb({**act, "robot": "2"}), ActionMsg)
    snap = msgpack.unpackb(encode(Snapshot(2, 2, bytes(4))))
    with pytest.raises(WireError, match="above"):
        decode(msgpack.packb({**snap, "cells": b"\x00\x00\x00\x04"}), Snapshot)
    with pytest.raises(WireError, match="expected 4"):
        decode(msgpack.packb({**snap, "cells": b"\x00"}), Snapshot)
    with pytest.raises(WireError, match="does not match"):
        decode(encode(Snapshot(2, 2, bytes(4))), Snapshot, rows=3, cols=2)
    with pytest.raises(WireError, match="no wire format"):
        encode(object())


def test_decode_accepts_zbytes():
    zenoh = pytest.importorskip("zenoh")
    d = Delta("r1", 3, ((1, 2, 3),))
    assert decode(zenoh.ZBytes(encode(d)), Delta) == d


def test_small_delta_decodes_the_same_every_time():
    """Small deltas are the hot path (thousands a second); how fast is ``misc-bench micro --only decode``,
    which times this very decode."""
    d = Delta("robot-1", 12345, ((3, 4, 3), (3, 5, 1), (2, 4, 1)))
    raw = encode(d)
    assert all(decode(raw, Delta, rows=100, cols=100) == d for _ in range(100))


def test_relayed_deltas_round_trip_and_may_be_absent():
    """A Tick relays each robot's deltas since the last tick; an action carries its delta's cells.
    Both fields may be absent (an older sender): decoded as none."""
    ann = Announce("1", (0, 0), (1, 1), (1, 2), 1, "online", True)
    tick = Tick(3, 1.5, {"1": TickRobot(7, ann, ((6, ((1, 1, 3),)), (7, ((1, 2, 1), (0, 1, 2))))),
                         "2": TickRobot(0, None)}, ("1", "2"), (), False)
    back = decode(encode(tick), Tick, rows=5, cols=5)
    assert back == tick and back.robots["1"].deltas[1] == (7, ((1, 2, 1), (0, 1, 2)))
    act = ActionMsg("1", 3, "forward", 7, ann, False, (), ((1, 2, 1),))
    assert decode(encode(act), ActionMsg, rows=5, cols=5) == act
    d = msgpack.unpackb(encode(act), raw=False)
    del d["cells"]
    assert decode(msgpack.packb(d), ActionMsg).cells == ()
    d = msgpack.unpackb(encode(tick), raw=False)
    del d["robots"]["1"]["deltas"]
    assert decode(msgpack.packb(d), Tick).robots["1"].deltas == ()
    # relayed cells are checked like a delta's: outside the grid, a bad state, a bad seq are refused
    for bad in ([[0, [[1, 1, 3]]]], [[1, [[9, 1, 3]]]], [[1, [[1, 1, 7]]]], [[1]], "x"):
        d = msgpack.unpackb(encode(tick), raw=False)
        d["robots"]["1"]["deltas"] = bad
        with pytest.raises(WireError):
            decode(msgpack.packb(d), Tick, rows=5, cols=5)
    d = msgpack.unpackb(encode(act), raw=False)
    d["cells"] = [[9, 9, 1]]
    with pytest.raises(WireError):
        decode(msgpack.packb(d), ActionMsg, rows=5, cols=5)


_ANY = st.one_of(st.none(), st.booleans(), st.integers(-3, 12), st.text(max_size=3), st.floats(allow_nan=False),
                 st.lists(st.integers(-2, 12), max_size=3), st.lists(st.booleans(), max_size=2))
_GOOD_CELL = st.lists(st.integers(0, 9), min_size=2, max_size=2)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(robot=st.one_of(st.sampled_from(["1", "r2", "bad id", "", "x" * 40]), _ANY),
       start=st.one_of(_GOOD_CELL, _ANY), cell=st.one_of(_GOOD_CELL, _ANY),
       target=st.one_of(st.none(), _GOOD_CELL, _ANY), heading=st.one_of(st.integers(0, 3), _ANY),
       phase=st.one_of(st.sampled_from(["online", "x" * 70]), _ANY), moving=st.one_of(st.booleans(), _ANY),
       goal=st.one_of(st.none(), _GOOD_CELL, _ANY),
       suspects=st.one_of(st.lists(st.lists(st.one_of(_GOOD_CELL, _ANY), min_size=2, max_size=2), max_size=3),
                          st.lists(_ANY, max_size=2), _ANY),
       bounded=st.booleans())
def test_announce_fast_path_decodes_as_the_checked_path(robot, start, cell, target, heading, phase, moving, goal,
                                                        suspects, bounded):
    """The announce decoder's fast path (every check at once) accepts exactly what the field-by-field
    checks accept, builds the same value, and leaves the reason of a bad one to those checks."""
    d = {"robot": robot, "start": start, "cell": cell, "target": target, "heading": heading, "phase": phase,
         "moving": moving, "goal": goal, "suspects": suspects}
    ctx = wire._Ctx(8, 9, wire.MAX_DELTA_CELLS) if bounded else wire._Ctx(None, None, wire.MAX_DELTA_CELLS)
    try:
        want = wire._announce_checked(d, ctx)
    except WireError as e:
        with pytest.raises(WireError) as got:
            wire._announce_from(d, ctx)
        assert got.value.reason == e.reason
        assert wire._announce_fast(d, ctx.rows or wire.MAX_INT, ctx.cols or wire.MAX_INT) is None
        return
    assert wire._announce_from(d, ctx) == want
    assert robot in wire._VALID_IDS  # the checked path saw it valid


def test_a_bad_id_is_never_taken_for_a_known_one():
    for bad in ["bad id", "", "x" * 40, "é"]:
        with pytest.raises(WireError):
            wire._id(bad, "robot")
        assert bad not in wire._VALID_IDS


def test_a_json_payload_where_msgpack_is_expected_says_so():
    """docs/protocol.md shows every message in its JSON form; an outsider who sends that form to the
    sync queryable (z_get.py -s misc/R/map/sync -p '{"versions": {}, ...}') was told
    "not msgpack: ExtraData: unpack(b) received extra data."."""
    from misc_mapstore.protocol.messages import SyncRequest

    for payload in (b'{"versions": {}, "want_snapshot": true}', b"[1, 2]"):
        with pytest.raises(WireError, match="a JSON payload") as e:
            decode(payload, SyncRequest)
        assert "ctl" in e.value.reason
    with pytest.raises(WireError, match="not msgpack: ExtraData"):
        decode(b"\x01\x02", SyncRequest)  # other garbage: the unpacker's own words


_DELTA_CELL = st.one_of(st.lists(st.integers(0, 9), min_size=3, max_size=3), _ANY,
                        st.lists(st.one_of(st.integers(-1, 9), st.booleans()), min_size=3, max_size=3))


def _tick_entry():
    ann = st.fixed_dictionaries({
        "robot": st.one_of(st.sampled_from(["1", "r2", "bad id"]), _ANY),
        "start": st.one_of(_GOOD_CELL, _ANY), "cell": st.one_of(_GOOD_CELL, _ANY),
        "target": st.one_of(st.none(), _GOOD_CELL, _ANY), "heading": st.one_of(st.integers(0, 3), _ANY),
        "phase": st.one_of(st.sampled_from(["online", "x" * 70]), _ANY), "moving": st.one_of(st.booleans(), _ANY),
        "goal": st.one_of(st.none(), _GOOD_CELL, _ANY)})
    delta = st.one_of(st.tuples(st.one_of(st.integers(0, 5), _ANY), st.lists(_DELTA_CELL, max_size=4)).map(list),
                      _ANY)
    entry = st.fixed_dictionaries({"delta_seq": st.one_of(st.integers(0, 5), _ANY),
                                   "announce": st.one_of(st.none(), ann, _ANY)},
                                  optional={"deltas": st.one_of(st.lists(delta, max_size=3), _ANY),
                                            "extra": st.integers()})
    return entry


def _tuples(v):
    """``v`` as msgpack unpacks it with ``use_list=False`` (``codec._tick_fast``): every list a tuple."""
    if type(v) is list:
        return tuple(_tuples(x) for x in v)
    if type(v) is dict:
        return {k: _tuples(x) for k, x in v.items()}
    return v


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(entries=st.lists(st.tuples(st.one_of(st.sampled_from(["1", "r2", "bad id"]), _ANY), _tick_entry()),
                        max_size=4),
       bounded=st.booleans(), max_cells=st.sampled_from([2, wire.MAX_DELTA_CELLS]))
def test_tick_robots_fast_path_decodes_as_the_entry_by_entry_path(entries, bounded, max_cells):
    """A Tick's robot entries decoded at once (``_tick_robots_fast``, every check written out in one
    function, on the entries unpacked with arrays as tuples) are the same as entry by entry
    (``_tick_robots_checked``, arrays as lists): the same value when every entry is good, and None
    (the other path then says what is wrong) whenever that path refuses one.  Entries whose announce
    names its robot after the entry's id are made often, so both branches are reached."""
    robots_in = {}
    for rid, tr in entries:
        if type(tr.get("announce")) is dict and type(rid) is str and len(entries) % 2:
            tr["announce"]["robot"] = rid  # a good announce of that robot, half of the time
        try:
            robots_in[rid] = tr
        except TypeError:  # an unhashable id (a list): msgpack would refuse it as a map key
            continue
    rows, cols = (8, 9) if bounded else (wire.MAX_INT, wire.MAX_INT)
    ctx = wire._Ctx(8 if bounded else None, 9 if bounded else None, max_cells)
    as_tuples = _tuples(robots_in)
    try:
        want = wire._tick_robots_checked(robots_in, ctx, rows, cols)
    except (WireError, KeyError):
        assert wire._tick_robots_fast(as_tuples, rows, cols, max_cells) is None
        return
    got = wire._tick_robots_fast(as_tuples, rows, cols, max_cells)
    if got is not None:  # None: a valid id the fast path had not seen yet (its pattern checked once)
        assert got == want


_TICK_FIELD = st.sampled_from(["tick", "sim_time", "robots", "live", "failed", "done", "schema", "v", "extra"])


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tick=ticks, field=_TICK_FIELD, value=st.one_of(_ANY, st.lists(st.sampled_from(["1", "r2", "bad id"]),
                                                                         max_size=3)),
       drop=st.booleans(), bounded=st.booleans())
def test_tick_fast_path_decodes_as_the_checked_path(tick, field, value, drop, bounded):
    """``decode(data, Tick)`` takes ``_tick_fast`` (arrays unpacked as tuples, the checks written out)
    before the field-by-field path: for a good Tick and for one with a field dropped or replaced by
    anything, the fast path gives the checked path's value or None (then the checked one decides),
    never a value that path refuses."""
    d = msgpack.unpackb(encode(tick), raw=False)
    if drop:
        d.pop(field, None)
    else:
        d[field] = value
    data = msgpack.packb(d, use_bin_type=True)
    rows, cols = (ROWS, COLS) if bounded else (None, None)
    for rid in (*tick.robots, "1", "r2"):
        wire._id(rid, "test")  # ids seen before: the fast path's set
    try:
        want = wire._body(wire._unpack(data, wire.MAX_BYTES), wire._BY_TYPE[Tick],
                          wire._Ctx(rows, cols, wire.MAX_DELTA_CELLS))
    except WireError:
        assert wire._tick_fast(data, wire.MAX_BYTES, rows, cols, wire.MAX_DELTA_CELLS) is None
        with pytest.raises(WireError):
            decode(data, Tick, rows=rows, cols=cols)
        return
    got = wire._tick_fast(data, wire.MAX_BYTES, rows, cols, wire.MAX_DELTA_CELLS)
    assert got is None or got == want
    assert decode(data, Tick, rows=rows, cols=cols) == want


def test_a_tick_of_good_entries_takes_the_fast_path_and_decodes_the_same():
    """A 16-robot Tick as the world puts it: decoded through ``_tick_fast`` (not None), to the same
    value as entry by entry and as the Tick that was encoded."""
    from misc_mapstore.protocol.messages import Announce, Tick, TickRobot

    robots = {}
    for i in range(1, 17):
        r = str(i)
        ann = Announce(r, (i, 1), (i + 10, 12), (i + 10, 13) if i % 3 else None, i % 4, "boundary", bool(i % 2),
                       (5, 5) if i % 5 == 0 else None, (((i, 2), (i, 3)), ((9, 9), (9, 8))) if i % 6 == 0 else ())
        deltas = ((100 + i, ((i + 10, 12, 3), (i + 9, 12, 2), (i + 10, 13, 1))),) if i % 4 else ()
        robots[r] = TickRobot(100 + i, ann if i != 7 else None, deltas)
    tick = Tick(120, 60.0, robots, tuple(robots), ("16",), False)
    data = wire.encode(tick)
    assert decode(data, Tick, rows=60, cols=60) == tick
    fast = wire._tick_fast(data, wire.MAX_BYTES, 60, 60, wire.MAX_DELTA_CELLS)
    assert fast is not None and fast == tick
    d = msgpack.unpackb(data, raw=False)
    assert wire._tick_robots_checked(d["robots"], wire._Ctx(60, 60, wire.MAX_DELTA_CELLS), 60, 60) == robots
    assert wire._tick_robots_fast(_tuples(d["robots"]), 60, 60, wire.MAX_DELTA_CELLS) == robots
