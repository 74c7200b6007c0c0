"""Durable storage of the map store: an append-only delta log plus periodic compacted snapshots.

Layout of a data directory::

    snapshot.bin   one record: the wire-encoded Snapshot (grid + version vector), replaced atomically
    deltas.log     records appended since that snapshot: wire-encoded Deltas

A record is ``length (u32, big endian) | crc32 (u32) | payload``.  A delta counts as acknowledged
once the log is flushed and fsynced; a writer thread batches fsyncs (every ``interval`` seconds) to
keep up with thousands of small deltas a second.  On restart the snapshot is loaded and the log
replayed; a torn last record (a crash in mid-write) is dropped and cut off.
"""

from __future__ import annotations

import os
import struct
import sys
import threading
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.lattice import Delta, Snapshot

LOG_NAME = "deltas.log"
SNAPSHOT_NAME = "snapshot.bin"
HEADER = struct.Struct(">II")
MAX_RECORD = 64 * 1024 * 1024


def record(payload: bytes) -> bytes:
    return HEADER.pack(len(payload), zlib.crc32(payload)) + payload


def read_records(data: bytes) -> tuple[list[bytes], int]:
    """The intact records at the start of ``data`` and the offset where they end."""
    out: list[bytes] = []
    pos = 0
    n = len(data)
    while pos + HEADER.size <= n:
        length, crc = HEADER.unpack_from(data, pos)
        end = pos + HEADER.size + length
        if length > MAX_RECORD or end > n:
            break
        payload = data[pos + HEADER.size:end]
        if zlib.crc32(payload) != crc:
            break
        out.append(payload)
        pos = end
    return out, pos


def _fsync_dir(path: str) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@dataclass
class Recovered:
    snapshot: Snapshot | None
    deltas: list[Delta]
    torn_bytes: int  # bytes cut off the end of the log (a torn last record)
    bad_records: int  # intact records that did not decode (skipped)


class PersistError(Exception):
    """The data directory cannot be used (wrong grid size, unreadable snapshot)."""


def recover(data_dir: str, rows: int, cols: int) -> Recovered:
    """Read the snapshot and the log of ``data_dir`` (creating it); cut a torn tail off the log."""
    os.makedirs(data_dir, exist_ok=True)
    snap = None
    spath = os.path.join(data_dir, SNAPSHOT_NAME)
    if os.path.exists(spath):
        with open(spath, "rb") as f:
            recs, _ = read_records(f.read())
        if not recs:
            raise PersistError(f"{spath}: no intact snapshot record")
        try:
            snap = wire.decode(recs[0], Snapshot, max_bytes=MAX_RECORD)
        except wire.WireError as e:
            raise PersistError(f"{spath}: {e.reason}") from None
        if (snap.rows, snap.cols) != (rows, cols):
            raise PersistError(f"{spath}: holds a {snap.rows} x {snap.cols} grid, not {rows} x {cols}")
    lpath = os.path.join(data_dir, LOG_NAME)
    deltas: list[Delta] = []
    torn = bad = 0
    if os.path.exists(lpath):
        with open(lpath, "rb") as f:
            data = f.read()
        recs, end = read_records(data)
        torn = len(data) - end
        if torn:
            with open(lpath, "r+b") as f:
                f.truncate(end)
                f.flush()
                os.fsync(f.fileno())
        for payload in recs:
            try:
                deltas.append(wire.decode(payload, Delta, rows=rows, cols=cols))
            except wire.WireError:
                bad += 1
    return Recovered(snap, deltas, torn, bad)


