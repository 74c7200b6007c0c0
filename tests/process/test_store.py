"""misc-mapstore as a real process over real Zenoh on 127.0.0.1, and the MapClient replica."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh
from conftest import free_port

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.keys import Keys
from misc_mapstore.protocol.lattice import Delta, Replica
from misc_mapstore.protocol.messages import Gates, SyncReply, SyncRequest
from misc_mapstore.zenoh_cfg import open_session

R, C = 20, 30
RUN = "t"
KEYS = Keys(RUN)


@pytest.fixture
def start_store(procs):
    """``start_store(*args)``: a misc-mapstore process, once it is ready."""

    def start(*args: str) -> subprocess.Popen:
        p = procs.start(f"store{len(procs.started)}", [sys.executable, "-m", "misc_mapstore.store.service", *args])
        procs.wait_line(p, "ready")
        return p

    return start


@pytest.fixture
def sessions():
    opened: list[zenoh.Session] = []

    def open_(ep: str, mode: str = "client") -> zenoh.Session:
        s = open_session(mode, connect=[ep])
        opened.append(s)
        return s

    yield open_
    for s in opened:
        s.close()


def sync(session: zenoh.Session, req: SyncRequest | None = None, timeout: float = 2.0) -> SyncReply | None:
    payload = wire.encode(req or SyncRequest())
    for reply in session.get(KEYS.sync, payload=payload, timeout=timeout):
        if reply.ok is not None:
            return wire.decode(reply.ok.payload.to_bytes(), SyncReply, rows=R, cols=C)
    return None


def wait_versions(session, want: dict[str, int], timeout: float = 10.0) -> SyncReply:
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        last = sync(session)
        if last is not None and all(last.versions.get(w, 0) >= s for w, s in want.items()):
            return last
        time.sleep(0.05)
    raise AssertionError(f"store never reached {want}: {last and last.versions}")


def stats_of(procs, proc: subprocess.Popen) -> dict[str, int]:
    m = procs.wait_line(proc, r"stats (.*)")
    return {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", m.group(1))}


def publish_until_heard(session, key: str, payloads: list[bytes], check, timeout: float = 10.0) -> None:
    """Zenoh drops puts made before the routes exist: publish, and publish again until heard."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for p in payloads:
            session.put(key, p)
        t = time.monotonic() + 0.3
        while time.monotonic() < t:
            if check():
                return
            time.sleep(0.03)
    raise AssertionError("store never saw the deltas")


def random_deltas(rng, writer: str, n: int) -> list[Delta]:
    return [
        Delta(writer, i, tuple((int(rng.integers(R)), int(rng.integers(C)), int(rng.integers(4)))
                               for _ in range(int(rng.integers(1, 4)))))
        for i in range(1, n + 1)
    ]


def test_two_publishers_snapshot_and_sync(procs, start_store, sessions):
    ep = f"tcp/127.0.0.1:{free_port()}"
    store = start_store("--run", RUN, "--rows", str(R), "--cols", str(C), "--listen", ep)
    a, b, q = sessions(ep), sessions(ep, "peer"), sessions(ep)
    rng = np.random.default_rng(1)
    da, db = random_deltas(rng, "1", 50), random_deltas(rng, "2", 30)
    ref = Replica(R, C)
    for d in da + db:
        ref.apply(d)

    def heard():
        r = sync(q, timeout=1.0)
        return r is not None and r.versions == {"1": 50, "2": 30}

    # interleave both publishers
    for x, y in zip(da, db + [None] * 20, strict=True):
        a.put(KEYS.delta("1"), wire.encode(x))
        if y is not None:
            b.put(KEYS.delta("2"), wire.encode(y))
    if not heard():  # anything sent before the routes were up is sent again
        publish_until_heard(a, KEYS.delta("1"), [wire.encode(x) for x in da], lambda: True, 1)
        publish_until_heard(b, KEYS.delta("2"), [wire.encode(y) for y in db], heard)
    full = sync(q)
    assert full.snapshot is not None and full.snapshot.cells == bytes(ref.grid.data)
    assert full.versions == full.snapshot.versions == {"1": 50, "2": 30}
    part = sync(q, SyncRequest(versions={"1": 45, "2": 30}, want_snapshot=False))
    assert part.snapshot is None and [(d.writer, d.seq) for d in part.deltas] == [("1", s) for s in range(46, 51)]
    assert list(part.deltas) == da[45:]
    # the liveliness token of the store
    tokens = [str(r.ok.key_expr) for r in q.liveliness().get(KEYS.store_token, timeout=2.0) if r.ok]
    assert tokens == [KEYS.store_token]
    assert procs.stop(store, grace=10.0) == 0
    s = stats_of(procs, store)
    assert s["rejected"] == 0 and s["applied"] == 80


