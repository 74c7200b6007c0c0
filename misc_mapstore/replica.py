"""The replica an agent (or the world, or a viewer) embeds: a local copy of the shared map kept in step
over Zenoh.

``MapClient`` subscribes to every robot's deltas and applies them to a local ``Replica``:

- realtime mode (``ordered=False``): every delta is applied as it arrives;
- tick-ordered mode (``ordered=True``): deltas are buffered and applied only up to the per-writer
  sequence numbers a tick names (``apply_up_to(required, timeout)``), so the planner sees exactly the
  map the tick names, whatever the network did: lockstep runs are reproducible bit for bit.

``publish(writes)`` numbers the client's own writes (one delta per call), applies them locally, puts
them on its delta key (an agent: not, its action carries them) and keeps them until the store
acknowledges them.  A subscribing client takes other writers' deltas from the delta keys and from the
actions (``misc/<run>/robot/*/action``: their ``cells``).  ``sync()`` asks the store
(``misc/<run>/map/sync``) for what the replica lacks and pushes again the own deltas the store's
version vector lacks: the re-sync both ways after a lost connection.  It runs by itself whenever the
store's liveliness token (re)appears, and again 1 s and 3 s later (the other clients push what they
wrote meanwhile when they see the store, maybe after our pull).  Gaps in other writers' deltas that a
wait needs are fetched from the store when the wait exceeds ``gap_fetch_after`` seconds.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
import zenoh

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.keys import Keys
from misc_mapstore.protocol.lattice import CellWrite, Delta, Grid, Replica, valid_writer_id
from misc_mapstore.protocol.messages import ActionMsg, SyncReply, SyncRequest

_ENC_SYNC = zenoh.Encoding(f"application/msgpack;{wire.schema_of(SyncRequest)}/{wire.VERSION}")


@dataclass
class ClientStats:
    received: int = 0  # delta messages from other writers
    rejected: int = 0  # bad delta messages (counted, ignored)
    applied: int = 0  # deltas applied (own and others')
    published: int = 0
    pushed: int = 0  # own deltas sent again because the store lacked them
    syncs: int = 0  # successful sync answers
    gap_fetches: int = 0  # sync queries made because a wait found a gap


class MapClient:
    """A local replica of the shared map, kept in sync over Zenoh (see the module docstring)."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        rows: int,
        cols: int,
        *,
        writer: str | None,
        ordered: bool = False,
        gap_fetch_after: float = 0.2,
        auto_resync: bool = True,
        sync_timeout: float = 2.0,
        on_change: Callable[[list[CellWrite]], None] | None = None,
        subscribe: bool = True,
    ) -> None:
        if writer is not None and not valid_writer_id(writer):
            raise ValueError(f"bad writer id {writer!r}")
        self.session = session
        self.keys = keys
        self.rows = rows
        self.cols = cols
        self.writer = writer
        self.ordered = ordered
        self.gap_fetch_after = gap_fetch_after
        self.sync_timeout = sync_timeout
        self.on_change = on_change
        self.replica = Replica(rows, cols)
        self.stats = ClientStats()
        self.store_seen = False  # the store's liveliness token is present
        self._cond = threading.Condition()
        self._sync_lock = threading.Lock()
        # ordered mode: received, not yet applied (writer -> seq -> the delta's cells, checked)
        self._buffer: dict[str, dict[int, tuple[CellWrite, ...]]] = {}
        self._own: dict[int, Delta] = {}  # own deltas the store has not acknowledged
        self._seq = 0
        self._synced_once = False
        self._closed = False
        self._resync = threading.Event()
        self._pub = None
        if writer is not None:
            self._pub = session.declare_publisher(
                keys.delta(writer), congestion_control=zenoh.CongestionControl.BLOCK,
                encoding=zenoh.Encoding(f"application/msgpack;{wire.schema_of(Delta)}/{wire.VERSION}"),
            )
        # without the subscription the deltas come in through ``offer`` (an agent takes them from the
        # world's Tick, which relays every robot's deltas: one message per tick instead of one per robot)
        self._sub = session.declare_subscriber(keys.all_robots("delta"), self._on_delta) if subscribe else None
        # an agent's delta comes in its action (``misc-action/1`` ``cells``): one message a tick
        self._action_sub = session.declare_subscriber(keys.all_robots("action"), self._on_action) \
            if subscribe else None
        self._live = None
        self._worker = None
        if auto_resync:
            self._worker = threading.Thread(target=self._resync_loop, name="misc-mapclient-sync", daemon=True)
            self._worker.start()
            self._live = session.liveliness().declare_subscriber(keys.store_token, self._on_store, history=True)

    # ------------------------------------------------------------------------- views

    @property
    def grid(self) -> Grid:
        return self.replica.grid

    @property
    def versions(self) -> dict[str, int]:
        with self._cond:
            return dict(self.replica.versions)

    @property
    def seq(self) -> int:
        """The sequence number of the last own delta (0 before the first)."""
        return self._seq

    def unacknowledged(self) -> list[Delta]:
        with self._cond:
            return [self._own[s] for s in sorted(self._own)]

    # ------------------------------------------------------------------------- incoming

    def _on_delta(self, sample: zenoh.Sample) -> None:
        self._on_robot_delta(sample, Delta)

    def _on_action(self, sample: zenoh.Sample) -> None:
        """The delta an action carries (its ``cells`` are delta ``delta_seq`` of its robot)."""
        self._on_robot_delta(sample, ActionMsg)

    def _on_robot_delta(self, sample: zenoh.Sample, kind) -> None:
        try:
            delta = wire.robot_delta(sample.payload.to_bytes(), kind, self.keys.robot_of(str(sample.key_expr)),
                                     rows=self.rows, cols=self.cols)
        except wire.WireError:
            with self._cond:
                self.stats.rejected += 1
            return
        if delta is None or delta.writer == self.writer:
            return  # no cells, or our own, already applied (or a stale copy of it)
        self._receive(delta)

    def offer(self, delta: Delta) -> None:
        """Take in a delta that came another way than the delta keys (relayed in a Tick): applied or
        buffered as one from the subscription; a duplicate or one of our own is ignored."""
        if delta.writer == self.writer or not valid_writer_id(delta.writer):
            return
        try:
            self.replica.check(delta)
        except ValueError:
            with self._cond:
                self.stats.rejected += 1
            return
        self._receive(delta)

    def offer_checked(self, deltas: Iterable[Delta]) -> None:
        """Take in deltas that a decoder already checked against this grid (``wire.decode`` with this
        client's rows and cols: writer ids, cells inside the grid, states in range), e.g. the ones a
        Tick relays: each as :meth:`offer` would, under one lock and one wake-up for them all."""
        changed: list[CellWrite] = []
        with self._cond:
            for delta in deltas:
                if delta.writer == self.writer:
                    continue
                self.stats.received += 1
                changed += self._take(delta) or ()
            self._cond.notify_all()
        if changed and self.on_change is not None:
            self._notify(changed)

    def offer_relayed(self, relayed: Iterable[tuple[str, int, tuple[CellWrite, ...]]]) -> None:
        """:meth:`offer_checked` for deltas given as ``(writer, seq, cells)``, checked by a decoder against
        this grid: a Tick's relayed deltas, K - 1 of them every tick, buffered (ordered mode) without a
        ``Delta`` built for each."""
        if not self.ordered:
            self.offer_checked(Delta(w, q, c) for w, q, c in relayed)
            return
        me = self.writer
        with self._cond:
            has = self.replica.has
            buffer = self._buffer
            n = 0
            for w, seq, cells in relayed:
                if w == me:
                    continue
                n += 1  # counted as offer_checked counts: every delta of another writer
                if has(w, seq):
                    continue
                buf = buffer.get(w)
                if buf is None:
                    buffer[w] = {seq: cells}
                else:
                    buf[seq] = cells
            self.stats.received += n
            self._cond.notify_all()

    def _receive(self, delta: Delta) -> None:
        """A valid delta of another writer, from the subscription or relayed: counted, applied or
        buffered (:meth:`_take`), waiters woken, the viewer told what changed."""
        with self._cond:
            self.stats.received += 1
            changed = self._take(delta)
            self._cond.notify_all()
        if changed and self.on_change is not None:
            self._notify(changed)

    def _take(self, delta: Delta) -> list[CellWrite] | None:
        """Apply (realtime) or buffer (ordered) one valid delta (checked against this grid: decoded with
        its rows and cols, or ``Replica.check``); lock held."""
        if self.replica.has(delta.writer, delta.seq):
            return None
        if self.ordered:
            self._buffer.setdefault(delta.writer, {})[delta.seq] = delta.cells
            return None
        self.stats.applied += 1
        return self.replica.apply(delta)

    def _notify(self, changed: list[CellWrite]) -> None:
        try:
            self.on_change(changed)
        except Exception as e:  # noqa: BLE001 - a viewer bug must not kill the replica
            print(f"MapClient on_change failed: {type(e).__name__}: {e}", file=sys.stderr)

    def _drain(self, required: dict[str, int]) -> list[CellWrite]:
        """Ordered mode: apply buffered deltas in order up to ``required``; lock held."""
        changed: list[CellWrite] = []
        buffer = self._buffer
        if not buffer:
            return changed
        v = self.replica.versions
        take = self.replica.apply_pending  # every buffered delta was checked on its way in (_take's callers)
        applied = 0
        get = buffer.get
        for w, top in required.items():
            buf = get(w)
            if buf is None:
                continue
            applied += take(w, top, buf, changed)
            if buf:
                have = v.get(w, 0)
                for s in [s for s in buf if s <= have]:  # held already (it came another way too)
                    del buf[s]
            if not buf:
                del buffer[w]
        self.stats.applied += applied
        return changed

    def _known(self) -> dict[str, int]:
        """Per writer, the contiguous sequence held, applied or buffered; lock held."""
        out = dict(self.replica.versions)
        for w, buf in self._buffer.items():
            have = out.get(w, 0)
            while have + 1 in buf:
                have += 1
            if have:
                out[w] = have
        return out

    # ------------------------------------------------------------------------- waiting

    def apply_up_to(self, required: dict[str, int], timeout: float) -> bool:
        """Make the replica hold every writer's deltas up to ``required`` (and, in ordered mode, apply
        nothing beyond); True once it does, False after ``timeout`` seconds.  Gaps are fetched from
        the store after ``gap_fetch_after`` seconds of waiting."""
        deadline = time.monotonic() + timeout
        fetch_at = time.monotonic() + self.gap_fetch_after
        while True:
            with self._cond:
                changed = self._drain(required) if self.ordered else []
                ok = self.replica.holds(required)
                if not ok:
                    now = time.monotonic()
                    if now < deadline and now < fetch_at:
                        self._cond.wait(min(deadline, fetch_at) - now)
                        changed += self._drain(required) if self.ordered else []
                        ok = self.replica.holds(required)
            if changed and self.on_change is not None:
                self._notify(changed)
            if ok:
                return True
            now = time.monotonic()
            if now >= deadline:
                return False
            if now >= fetch_at:
                self.stats.gap_fetches += 1
                self._fetch(min(self.sync_timeout, max(0.05, deadline - now)))
                fetch_at = time.monotonic() + self.gap_fetch_after

    def wait_for(self, required: dict[str, int], timeout: float) -> bool:
        """Wait until the replica holds ``required`` (same as ``apply_up_to``)."""
        return self.apply_up_to(required, timeout)

    # ------------------------------------------------------------------------- outgoing

    def publish(self, writes: Iterable[tuple[int, int, int]], *, put: bool = True) -> Delta:
        """Number the writes as the next own delta, apply them locally and put them on the delta key.
        ``put=False``: not put; the caller sends the cells another way (an agent, in its action: viewers
        take the delta from it, the store from the Tick that relays it); kept until the store has it, as any own delta
        (:meth:`sync` puts it on the delta key when the store lacks it)."""
        if self.writer is None or self._pub is None:
            raise RuntimeError("this MapClient has no writer id: it cannot publish")
        cells = tuple((int(r), int(c), int(s)) for r, c, s in writes)
        with self._cond:
            delta = Delta(self.writer, self._seq + 1, cells)
            self.replica.check(delta)  # ValueError before anything changes
            self._seq += 1
            changed = self.replica.apply(delta)
            self.stats.applied += 1
            self.stats.published += 1
            self._own[delta.seq] = delta
            self._cond.notify_all()
        if put:
            self._pub.put(wire.encode(delta))
        if changed and self.on_change is not None:
            self._notify(changed)
        return delta

    # ------------------------------------------------------------------------- store sync

    def _query(self, req: SyncRequest, timeout: float) -> SyncReply | None:
        try:
            replies = self.session.get(self.keys.sync, payload=wire.encode(req), timeout=timeout,
                                           encoding=_ENC_SYNC)
            for reply in replies:
                if reply.ok is None:
                    continue
                try:
                    return wire.decode(reply.ok.payload.to_bytes(), SyncReply, rows=self.rows, cols=self.cols)
                except wire.WireError:
                    with self._cond:
                        self.stats.rejected += 1
        except zenoh.ZError:
            return None
        return None

    def _fetch(self, timeout: float) -> SyncReply | None:
        """Ask the store for deltas above what we hold and take them in."""
        with self._cond:
            req = SyncRequest(versions=self._known(), want_snapshot=False)
        reply = self._query(req, timeout)
        if reply is not None:
            self._absorb(reply)
        return reply

    def _absorb(self, reply: SyncReply) -> None:
        changed: list[CellWrite] = []
        with self._cond:
            if reply.snapshot is not None:
                before = self.grid.array.copy() if self.on_change is not None else None
                self.replica.merge_snapshot(reply.snapshot)
                if before is not None:
                    rs, cs = np.nonzero(before != self.grid.array)
                    arr = self.grid.array
                    changed += [(int(r), int(c), int(arr[r, c])) for r, c in zip(rs, cs, strict=True)]
            for d in reply.deltas:
                if d.writer != self.writer:
                    changed += self._take(d) or []
                elif not self.replica.has(d.writer, d.seq):
                    # our writer id, a delta we never held: an earlier process of this robot wrote it (an
                    # agent started again after a crash).  History from before this process, applied at once
                    # in either mode (no Tick names our own deltas); before, it was skipped, and the cells
                    # the crashed process had covered, planned or found blocked stayed unknown to us
                    self.stats.applied += 1
                    changed += self.replica.apply_checked(d.writer, d.seq, d.cells)
            self.stats.syncs += 1
            self._cond.notify_all()
        if changed and self.on_change is not None:
            self._notify(changed)

    def sync(self, timeout: float | None = None) -> bool:
        """Re-sync both ways with the store: pull what the replica lacks (a snapshot the first time in
        realtime mode), push own deltas the store lacks.  False when the store did not answer."""
        timeout = self.sync_timeout if timeout is None else timeout
        with self._sync_lock:
            with self._cond:
                first = not self._synced_once
                req = SyncRequest(versions=self._known(), want_snapshot=first and not self.ordered)
            reply = self._query(req, timeout)
            if reply is None:
                return False
            self._absorb(reply)
            push: list[Delta] = []
            with self._cond:
                self._synced_once = True
                if self.writer is not None:
                    have = reply.versions.get(self.writer, 0)
                    for s in [s for s in self._own if s <= have]:
                        del self._own[s]
                    if have > self._seq:  # an earlier process of this robot wrote these: go on after them
                        self._seq = have
                    push = [self._own[s] for s in sorted(self._own)]
            for d in push:
                self._pub.put(wire.encode(d))
            with self._cond:
                self.stats.pushed += len(push)
            return True

    def _on_store(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.store_seen = True
            self._resync.set()
        else:
            self.store_seen = False

    FOLLOW_UP_S = (1.0, 3.0)  # extra pulls after a re-sync, seconds after the one before

    def _resync_loop(self) -> None:
        while not self._closed:
            if not self._resync.wait(0.5):
                continue
            self._resync.clear()
            for _ in range(20):
                if self._closed or self.sync():
                    break
                time.sleep(0.2)
            # the other clients push what they wrote while the store was away when *they* see it
            # again, maybe after our pull, and their put can reach us before our subscription is
            # declared again at the router: pull again a little later (merges are idempotent)
            for delay in self.FOLLOW_UP_S:
                if self._closed or self._resync.wait(delay):
                    break  # closing, or the store came back again: start over
                self.sync()

    def close(self) -> None:
        """Undeclare the subscribers and the publisher (the caller closes the session).  The publisher goes
        after the re-sync thread has ended: a sync it was in puts what it pushes on it (before, the thread
        died with 'Undeclared publisher' when the store's answer came after close had begun)."""
        self._closed = True
        self._resync.set()
        for obj in (self._live, self._sub, self._action_sub):
            if obj is not None:
                with contextlib.suppress(Exception):
                    obj.undeclare()
        if self._worker is not None and self._worker is not threading.current_thread():
            self._worker.join(5)
        if self._pub is not None:
            with contextlib.suppress(Exception):
                self._pub.undeclare()
