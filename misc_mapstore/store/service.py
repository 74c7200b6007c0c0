"""misc-mapstore: the shared map's store service.

It opens Zenoh (router mode by default, so nothing else is needed on one machine), subscribes to every
robot's deltas (``misc/<run>/robot/*/delta``, and the ones the world relays in its Tick on
``misc/<run>/tick``: the deltas of every robot's actions, one message a tick), merges them with the lattice, answers sync queries on
``misc/<run>/map/sync`` (a ``misc-sync-request/1`` payload: a snapshot with its version vector, or the
deltas above a given vector, msgpack), and declares the liveliness token ``misc/<run>/store``.
For people and generic Zenoh tools: a get with no payload on ``misc/<run>/map`` or ``map/sync`` is
answered with the map as JSON (``misc-map/1``: rows, cols, state codes, one digit string per row,
the version vector); ``misc/<run>/map`` with a ``misc-sync-request/1`` payload, or with the selector
parameter ``format=msgpack``, answers the binary form (``misc-sync-reply/1``).  The JSON map is also
put on ``misc/<run>/map`` at most ``MAP_PUT_HZ`` times a second while it changes, and once at the end.
Every put and reply carries its Zenoh encoding (``application/msgpack;<schema>/1`` or
``application/json``).  With ``--data-dir`` every delta is logged and
fsynced before it is acknowledged (before it shows in a sync answer); periodic snapshots compact the
log, and a restart replays it.

The core (``MapStore``: validation, merge, history, sync answers, persistence) is plain Python; the
Zenoh part (``ZenohStore``) is a thin adapter over it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import zenoh

from misc_mapstore.cli_args import OneLineParser, nonneg_float, positive_float
from misc_mapstore.lifeline import follow_parent, parent_gone, stop_on_signals
from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol import jsonview
from misc_mapstore.protocol.keys import RUN_ID_RULE, Keys, valid_run_id
from misc_mapstore.protocol.lattice import Delta, Replica, Snapshot
from misc_mapstore.protocol.messages import SyncReply, SyncRequest, Tick
from misc_mapstore.store.persist import DeltaLog, DirLock, PersistError, check_run, claim_run, recover
from misc_mapstore.viz.options import add_viewer_args, has_viewer_options
from misc_mapstore.zenoh_cfg import add_zenoh_args, config_from_args, zenoh_reason

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
LOST_HISTORY_S = (5.0, 60.0)  # from this long after its start until that: a store says what history it lacks
MAX_HISTORY = 500_000  # deltas kept in memory to answer "deltas since" queries
REPLY_CELLS = 200_000  # a deltas answer larger than this becomes a snapshot answer
MAP_PUT_HZ = 2.0  # the JSON map put on misc/<run>/map at most this often (when it changed)
SYNC_REPLY_ENCODING = f"{jsonview.MSGPACK};{wire.schema_of(SyncReply)}/{wire.VERSION}"


@dataclass
class StoreStats:
    received: int = 0  # delta messages that arrived
    applied: int = 0  # accepted (acknowledged) deltas merged into the map
    duplicates: int = 0  # deltas the store already held (nothing new)
    rejected: int = 0  # bad messages (undecodable, wrong schema, out of range, wrong writer, ...)
    replayed: int = 0  # deltas replayed from the log at start
    sync_queries: int = 0
    bad_queries: int = 0
    reasons: dict[str, int] = field(default_factory=dict)  # rejected messages by first word of reason

    def line(self, writers: int) -> str:
        d = asdict(self)
        d.pop("reasons")
        return " ".join(f"{k}={v}" for k, v in d.items()) + f" writers={writers}"


class MapStore:
    """The store's state: a replica, the per-writer delta history, stats, optional persistence.

    Thread-safe: ``receive`` and ``answer`` may be called from any thread (Zenoh callbacks).
    """

    def __init__(
        self,
        rows: int,
        cols: int,
        data_dir: str | None = None,
        *,
        fsync_interval: float = 0.02,
        compact_interval: float = 30.0,
        max_history: int = MAX_HISTORY,
        max_bytes: int = wire.MAX_BYTES,
        salvage: bool = False,
    ) -> None:
        self.rows = rows
        self.cols = cols
        self.replica = Replica(rows, cols)
        self.stats = StoreStats()
        self.max_history = max_history
        self.max_bytes = max_bytes
        self._lock = threading.Lock()
        self._history: dict[str, dict[int, Delta]] = {}
        self._top: dict[str, int] = {}  # highest seq held per writer
        self._floor: dict[str, int] = {}  # history at or below this seq was dropped (snapshot only)
        self._first: dict[str, int] = {}  # the first seq this store took of each writer (replayed ones too)
        self._held = 0
        self.log: DeltaLog | None = None
        self.data_dir = data_dir
        self.recovered = None
        self.lock: DirLock | None = None
        if data_dir is not None:
            self.lock = DirLock(data_dir)  # before reading: a second store must not touch the files
            try:
                rec = recover(data_dir, rows, cols, salvage=salvage)
            except BaseException:
                self.lock.release()
                raise
            if rec.snapshot is not None:
                self.replica.merge_snapshot(rec.snapshot)
                self._floor = dict(rec.snapshot.versions)
            for d in rec.deltas:
                self._commit_one(d)
            self.stats.replayed = len(rec.deltas)
            self.recovered = rec
            self.log = DeltaLog(
                data_dir,
                self._on_durable,
                self._compact_source,
                interval=fsync_interval,
                compact_interval=compact_interval,
                logged=len(rec.deltas),
            )

    # ------------------------------------------------------------------------- deltas in

    def receive(self, key_robot: str | None, payload) -> Delta | None:
        """Validate one delta message from robot ``key_robot``'s delta key; queue or apply it.

        Returns the delta when accepted (it is acknowledged once durable), None when it was a
        duplicate; raises ``wire.WireError`` (and counts it) when rejected.
        """
        raw = payload if isinstance(payload, bytes) else None
        return self._accept(self._counted(wire.robot_delta, payload, Delta, key_robot), raw)

    def receive_tick(self, payload) -> list[Delta]:
        """Take the deltas a ``misc-tick/1`` relays (every robot's deltas that came with its actions since
        the previous Tick), as :meth:`receive` takes one from a delta key: one message a tick instead of
        one action per robot.  Returns the deltas accepted (duplicates left out); a bad Tick raises
        ``wire.WireError`` (counted, nothing taken)."""
        tick = self._counted(wire.decode, payload, Tick)
        out = []
        for rid, tr in tick.robots.items():
            for seq, cells in tr.deltas:
                d = self._accept(Delta(rid, seq, cells), None)
                if d is not None:
                    out.append(d)
        return out

    def _counted(self, decode, payload, *args):
        """``decode(payload, *args)`` against this store's grid and size limit; a bad message is counted
        rejected and its ``wire.WireError`` raised."""
        try:
            return decode(payload, *args, rows=self.rows, cols=self.cols, max_bytes=self.max_bytes)
        except wire.WireError as e:
            self._count_rejected(e)
            raise

    def _count_rejected(self, e: wire.WireError) -> None:
        with self._lock:
            self.stats.received += 1
            self.stats.rejected += 1
            word = e.reason.split(":", 1)[0][:40]
            self.stats.reasons[word] = self.stats.reasons.get(word, 0) + 1

    def _accept(self, delta: Delta, raw: bytes | None) -> Delta | None:
        """A checked delta: a duplicate is counted and dropped; else merged (no log) or logged, merged
        once durable."""
        with self._lock:
            self.stats.received += 1
            if self.replica.has(delta.writer, delta.seq):
                g = self.replica.grid
                if all(g.get(r, c) >= s for r, c, s in delta.cells):
                    self.stats.duplicates += 1
                    return None
            if self.log is None:
                self._commit_one(delta)
                return delta
        self.log.submit(delta, raw if raw is not None else wire.encode(delta))
        return delta

    def _on_durable(self, deltas: list[Delta]) -> None:
        with self._lock:
            for d in deltas:
                self._commit_one(d)

    def _commit_one(self, d: Delta) -> None:
        """Merge an acknowledged delta (lock held)."""
        self.replica.apply(d)
        self.stats.applied += 1
        self._first.setdefault(d.writer, d.seq)
        h = self._history.setdefault(d.writer, {})
        old = h.get(d.seq)
        if old is None:
            h[d.seq] = d
            self._held += 1
        elif old != d:  # the same seq twice with other cells: keep both writes
            h[d.seq] = Delta(d.writer, d.seq, old.cells + d.cells)
        if d.seq > self._top.get(d.writer, 0):
            self._top[d.writer] = d.seq

    def _compact_source(self) -> tuple[Snapshot, list[Delta]]:
        """For compaction: the snapshot and the deltas it does not cover (ahead of a gap)."""
        with self._lock:
            snap = self.replica.snapshot()
            keep = self._above(snap.versions)
            if self._held > self.max_history:
                self._prune(snap.versions)
            return snap, keep

    def _prune(self, versions: dict[str, int]) -> None:
        for w, h in self._history.items():
            v = versions.get(w, 0)
            for s in [s for s in h if s <= v]:
                del h[s]
                self._held -= 1
            if v > self._floor.get(w, 0):
                self._floor[w] = v

    # ------------------------------------------------------------------------- sync answers

    def _above(self, versions: dict[str, int]) -> list[Delta]:
        """Held deltas with seq above ``versions`` (lock held), by writer then seq."""
        out: list[Delta] = []
        for w in sorted(self._history):
            h = self._history[w]
            base = versions.get(w, 0)
            top = self._top.get(w, 0)
            if top <= base:
                continue
            if top - base <= 2 * len(h):
                out.extend(h[s] for s in range(base + 1, top + 1) if s in h)
            else:
                out.extend(h[s] for s in sorted(h) if s > base)
        return out

    def answer(self, req: SyncRequest) -> SyncReply:
        with self._lock:
            self.stats.sync_queries += 1
            versions = dict(self.replica.versions)
            lacks_history = any(req.versions.get(w, 0) < f for w, f in self._floor.items() if f > 0)
            if not req.want_snapshot and not lacks_history:
                deltas = self._above(req.versions)
                if sum(len(d.cells) for d in deltas) <= REPLY_CELLS:
                    return SyncReply(snapshot=None, deltas=tuple(deltas), versions=versions)
            snap = self.replica.snapshot()
            return SyncReply(snapshot=snap, deltas=tuple(self._above(snap.versions)), versions=versions)

    def answer_bytes(self, payload) -> bytes:
        """Decode a sync request (empty payload: snapshot) and encode the answer."""
        try:
            if payload is None or len(payload) == 0:
                req = SyncRequest()
            else:
                req = wire.decode(payload, SyncRequest, max_bytes=self.max_bytes)
        except wire.WireError:
            with self._lock:
                self.stats.bad_queries += 1
            raise
        return wire.encode(self.answer(req))

    # ------------------------------------------------------------------------- misc

    def snapshot(self) -> Snapshot:
        with self._lock:
            return self.replica.snapshot()

    def lost_history(self) -> dict[str, tuple[int, int]]:
        """Writers whose deltas from before the first one this store took are still missing: per writer
        (lowest, highest) missing seq.  A gap at the bottom that stays after the writers' re-sync (they put
        again every delta the store has not acknowledged) was acknowledged by an earlier store and is
        lost to this one: it started on a run under way with an empty map (no ``--data-dir``, or not
        the first store's)."""
        with self._lock:
            vv = self.replica.versions
            return {w: (vv.get(w, 0) + 1, first - 1) for w, first in sorted(self._first.items())
                    if vv.get(w, 0) < first - 1 and first - 1 > self._floor.get(w, 0)}

    def fill_lost(self, lost: dict[str, tuple[int, int]]) -> int:
        """Take the deltas of ``lost`` (per writer, the lowest and highest missing seq: :meth:`lost_history`)
        as empty ones, logged as any other: the writers' version vector is contiguous again, so their later
        deltas are acknowledged and a replica that joins later (an added robot's) holds what a Tick names.
        Before, the store never acknowledged a delta of those writers again: every re-sync put all of them
        again (118,327 duplicates in a 70 s run), ``--dump-map`` never converged, and a robot added after
        the restart waited 10 s for deltas nobody had, missed its deadline and was failed.  Their cells
        stay lost to this store (said in the warning line); one that comes after all is still merged."""
        n = 0
        for w, (a, b) in lost.items():
            for seq in range(a, b + 1):
                d = Delta(w, seq, ())
                with self._lock:
                    if self.replica.has(w, seq):
                        continue
                    if self.log is None:
                        self._commit_one(d)
                        n += 1
                        continue
                self.log.submit(d, wire.encode(d))
                n += 1
        return n

    def writers(self) -> int:
        with self._lock:
            return len(self.replica.versions)

    def stats_line(self) -> str:
        with self._lock:
            return self.stats.line(len(self.replica.versions))

    def wait_durable(self, timeout: float = 5.0) -> bool:
        return True if self.log is None else self.log.wait_durable(timeout)

    def close(self) -> None:
        """Write and fsync what is queued and compact (a clean restart then replays nothing)."""
        if self.log is not None:
            self.log.close()
            self.log = None
        if self.lock is not None:
            self.lock.release()
            self.lock = None


class ZenohStore:
    """The Zenoh adapter: delta subscriber, sync queryable and liveliness token over a MapStore."""

    def __init__(self, session: zenoh.Session, keys: Keys, store: MapStore, *, verbose: bool = False) -> None:
        self.session = session
        self.keys = keys
        self.store = store
        self.verbose = verbose
        self._sub = session.declare_subscriber(keys.all_robots("delta"), self._on_delta)
        # an agent's delta comes in its action, and the world relays it in the next Tick: the store takes
        # it from there (one message a tick, not one action per robot); the delta key is for re-sends
        self._tick_sub = session.declare_subscriber(keys.tick, self._on_tick)
        self._queryable = session.declare_queryable(keys.sync, self._on_query)
        self._map_queryable = session.declare_queryable(keys.map, self._on_map_query)
        self._token = session.liveliness().declare_token(keys.store_token)
        self._map_put_versions: dict[str, int] | None = None
        self._map_put_at = 0.0

    def _on_delta(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        robot = self.keys.robot_of(key)
        try:
            self.store.receive(robot, sample.payload.to_bytes())
        except wire.WireError as e:
            if self.verbose:
                print(f"misc-mapstore: rejected a delta on {key}: {e.reason}", file=sys.stderr, flush=True)
        except Exception as e:  # noqa: BLE001 - never let a callback die on one message
            print(f"misc-mapstore: error on {key}: {type(e).__name__}: {e}", file=sys.stderr, flush=True)

    def _on_tick(self, sample: zenoh.Sample) -> None:
        try:
            self.store.receive_tick(sample.payload.to_bytes())
        except wire.WireError as e:
            if self.verbose:
                print(f"misc-mapstore: rejected a tick: {e.reason}", file=sys.stderr, flush=True)
        except Exception as e:  # noqa: BLE001 - never let a callback die on one message
            print(f"misc-mapstore: error on the tick: {type(e).__name__}: {e}", file=sys.stderr, flush=True)

    def map_json(self) -> bytes:
        return json.dumps(jsonview.map_json(self.store.snapshot()), separators=(",", ":")).encode()

    def _on_query(self, query: zenoh.Query) -> None:
        self._answer(query, self.keys.sync, plain_msgpack=False)

    def _on_map_query(self, query: zenoh.Query) -> None:
        self._answer(query, self.keys.map, plain_msgpack=_param(query, "format") == "msgpack")

    def _answer(self, query: zenoh.Query, key: str, *, plain_msgpack: bool) -> None:
        """A sync request (msgpack payload) gets the msgpack answer; a get with no payload the JSON map,
        or (``plain_msgpack``) the msgpack snapshot answer.  Always replied from ``key``."""
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            if not payload and not plain_msgpack:
                query.reply(key, self.map_json(), encoding=zenoh.Encoding(jsonview.JSON))
                return
            reply = self.store.answer_bytes(payload or None)
        except wire.WireError as e:
            query.reply_err(f"bad sync request: {e.reason}".encode(), encoding=zenoh.Encoding("text/plain"))
            return
        except Exception as e:  # noqa: BLE001
            query.reply_err(f"store error: {type(e).__name__}: {e}".encode(), encoding=zenoh.Encoding("text/plain"))
            return
        query.reply(key, reply, encoding=zenoh.Encoding(SYNC_REPLY_ENCODING))

    def put_map(self, force: bool = False) -> bool:
        """Put the JSON map on ``misc/<run>/map`` if it changed (at most MAP_PUT_HZ a second unless
        ``force``); True when it was put."""
        now = time.monotonic()
        if not force and now - self._map_put_at < 1.0 / MAP_PUT_HZ:
            return False
        snap = self.store.snapshot()
        if snap.versions == self._map_put_versions and not force:
            return False
        self._map_put_at, self._map_put_versions = now, dict(snap.versions)
        data = json.dumps(jsonview.map_json(snap), separators=(",", ":")).encode()
        try:
            self.session.put(self.keys.map, data, encoding=zenoh.Encoding(jsonview.JSON))
        except Exception as e:  # noqa: BLE001 - a closed session at shutdown
            print(f"misc-mapstore: map put failed: {e}", file=sys.stderr, flush=True)
            return False
        return True

    def close(self) -> None:
        for obj in (self._token, self._queryable, self._map_queryable, self._sub, self._tick_sub):
            with contextlib.suppress(Exception):  # closing anyway
                obj.undeclare()


def _param(query: zenoh.Query, name: str) -> str | None:
    try:
        return query.parameters.get(name)
    except Exception:  # noqa: BLE001 - no or odd parameters
        return None


# ----------------------------------------------------------------------------------- main


@dataclass(frozen=True, slots=True)
class GridShape:
    """The shared map's shape: rows, columns, and the cell size in world units (for the viewer)."""

    rows: int
    cols: int
    cell_size: float = 1.0


MapShape = Callable[[str, float | None], GridShape]
"""``--map MAP`` -> its grid's shape: the floor plans are the world's, so the caller hands this in
(``misc_world.launch.mapstore`` for the ``misc-mapstore`` command); it raises with a one-line reason."""


def grid_shape(args: argparse.Namespace, map_shape: MapShape | None) -> GridShape:
    """The grid from ``--rows``/``--cols``, or from ``--map`` through ``map_shape``; SystemExit with one
    line otherwise."""
    if args.rows is not None or args.cols is not None:
        if args.rows is None or args.cols is None or args.rows <= 0 or args.cols <= 0:
            raise SystemExit("misc-mapstore: give both --rows and --cols, positive")
        if (err := wire.grid_size_error(args.rows, args.cols)) is not None:
            raise SystemExit(f"misc-mapstore: {err}")
        if args.map is None:
            return GridShape(args.rows, args.cols, args.cell_size if args.cell_size is not None else 1.0)
    elif args.cell_size is not None:
        raise SystemExit("misc-mapstore: --cell-size goes with --rows and --cols (--map gives its own)")
    if args.map is not None:  # --map '': the loader says the name is empty
        d = args.robot_diameter
        if d is not None and not (d > 0 and d != float("inf")):  # nan fails both
            raise SystemExit(f"misc-mapstore: --robot-diameter must be a finite number > 0, got {d}")
        if map_shape is None:
            raise SystemExit("misc-mapstore: --map needs the misc-mapstore command (it reads floor plans); "
                             "give --rows R --cols C here")
        try:
            shape = map_shape(args.map, args.robot_diameter)
        except Exception as e:  # noqa: BLE001 - MapError and friends: one clear line
            raise SystemExit(f"misc-mapstore: {e}") from None
        if (err := wire.grid_size_error(shape.rows, shape.cols)) is not None:
            raise SystemExit(f"misc-mapstore: {err}")
        if args.rows is not None and (args.rows, args.cols) != (shape.rows, shape.cols):
            # before: --rows/--cols won without a word, and the world of that --map then refused the store
            raise SystemExit(f"misc-mapstore: --map {args.map} is a {shape.rows} x {shape.cols} grid, not --rows "
                             f"{args.rows} --cols {args.cols}: give --map alone (or the same size)")
        return shape
    raise SystemExit("misc-mapstore: give the grid size with --rows R --cols C, or --map MAP")


CLASH_WAIT_S = 12.0  # another store's token: wait this long for it to go (a killed store's, until its lease)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog="misc-mapstore", description="The shared-map store of a MISC run, with its embedded Zenoh router (listening on\n"
        "tcp/127.0.0.1:7447 unless --listen); with --connect, a peer of that router instead.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples (README \"The parts, one per machine if you like\"):\n"
               "  misc-mapstore --listen tcp/127.0.0.1:7447 --run demo --map paper\n"
               "  misc-mapstore --listen tcp/0.0.0.0:7447 --run demo --map plan.json --data-dir /var/lib/misc/demo"
               "   restarted, it replays its map\n"
               "exit status: 0 stopped (SIGINT/SIGTERM); 1 its stop took over 8 s (the data dir is written all "
               "the same);\n"
               "  2 bad input, its port or data dir in use, or the run has a store already")
    p.add_argument("--run", default="misc", help="run id: keys live under misc/RUN/ (default misc)")
    p.add_argument("--rows", type=int, help="grid rows (with --cols, instead of --map)")
    p.add_argument("--cols", type=int, help="grid columns (with --rows, instead of --map)")
    p.add_argument("--cell-size", type=positive_float, default=None, metavar="S",
                   help="with --rows/--cols: the cell's side in world units, for the viewer (default 1)")
    p.add_argument("--map", help="take the grid size (and cell size) from this map (built-in name or file)")
    p.add_argument("--robot-diameter", type=float, default=None, metavar="D",
                   help="with --map: the robot body's diameter, the world's; cells are D / 0.9 (default 18: cells "
                        "of 20; 0.18 m for ROS maps)")
    p.add_argument("--data-dir", help="persist the map here (delta log + snapshots); replayed on restart")
    p.add_argument(
        "--salvage", action="store_true",
        help="start even if the delta log has damaged records in its middle: keep every intact record, "
        "drop the damaged ones (the original is kept as deltas.log.corrupt); without it such a log "
        "makes the store exit 2, changing nothing",
    )
    p.add_argument("--fsync-interval", type=nonneg_float, default=0.02, help="seconds between batched fsyncs (default 0.02)")
    p.add_argument("--compact-interval", type=positive_float, default=30.0, help="seconds between compactions (default 30)")
    p.add_argument("--clash-wait", type=nonneg_float, default=CLASH_WAIT_S, metavar="S",
                   help="another store's liveliness token on this run: seconds to wait for it to go (a store "
                        "killed a moment ago keeps it until its lease ends) before exiting with status 2 "
                        f"(default {CLASH_WAIT_S:g})")
    p.add_argument(
        # a finite number > 0: before, --stats -1 printed a line every 0.2 s and --stats nan none at all
        "--stats", nargs="?", type=positive_float, const=5.0, default=None, metavar="SECONDS",
        help="print a stats line every SECONDS (default 5); one is always printed at exit",
    )
    p.add_argument("--verbose", action="store_true", help="log every rejected message")
    add_zenoh_args(p, mode_default_help="router; peer with --connect")
    # Rerun (misc_mapstore.viz.stream): store/map about once a second and store/stats/*; process name "store"
    add_viewer_args(p)
    return p


class StoreViewer:
    """The store's Rerun logging (``misc_mapstore.viz.stream.StoreView``, process ``store``, recording id
    ``--recording-id`` or the run id): its map and counters at the run's latest tick, which it follows
    on ``misc/<run>/progress`` (the world's, twice a second).  Built only when a viewer option is given,
    in a background thread at once (Rerun's import, about 0.6 s of CPU, does not delay the store's
    service, and is over before the run's clock starts)."""

    def __init__(self, args: argparse.Namespace, session: zenoh.Session, keys: Keys, store: MapStore,
                 cell_size: float) -> None:
        self.store = store
        self.cell_size = cell_size
        self.tick: int | None = None
        self.sim_time: float | None = None
        self.view = None
        self._sub = session.declare_subscriber(keys.progress, self._on_progress)
        self._thread = threading.Thread(target=self._build, args=(args,), name="rerun-setup", daemon=True)
        self._thread.start()

    def _build(self, args: argparse.Namespace) -> None:
        try:
            from misc_mapstore.viz.stream import StoreView, Viz

            viz = Viz.from_args(args, recording_id=getattr(args, "recording_id", None) or args.run, process="store")
            self.view = StoreView(viz, self.cell_size)
        except Exception as e:  # noqa: BLE001 - no viewer, the store serves on
            print(f"misc-mapstore: Rerun logging disabled: {type(e).__name__}: {e}", file=sys.stderr, flush=True)

    def _on_progress(self, sample: zenoh.Sample) -> None:
        from misc_mapstore.protocol.messages import Progress

        try:
            pr = jsonview.decode_payload(sample.payload.to_bytes(), Progress, str(sample.encoding))
        except Exception:  # noqa: BLE001 - anything on the key: ignored
            return
        if self.tick is None or pr.tick >= self.tick:
            self.tick, self.sim_time = pr.tick, pr.sim_time

    def update(self, force: bool = False) -> None:
        view = self.view
        if view is None:
            return
        st = self.store.stats
        stats = {"received": st.received, "applied": st.applied, "rejected": st.rejected}
        view.update(self.tick if self.tick is not None else 0, self.sim_time or 0.0, stats,
                    self.store.snapshot, force=force)

    def unsubscribe(self) -> None:
        if self._sub is not None:
            with contextlib.suppress(Exception):
                self._sub.undeclare()
            self._sub = None

    def close(self) -> None:
        """The final frame (call after the store is closed: every delta it acknowledged is in), close."""
        self.unsubscribe()
        self._thread.join(15.0)
        self.update(force=True)
        if self.view is not None:
            self.view.close()


class LostHistoryCheck:
    """Says once, in one warning line, when this store started on a run under way with an empty map (no
    ``--data-dir``, or not the first store's): the robots' deltas an earlier store had acknowledged are
    lost to it, so its map (``misc/R/map``, a late agent's replica, misc-ros2's final map) lacks the cells
    written before, while the world's coverage and report count them.  Found by QA: a hand-started store
    killed and started again without ``--data-dir`` served 679 covered cells of a complete run's 1119,
    without a word.  Checked once a second between :data:`LOST_HISTORY_S` after the start (the robots'
    re-sync puts again what no store acknowledged)."""

    def __init__(self, run: str, store: MapStore, now: float | None = None) -> None:
        self.run = run
        self.store = store
        t0 = time.monotonic() if now is None else now
        self.start, self.end = t0 + LOST_HISTORY_S[0], t0 + LOST_HISTORY_S[1]
        self.next = self.start
        self.said: set[str] = set()

    def poll(self, now: float | None = None) -> str | None:
        now = time.monotonic() if now is None else now
        if now < self.next or now > self.end:
            return None
        self.next = now + 1.0
        lost = {w: r for w, r in self.store.lost_history().items() if w not in self.said}
        if not lost:
            return None
        self.said |= set(lost)
        which = ", ".join(f"robot {w}'s deltas {a}-{b}" if a < b else f"robot {w}'s delta {a}"
                          for w, (a, b) in lost.items())
        verb = "are" if len(lost) > 1 or any(a < b for a, b in lost.values()) else "is"
        line = (f"misc-mapstore: warning: run {self.run} was under way when this store started with an empty map "
                f"(no --data-dir, or not the first store's): {which} {verb} lost to it, so its map lacks the cells "
                f"written before (the world's coverage and report count them; it takes them as empty, so that "
                f"it acknowledges what those robots write next and a robot added later can join); to keep the "
                f"map across a store's restart, start it again with the same --data-dir")
        print(line, file=sys.stderr, flush=True)
        self.store.fill_lost(lost)
        return line


def _other_store(session: zenoh.Session, keys: Keys, wait: float = CLASH_WAIT_S,
                 stop: threading.Event | None = None) -> str | None:
    """The key of another store's liveliness token on this run if one stays up ``wait`` seconds (issue 11
    item 8; a store killed a moment ago keeps its token at the router until its lease runs out)."""
    end = time.monotonic() + wait
    said = False
    while True:
        found = None
        try:
            for r in session.liveliness().get(keys.store_token, timeout=1.0):
                if r.ok is not None:
                    found = str(r.ok.key_expr)
        except Exception:  # noqa: BLE001 - no answer: nobody to clash with
            return None
        if found is None or time.monotonic() >= end or (stop is not None and stop.is_set()):
            return found
        if not said:
            print(f"misc-mapstore: {found} is up: another store on this run? waiting up to {wait:.0f} s for it "
                  "to go", flush=True)
            said = True
        time.sleep(0.5)


def main(argv: list[str] | None = None, *, map_shape: MapShape | None = None) -> int:
    """``misc-mapstore``; ``map_shape`` reads ``--map`` (without it, the grid is ``--rows``/``--cols``)."""
    parent = follow_parent()  # started by misc-sim: end with it
    args = build_parser().parse_args(argv)
    if not valid_run_id(args.run):
        print(f"misc-mapstore: bad run id {args.run!r}: {RUN_ID_RULE}", file=sys.stderr)
        return 2
    try:
        shape = grid_shape(args, map_shape)
    except SystemExit as e:
        print(e, file=sys.stderr)
        return 2
    keys = Keys(args.run)
    listen = list(args.listen) or ([] if args.connect else [DEFAULT_LISTEN])
    mode = args.mode or ("peer" if args.connect else "router")
    args.listen = listen

    stop = threading.Event()
    stop_on_signals(stop)

    if args.data_dir and os.path.exists(args.data_dir) and not os.path.isdir(args.data_dir):
        # before: "[Errno 17] File exists: '/etc/passwd'"
        print(f"misc-mapstore: --data-dir {args.data_dir} is a file, not a directory", file=sys.stderr)
        return 2
    try:
        if args.data_dir:
            check_run(args.data_dir, args.run)
        store = MapStore(
            shape.rows, shape.cols, args.data_dir, fsync_interval=args.fsync_interval,
            compact_interval=args.compact_interval, salvage=args.salvage,
        )
        if args.data_dir:
            claim_run(args.data_dir, args.run)
    except PersistError as e:
        print(f"misc-mapstore: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # the data directory cannot be made or read: one line without the errno
        where = "" if e.filename in (None, args.data_dir) else f"{e.filename}: "
        print(f"misc-mapstore: --data-dir {args.data_dir}: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    if args.data_dir:
        rec = store.recovered
        extra = f", cut a torn record of {rec.torn_bytes} bytes" if rec.torn_bytes else ""
        extra += f", skipped {rec.bad_records} bad records" if rec.bad_records else ""
        if rec.skipped:
            extra += (f", salvaged: skipped {rec.skipped} damaged record(s) ({rec.skipped_bytes} bytes; "
                      f"the original log is kept as {args.data_dir}/deltas.log.corrupt)")
        if rec.converted:
            extra += ", rewrote the log from format 1 to format 2"
        print(
            f"misc-mapstore: data dir {args.data_dir}: snapshot "
            f"{'loaded' if rec.snapshot is not None else 'none'}, replayed {store.stats.replayed} deltas{extra}",
            flush=True,
        )
    try:
        session = zenoh.open(config_from_args(args, mode))
    except Exception as e:  # noqa: BLE001 - zenoh errors: one line
        print(f"misc-mapstore: cannot open zenoh ({mode}, listen {listen}, connect {args.connect}): {zenoh_reason(e)}",
              file=sys.stderr)
        store.close()
        return 2
    other = _other_store(session, keys, wait=args.clash_wait, stop=stop)
    if other is not None:
        print(f"misc-mapstore: run {args.run} already has a store (liveliness token {other} is up on this "
              f"Zenoh network); not starting a second one", file=sys.stderr)
        session.close()
        store.close()
        return 2
    zs = None
    viewer = None
    done = threading.Event()
    close_lock = threading.Lock()
    try:
        zs = ZenohStore(session, keys, store, verbose=args.verbose)
        if has_viewer_options(args):
            viewer = StoreViewer(args, session, keys, store, shape.cell_size)
        print(
            f"misc-mapstore: ready run={args.run} grid={shape.rows}x{shape.cols} mode={mode} listen={','.join(listen) or '-'}"
            f" connect={','.join(args.connect) or '-'}",
            flush=True,
        )
        next_stats = time.monotonic() + (args.stats or 0)
        lost_check = LostHistoryCheck(args.run, store)
        threading.Thread(target=_bounded_shutdown, args=(stop, done, store, close_lock, parent),
                         name="misc-store-exit", daemon=True).start()
        while not stop.wait(0.2):
            if args.stats and time.monotonic() >= next_stats:
                print(f"misc-mapstore: stats {store.stats_line()}", flush=True)
                next_stats += args.stats
            if viewer is not None:
                viewer.update()
            zs.put_map()
            lost_check.poll()
    finally:
        if viewer is not None:
            viewer.unsubscribe()
        if zs is not None:
            zs.put_map(force=True)  # the final map, for a late subscriber or a Zenoh storage
            zs.close()
        session.close()
        with close_lock:
            store.close()
        if viewer is not None:
            viewer.close()
        print(f"misc-mapstore: stats {store.stats_line()}", flush=True)
        done.set()
    return 0


SHUTDOWN_S = 8.0  # a stop that has not finished by then (Zenoh undeclares, the session's close) is cut short


def _bounded_shutdown(stop: threading.Event, done: threading.Event, store: MapStore, close_lock: threading.Lock,
                      parent: int) -> None:
    """Once asked to stop, the store ends within ``SHUTDOWN_S``: if Zenoh hangs, the data dir is still
    written, fsynced and compacted, and the process exits (status 1) rather than stay behind.  This thread
    also notices a dead launcher itself: a SIGTERM's Python handler runs only when the main thread runs
    Python, and a main thread blocked in a Zenoh call (a put towards a congested peer) never would."""
    while not stop.wait(0.5):
        if parent_gone(parent):
            stop.set()
    if done.wait(SHUTDOWN_S):
        return
    print(f"misc-mapstore: shutting down took over {SHUTDOWN_S:.0f} s (closing Zenoh); data dir closed, exiting",
          file=sys.stderr, flush=True)
    with close_lock:
        store.close()
    os._exit(1)


if __name__ == "__main__":
    sys.exit(main())