def test_garbage_is_rejected_and_the_map_unchanged(procs, start_store, sessions):
    ep = f"tcp/127.0.0.1:{free_port()}"
    store = start_store("--run", RUN, "--rows", str(R), "--cols", str(C), "--listen", ep)
    pub, q = sessions(ep), sessions(ep)
    good = Delta("1", 1, ((2, 3, 3),))
    publish_until_heard(pub, KEYS.delta("1"), [wire.encode(good)],
                        lambda: (r := sync(q, timeout=1)) is not None and r.versions == {"1": 1})
    before = sync(q)
    rng = np.random.default_rng(7)
    garbage = [bytes(rng.integers(0, 256, int(rng.integers(0, 64)), dtype=np.uint8)) for _ in range(20)]
    garbage += [
        wire.encode(Gates("1", ((0, 0),))),  # wrong schema
        wire.encode(Delta("1", 2, ((R, 0, 3),))),  # out of range
        wire.encode(Delta("1", 2, ((0, C + 5, 3),))),
        wire.encode(Delta("1", 2, ((0, 0, 1),) * (wire.MAX_DELTA_CELLS + 1))),  # too many cells
        b"\x00" * (wire.MAX_BYTES + 10),  # oversized
        wire.encode(Delta("2", 1, ((5, 5, 3),))),  # writer claiming another robot's id
    ]
    block = zenoh.CongestionControl.BLOCK  # a loaded machine must not drop a garbage put
    for g in garbage:
        pub.put(KEYS.delta("1"), g, congestion_control=block)
    pub.put(KEYS.root + "/robot/bad id!/delta", wire.encode(Delta("1", 2, ((1, 1, 1),))), congestion_control=block)
    n_bad = len(garbage)
    # a marker delta after the garbage: once it is in, every message before it was seen
    publish_until_heard(pub, KEYS.delta("3"), [wire.encode(Delta("3", 1, ((0, 0, 1),)))],
                        lambda: (r := sync(q, timeout=1)) is not None and r.versions.get("3") == 1)
    after = sync(q)
    assert store.poll() is None  # still running
    b, a = before.snapshot.array().copy(), after.snapshot.array().copy()
    assert a[0, 0] == 1 and b[0, 0] == 0
    a[0, 0] = 0
    assert (a == b).all(), "garbage changed the map"
    assert after.versions == {"1": 1, "3": 1}
    # a bad sync query gets an error reply, the store keeps running
    errs = [r.err for r in q.get(KEYS.sync, payload=b"\xff\x00", timeout=2.0) if r.err is not None]
    assert errs and b"bad sync request" in errs[0].payload.to_bytes()
    assert procs.stop(store, grace=10.0) == 0
    s = stats_of(procs, store)
    assert s["rejected"] >= n_bad, s
    assert s["bad_queries"] == 1