class DeltaLog:
    """The append-only log with a writer thread that batches fsyncs and compacts.

    ``submit(delta, payload)`` queues a delta; the writer thread appends the queued records, flushes
    and fsyncs, then calls ``on_durable(deltas)`` (the deltas are acknowledged from then on).  Every
    ``compact_interval`` seconds (or once the log exceeds ``compact_bytes``) it calls
    ``compact_source()`` for ``(snapshot, deltas to keep)``, writes the snapshot atomically, and
    starts a new log holding only the kept deltas (those ahead of a gap, which the snapshot's version
    vector does not cover).
    """

    def __init__(
        self,
        data_dir: str,
        on_durable: Callable[[list[Delta]], None],
        compact_source: Callable[[], tuple[Snapshot, list[Delta]]],
        *,
        interval: float = 0.02,
        compact_interval: float = 30.0,
        compact_bytes: int = 64 * 1024 * 1024,
        logged: int = 0,
    ) -> None:
        self.dir = data_dir
        self.path = os.path.join(data_dir, LOG_NAME)
        self.on_durable = on_durable
        self.compact_source = compact_source
        self.interval = interval
        self.compact_interval = compact_interval
        self.compact_bytes = compact_bytes
        self.fsyncs = 0
        self.compactions = 0
        self.errors = 0
        self._file = open(self.path, "ab")  # noqa: SIM115 - owned by the writer thread until close
        self._size = self._file.tell()
        self._since_compact = logged  # records already in the log (replayed at start)
        self._last_compact = time.monotonic()
        self._pending: list[tuple[Delta, bytes]] = []
        self._submitted = 0
        self._durable = 0
        self._cond = threading.Condition()
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="misc-mapstore-log", daemon=True)
        self._thread.start()

    def submit(self, delta: Delta, payload: bytes) -> None:
        with self._cond:
            if self._stop:
                raise RuntimeError("delta log is closed")
            self._pending.append((delta, payload))
            self._submitted += 1
            if len(self._pending) == 1:
                self._cond.notify_all()

    def wait_durable(self, timeout: float) -> bool:
        """Wait until everything submitted so far is fsynced."""
        deadline = time.monotonic() + timeout
        with self._cond:
            target = self._submitted
            while self._durable < target:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._pending and not self._stop:
                    if not self._cond.wait(timeout=self._compact_wait()):
                        break
                batch, self._pending = self._pending, []
                stop = self._stop
            if batch:
                self._write(batch)
            if self._compaction_due() or (stop and self._since_compact):
                self._compact()
            if stop and not batch:
                with self._cond:
                    if not self._pending:
                        return
            elif batch and self.interval > 0:
                time.sleep(self.interval)  # batch the next fsync

    def _compact_wait(self) -> float:
        return max(0.05, self.compact_interval - (time.monotonic() - self._last_compact))

    def _compaction_due(self) -> bool:
        if not self._since_compact:
            return False
        return self._size >= self.compact_bytes or time.monotonic() - self._last_compact >= self.compact_interval

    def _write(self, batch: list[tuple[Delta, bytes]]) -> None:
        data = b"".join(record(p) for _, p in batch)
        try:
            self._file.write(data)
            self._file.flush()
            os.fsync(self._file.fileno())
        except OSError as e:
            self.errors += 1
            print(f"misc-mapstore: cannot write the delta log {self.path}: {e}", file=sys.stderr, flush=True)
            with self._cond:  # not durable; drop them (their writers push them again on re-sync)
                self._durable += len(batch)
                self._cond.notify_all()
            return
        self.fsyncs += 1
        self._size += len(data)
        self._since_compact += len(batch)
        self.on_durable([d for d, _ in batch])
        with self._cond:
            self._durable += len(batch)
            self._cond.notify_all()

    def _compact(self) -> None:
        snap, keep = self.compact_source()
        spath = os.path.join(self.dir, SNAPSHOT_NAME)
        tmp = spath + ".tmp"
        try:
            with open(tmp, "wb") as f:
                f.write(record(wire.encode(snap)))
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, spath)
            _fsync_dir(self.dir)
            # the snapshot now holds every logged delta; start the log again with the kept ones
            self._file.close()
            data = b"".join(record(wire.encode(d)) for d in keep)
            ltmp = self.path + ".tmp"
            with open(ltmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(ltmp, self.path)
            _fsync_dir(self.dir)
        except OSError as e:
            self.errors += 1
            print(f"misc-mapstore: compaction failed in {self.dir}: {e}", file=sys.stderr, flush=True)
        finally:
            if self._file.closed:
                self._file = open(self.path, "ab")  # noqa: SIM115
        self._size = self._file.tell()
        self._since_compact = 0
        self._last_compact = time.monotonic()
        self.compactions += 1

    def close(self, timeout: float = 10.0) -> None:
        """Write what is queued, compact, and stop the writer thread."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        self._thread.join(timeout)
        if not self._thread.is_alive():
            self._file.close()