@pytest.mark.timeout(60)
def test_sigkill_restart_keeps_acknowledged(procs, start_store, sessions, tmp_path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    data = str(tmp_path / "store")
    args = ("--run", RUN, "--rows", str(R), "--cols", str(C), "--listen", ep, "--data-dir", data,
            "--compact-interval", "0.4")
    store = start_store(*args)
    pub, q = sessions(ep), sessions(ep)
    rng = np.random.default_rng(3)
    deltas = random_deltas(rng, "w", 100000)
    stop = threading.Event()

    def stream():
        for d in deltas:
            if stop.is_set():
                return
            pub.put(KEYS.delta("w"), wire.encode(d))
            if d.seq % 50 == 0:
                time.sleep(0.005)

    t = threading.Thread(target=stream)
    t.start()
    acked = None
    try:
        # stream for 1.5 s, longer (bounded: 20 s) until the store has acknowledged something
        deadline, bound = time.monotonic() + 1.5, time.monotonic() + 20
        while time.monotonic() < deadline or (acked is None and time.monotonic() < bound):
            r = sync(q, timeout=1.0)
            if r is not None and r.versions.get("w", 0) > 0:
                acked = r
            time.sleep(0.05)
        assert acked is not None, "the store acknowledged nothing"
        os.kill(store.pid, signal.SIGKILL)
        store.wait(5)
    finally:
        stop.set()
        t.join(10)
    restarted = start_store(*args)
    m = procs.wait_line(restarted, r"replayed (\d+) deltas")
    replayed = int(m.group(1))
    after = wait_versions(q, acked.versions)
    assert (after.snapshot.array() >= acked.snapshot.array()).all(), "the restarted store lost cells"
    assert after.versions["w"] >= acked.versions["w"]
    # the grid after restart equals the deltas 1..n it claims to hold (plus any it holds ahead)
    ref = Replica(R, C)
    for d in deltas[: after.versions["w"]]:
        ref.apply(d)
    for d in after.deltas:
        ref.apply(d)
    assert after.snapshot.cells == bytes(ref.grid.data)
    assert procs.stop(restarted, grace=10.0) == 0
    s = stats_of(procs, restarted)
    assert s["replayed"] == replayed
    print(f"acked {acked.versions['w']} before SIGKILL, replayed {replayed} after")


# --------------------------------------------------------------------------------- MapClient


@pytest.fixture
def clients():
    made: list = []

    def make(session, **kw):
        from misc_mapstore.replica import MapClient

        c = MapClient(session, KEYS, R, C, **kw)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


def until(pred, timeout: float = 10.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def test_map_client_realtime_and_ordered(procs, start_store, sessions, clients):
    ep = f"tcp/127.0.0.1:{free_port()}"
    start_store("--run", RUN, "--rows", str(R), "--cols", str(C), "--listen", ep)
    sa, sb, sc = sessions(ep), sessions(ep), sessions(ep)
    a = clients(sa, writer="a")
    b = clients(sb, writer="b")
    seen: list = []
    c = clients(sc, writer=None, ordered=True, on_change=seen.extend)
    for x in (a, b, c):
        assert x.sync(3.0)
    until(lambda: a.store_seen and b.store_seen, 5, "store token")
    # the subscriptions need a moment to propagate before the first put counts
    probe = 0
    while True:
        probe += 1
        a.publish([(0, probe % C, 1)])
        try:
            until(lambda: c.wait_for({"a": a.seq}, 0.05) and b.versions.get("a", 0) == a.seq, 0.3)
            break
        except AssertionError:
            assert probe < 30, "no delta ever arrived"
    base = a.seq
    da = [a.publish([(1, i, 3), (2, i, 1)]) for i in range(5)]
    assert [d.seq for d in da] == list(range(base + 1, base + 6))
    db = b.publish([(5, 5, 2)])
    assert db.seq == 1 and b.grid.get(5, 5) == 2  # applied locally at once
    # realtime: everything arrives and is applied as it comes
    until(lambda: b.versions.get("a") == base + 5 and a.versions.get("b") == 1, 5, "realtime deltas")
    assert a.grid == b.grid
    # ordered: only up to what the tick names
    until(lambda: c.stats.received >= base + 6, 5, "ordered deltas buffered")
    assert c.grid.get(1, 2) == 0  # buffered, not applied
    assert c.apply_up_to({"a": base + 2, "b": 0}, 2.0)
    assert c.versions.get("a") == base + 2 and c.versions.get("b", 0) == 0
    assert c.grid.get(1, 1) == 3 and c.grid.get(1, 2) == 0 and c.grid.get(5, 5) == 0
    assert c.apply_up_to({"a": base + 5, "b": 1}, 2.0)
    assert c.grid == a.grid
    assert (5, 5, 2) in seen
    assert not c.apply_up_to({"a": base + 99}, 0.3)  # never published: times out
    assert c.stats.gap_fetches >= 1
    # the store acknowledged a's deltas after a sync
    until(lambda: a.sync(2.0) and a.unacknowledged() == [], 5, "acknowledgement")
    with pytest.raises(ValueError):
        a.publish([(R, 0, 1)])
    assert a.seq == base + 5  # a rejected write takes no sequence number


def test_map_client_fetches_gaps_from_the_store(procs, start_store, sessions, clients):
    ep = f"tcp/127.0.0.1:{free_port()}"
    start_store("--run", RUN, "--rows", str(R), "--cols", str(C), "--listen", ep)
    a = clients(sessions(ep), writer="a")
    for i in range(4):
        a.publish([(3, i, 3)])
    until(lambda: a.sync(1.0) and a.unacknowledged() == [], 5, "store has a's deltas (pushed by sync)")
    # a late joiner missed them all: an ordered wait fetches them from the store
    late = clients(sessions(ep), writer=None, ordered=True, auto_resync=False, gap_fetch_after=0.05)
    assert late.apply_up_to({"a": 3}, 3.0)
    assert late.versions == {"a": 3} and late.grid.get(3, 2) == 3 and late.grid.get(3, 3) == 0
    assert late.stats.gap_fetches >= 1
    assert late.apply_up_to({"a": 4}, 3.0) and late.grid.get(3, 3) == 3


def test_map_client_relayed_deltas_twice_late_out_of_order(procs, start_store, sessions, clients):
    """The deltas a Tick relays (``offer_relayed``: writer, seq, cells; no Delta built) are buffered in
    ordered mode and applied only up to what a tick names: the same delta twice, out of order, one that
    comes late (after a wait fetched it from the store) or not at all end in the same map as the
    store's, and a delta already held is not applied again."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    start_store("--run", RUN, "--rows", str(R), "--cols", str(C), "--listen", ep)
    a = clients(sessions(ep), writer="a")
    ds = [a.publish([(4, i, 1), (5, i, 3)]) for i in range(4)]
    until(lambda: a.sync(1.0) and a.unacknowledged() == [], 5, "store has a:1..4")
    seen: list = []
    c = clients(sessions(ep), writer="c", ordered=True, auto_resync=False, gap_fetch_after=0.05,
                subscribe=False, on_change=seen.extend)
    rel = [(d.writer, d.seq, d.cells) for d in ds]
    c.offer_relayed([rel[2], rel[0], rel[2], ("c", 1, ((0, 0, 3),))])  # out of order, twice, our own id
    assert c.apply_up_to({"a": 1}, 2.0)  # delta 1 only: nothing beyond what the tick names
    assert c.versions == {"a": 1} and c.grid.get(5, 0) == 3 and c.grid.get(5, 2) == 0 and c.grid.get(0, 0) == 0
    assert c.apply_up_to({"a": 3}, 3.0)  # delta 2 never offered: fetched from the store, then 3 from the buffer
    assert c.versions == {"a": 3} and c.stats.gap_fetches >= 1
    assert [c.grid.get(5, i) for i in range(4)] == [3, 3, 3, 0]
    c.offer_relayed(rel)  # all again, late: only delta 4 is new
    assert c.apply_up_to({"a": 4}, 2.0)
    assert c.grid.data == a.grid.data and sorted(set(seen)) == sorted({w for d in ds for w in d.cells})
    assert c._buffer == {}  # nothing left held for a delta the replica has


@pytest.mark.timeout(60)
def test_map_client_resyncs_both_ways_after_store_restart(procs, start_store, sessions, clients, tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    args = ("--run", RUN, "--rows", str(R), "--cols", str(C), "--listen", ep, "--data-dir", str(tmp_path / "d"))
    store = start_store(*args)
    a = clients(sessions(ep), writer="a")
    b = clients(sessions(ep), writer="b")
    q = sessions(ep)
    for i in range(3):
        a.publish([(0, i, 3)])
    until(lambda: a.sync(1.0) and a.unacknowledged() == [], 5, "store acknowledges a:1..3")
    os.kill(store.pid, signal.SIGKILL)
    store.wait(5)
    until(lambda: not a.store_seen and not b.store_seen, 5, "clients notice the store is gone")
    # written while the store is down: nobody hears these
    a.publish([(1, 0, 3)])
    a.publish([(1, 1, 3)])
    b.publish([(2, 0, 2)])
    restarted = start_store(*args)
    assert int(procs.wait_line(restarted, r"replayed (\d+) deltas").group(1)) >= 0
    # the clients see the store's token again and re-sync both ways by themselves
    wait_versions(q, {"a": 5, "b": 1}, 10)
    until(lambda: a.versions.get("b") == 1 and b.versions.get("a") == 5, 10, "clients pull what they missed")
    assert a.grid == b.grid
    snap = sync(q).snapshot.array()
    assert snap[1, 1] == 3 and snap[2, 0] == 2 and snap[0, 2] == 3
    until(lambda: a.unacknowledged() == [] or (a.sync(1.0) and a.unacknowledged() == []), 5, "acks")
    assert a.stats.pushed >= 2 and b.stats.pushed >= 1


def test_store_takes_the_deltas_ticks_relay_and_viewers_the_ones_actions_carry(procs, start_store, sessions,
                                                                               clients):
    """An agent puts only its action (its ``cells`` are its delta) and the world relays the delta in its
    next Tick: the store process takes it from the Tick (one message a tick, not one action per robot),
    a viewer's MapClient (subscribing, realtime) from the action; a bad Tick is rejected and counted.
    Before, the store took every robot's action: K messages a tick, each decoded."""
    from misc_mapstore.protocol.messages import ActionMsg, Announce, Tick, TickRobot

    ep = f"tcp/127.0.0.1:{free_port()}"
    store = start_store("--run", RUN, "--rows", str(R), "--cols", str(C), "--listen", ep)
    agent, world, q = sessions(ep), sessions(ep), sessions(ep)
    viewer = clients(sessions(ep), writer=None)
    ann = Announce("7", (0, 0), (0, 0), None, 1, "boundary", False, None)
    acts = [wire.encode(ActionMsg("7", t, "forward", t, ann, cells=((t, 2, 3), (t, 3, 1)))) for t in (1, 2, 3)]
    acts.append(wire.encode(ActionMsg("7", 4, "wait", 3, ann)))  # no writes this tick
    publish_until_heard(agent, KEYS.action("7"), acts, lambda: viewer.versions == {"7": 3})
    time.sleep(0.3)  # the store had the same time to take them, had it listened to the actions
    assert sync(q).versions == {}
    ticks = [wire.encode(Tick(t + 1, (t + 1) * 0.5, {"7": TickRobot(t, ann, ((t, ((t, 2, 3), (t, 3, 1))),))},
                              ("7",), (), False)) for t in (3, 1, 2)]  # out of order
    publish_until_heard(world, KEYS.tick, ticks, lambda: (r := sync(q, timeout=1.0)) is not None
                        and r.versions == {"7": 3})
    full = sync(q)
    assert full.snapshot is not None and full.versions == {"7": 3}
    assert full.snapshot.array()[1:4, 2].tolist() == [3, 3, 3] and full.snapshot.array()[1:4, 3].tolist() == [1, 1, 1]
    assert viewer.grid.array.tobytes() == full.snapshot.cells
    bad = wire.encode(Tick(5, 2.5, {"7": TickRobot(4, ann, ((4, ((R, 0, 3),)),))}, ("7",), (), False))
    world.put(KEYS.tick, bad)  # a cell outside the grid: the whole Tick is dropped
    good = wire.encode(Tick(5, 2.5, {"7": TickRobot(4, ann, ((4, ((4, 2, 3),)),))}, ("7",), (), False))
    publish_until_heard(world, KEYS.tick, [good], lambda: (r := sync(q, timeout=1.0)) is not None
                        and r.versions == {"7": 4})
    assert sync(q).snapshot.array()[:, 0].tolist() == [0] * R  # nothing of the bad one
    forged = wire.encode(ActionMsg("8", 5, "wait", 9, Announce("8", (0, 0), (0, 0), None, 1, "boundary", False, None),
                                   cells=((9, 9, 3),)))
    agent.put(KEYS.action("7"), forged)  # robot 8's action on robot 7's key
    until(lambda: viewer.stats.rejected >= 1, 5, "the viewer to reject the forged action")
    assert procs.stop(store, grace=10.0) == 0
    s = stats_of(procs, store)
    assert s["applied"] == 4 and s["rejected"] == 1  # (its rejections: tests/mapstore/test_store_core.py)


def test_a_map_client_closed_while_its_resync_pushes_lets_that_push_finish(procs, start_store, sessions, clients,
                                                                            monkeypatch):
    """close() undeclared the publisher while the re-sync thread was still in a sync: its answer came, the
    push put on the undeclared publisher, and the thread died with 'zenoh.ZError: Undeclared publisher'
    (seen once in a CI run).  Now close() lets that sync end before it undeclares the publisher."""
    died: list = []
    monkeypatch.setattr(threading, "excepthook", lambda a: died.append(a.exc_value))
    ep = f"tcp/127.0.0.1:{free_port()}"
    store = start_store("--run", RUN, "--rows", str(R), "--cols", str(C), "--listen", ep)
    a = clients(sessions(ep), writer="a")
    assert a.sync(2.0)
    a.publish([(1, 1, 3)], put=False)  # kept, not put: the next sync pushes it
    os.kill(store.pid, signal.SIGSTOP)
    try:
        a._resync.set()  # as the store's token coming back does: the thread syncs, its query waits
        time.sleep(0.4)
        closer = threading.Thread(target=a.close)
        closer.start()
        time.sleep(0.4)
    finally:
        os.kill(store.pid, signal.SIGCONT)  # the query is answered: the thread pushes the delta
    closer.join(10)
    assert not closer.is_alive()
    assert died == [], died
