"""Durable storage of the map store: an append-only delta log plus periodic compacted snapshots.

Layout of a data directory::

    lock           an OS lock (fcntl.flock) held while a store runs on the directory; holds its pid
    snapshot.bin   the wire-encoded Snapshot (grid + version vector), replaced atomically
    deltas.log     records appended since that snapshot: wire-encoded Deltas
    run            the run id whose map this is (one line; a store on another run refuses the directory)

Format 2 (written since the log got per-record resynchronisation): both files start with an 8-byte
header, ``b"MISClog"`` or ``b"MISCsnp"`` followed by the format version byte (2).  A record is
``magic b"\\xd3MR\\x02" | length (u32, big endian) | crc32 of length and payload (u32) | payload``.
The magic lets a reader find the next record after a damaged one.  Format 1 files (no header; records
``length | crc32(payload) | payload``) are still read; a format 1 log is rewritten in format 2 at start
(the store says so).

A delta counts as acknowledged once the log is flushed and fsynced; a writer thread batches fsyncs
(every ``interval`` seconds) to keep up with thousands of small deltas a second.  On restart the
snapshot is loaded and the log replayed:

- a torn tail (an incomplete last record: a crash in mid-write) is cut off, as a crash leaves it;
- a damaged record anywhere else (a checksum that does not match, a bad magic, a length that runs
  over intact records) is corruption: ``recover`` raises ``CorruptLog`` naming its offset and changes
  nothing, unless ``salvage=True``, which keeps every intact record, says how many damaged ones it
  skipped, keeps the original file as ``deltas.log.corrupt`` and rewrites the log without them.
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
LOCK_NAME = "lock"
RUN_NAME = "run"
FORMAT = 2
LOG_HEADER = b"MISClog" + bytes([FORMAT])
SNAP_HEADER = b"MISCsnp" + bytes([FORMAT])
FILE_HEADER_SIZE = 8
REC_MAGIC = b"\xd3MR\x02"
HEADER = struct.Struct(">4sII")  # magic, length, crc32(length bytes + payload)
HEADER_V1 = struct.Struct(">II")  # format 1: length, crc32(payload)
MAX_RECORD = 64 * 1024 * 1024
ERROR_EVERY_S = 5.0  # a log that keeps failing (a full disk) says so at most this often


def record(payload: bytes) -> bytes:
    """One format 2 record."""
    n = struct.pack(">I", len(payload))
    return HEADER.pack(REC_MAGIC, len(payload), zlib.crc32(payload, zlib.crc32(n))) + payload


def record_v1(payload: bytes) -> bytes:
    """One format 1 record (what older stores wrote; kept to test that they are still read)."""
    return HEADER_V1.pack(len(payload), zlib.crc32(payload)) + payload


@dataclass
class Scan:
    """What a log file holds: its intact records and where it is damaged."""

    version: int  # 1 (no file header) or 2
    records: list[bytes]
    end: int  # offset just past the last intact record (where appending goes on)
    torn: int  # bytes of an incomplete last record (a torn tail)
    corrupt: list[tuple[int, int]]  # damaged regions (start offset, end offset), in file order
    after_corrupt: int  # intact records that follow the first damaged region

    @property
    def skipped(self) -> int:
        """Damaged records: each region counts at least one, more when it holds more record magics."""
        return len(self.corrupt)


def _parse_v2(data: bytes, pos: int) -> tuple[str, int]:
    """('ok', end) for an intact record at ``pos``; ('torn', n) when the data ends inside a record
    whose start is sound; ('bad', pos) otherwise."""
    n = len(data)
    rest = data[pos:pos + HEADER.size]
    if len(rest) < HEADER.size:
        return ("torn", n) if REC_MAGIC.startswith(rest[:4]) else ("bad", pos)
    magic, length, crc = HEADER.unpack(rest)
    if magic != REC_MAGIC or length > MAX_RECORD:
        return "bad", pos
    end = pos + HEADER.size + length
    if end > n:
        return "torn", n
    if zlib.crc32(data[pos + HEADER.size:end], zlib.crc32(data[pos + 4:pos + 8])) != crc:
        return "bad", pos
    return "ok", end


def _parse_v1(data: bytes, pos: int) -> tuple[str, int]:
    n = len(data)
    if n - pos < HEADER_V1.size:
        return "torn", n
    length, crc = HEADER_V1.unpack_from(data, pos)
    if length > MAX_RECORD:
        return "bad", pos
    end = pos + HEADER_V1.size + length
    if end > n:
        return "torn", n
    if zlib.crc32(data[pos + HEADER_V1.size:end]) != crc:
        return "bad", pos
    return "ok", end


def _next_intact(data: bytes, pos: int, version: int) -> int | None:
    """The offset of the first intact record after ``pos``, if any."""
    if version >= 2:
        i = data.find(REC_MAGIC, pos + 1)
        while i != -1:
            if _parse_v2(data, i)[0] == "ok":
                return i
            i = data.find(REC_MAGIC, i + 1)
        return None
    for i in range(pos + 1, len(data) - HEADER_V1.size + 1):  # format 1 has no magic: every offset
        length = int.from_bytes(data[i:i + 4], "big")
        if i + HEADER_V1.size + length <= len(data) and _parse_v1(data, i)[0] == "ok":
            return i
    return None


def scan(data: bytes, header: bytes = LOG_HEADER) -> Scan:
    """Read every intact record of a log (or snapshot) file's bytes, telling a torn tail from damage."""
    if data[:FILE_HEADER_SIZE] == header:
        version, pos, parse = FORMAT, FILE_HEADER_SIZE, _parse_v2
    elif data[:7] == header[:7]:
        raise PersistError(f"format {data[7]} is newer than this store's ({FORMAT})")
    elif len(data) < FILE_HEADER_SIZE and header.startswith(data):
        return Scan(FORMAT, [], 0, len(data), [], 0)  # a torn file header: a crash right at creation
    else:
        version, pos, parse = 1, 0, _parse_v1
    out: list[bytes] = []
    corrupt: list[tuple[int, int]] = []
    after = 0
    torn = 0
    hsize = HEADER.size if version >= 2 else HEADER_V1.size
    n = len(data)
    while pos < n:
        what, end = parse(data, pos)
        if what == "ok":
            out.append(data[pos + hsize:end])
            if corrupt:
                after += 1
            pos = end
            continue
        nxt = _next_intact(data, pos, version)
        if nxt is None and what == "torn":
            torn = n - pos
            break
        corrupt.append((pos, n if nxt is None else nxt))
        if nxt is None:
            break
        pos = nxt
    end = n - torn if not corrupt else n
    return Scan(version, out, end, torn, corrupt, after)


def read_records(data: bytes, header: bytes = LOG_HEADER) -> tuple[list[bytes], int]:
    """The intact records of a file's bytes and the offset where appending would go on."""
    s = scan(data, header)
    return s.records, s.end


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


def _write_atomic(path: str, data: bytes) -> None:
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(os.path.dirname(path) or ".")


@dataclass
class Recovered:
    snapshot: Snapshot | None
    deltas: list[Delta]
    torn_bytes: int  # bytes cut off the end of the log (a torn last record)
    bad_records: int  # intact records that did not decode (skipped)
    skipped: int = 0  # damaged records skipped by a salvage
    skipped_bytes: int = 0
    converted: bool = False  # a format 1 log was rewritten in format 2


class PersistError(Exception):
    """The data directory cannot be used (wrong grid size, unreadable snapshot, damaged log)."""


class CorruptLog(PersistError):
    """A damaged record in the middle of the log: nothing was changed."""


class DirLocked(PersistError):
    """Another store holds the data directory's lock."""


class DirLock:
    """An exclusive ``fcntl.flock`` on ``DIR/lock``, held until ``release`` (or the process ends:
    the kernel drops it, so a SIGKILLed store leaves no stale lock).  The file holds the holder's pid."""

    def __init__(self, data_dir: str) -> None:
        import fcntl

        os.makedirs(data_dir, exist_ok=True)
        self.path = os.path.join(data_dir, LOCK_NAME)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
            finally:
                os.close(fd)
            raise DirLocked(
                f"data dir {data_dir} is in use by another store (pid {holder}, lock {self.path})"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self.fd: int | None = fd

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing the descriptor releases the flock
            self.fd = None


def recover(data_dir: str, rows: int, cols: int, *, salvage: bool = False) -> Recovered:
    """Read the snapshot and the log of ``data_dir`` (creating it); cut a torn tail off the log.

    A damaged record before the end raises ``CorruptLog`` (nothing changed) unless ``salvage``."""
    os.makedirs(data_dir, exist_ok=True)
    snap = None
    spath = os.path.join(data_dir, SNAPSHOT_NAME)
    if os.path.exists(spath):
        with open(spath, "rb") as f:
            try:
                s = scan(f.read(), SNAP_HEADER)
            except PersistError as e:
                raise PersistError(f"{spath}: {e}") from None
        if not s.records or s.corrupt:
            raise PersistError(f"{spath}: no intact snapshot record")
        try:
            snap = wire.decode(s.records[0], Snapshot, max_bytes=MAX_RECORD)
        except wire.WireError as e:
            raise PersistError(f"{spath}: {e.reason}") from None
        if (snap.rows, snap.cols) != (rows, cols):
            raise PersistError(f"{spath}: holds a {snap.rows} x {snap.cols} grid, not {rows} x {cols}")
    lpath = os.path.join(data_dir, LOG_NAME)
    deltas: list[Delta] = []
    torn = bad = skipped = skipped_bytes = 0
    converted = False
    if os.path.exists(lpath):
        with open(lpath, "rb") as f:
            data = f.read()
        try:
            s = scan(data)
        except PersistError as e:
            raise PersistError(f"{lpath}: {e}") from None
        if s.corrupt and not salvage:
            first = s.corrupt[0][0]
            raise CorruptLog(
                f"{lpath}: corrupt record at offset {first} ({len(s.corrupt)} damaged region(s), "
                f"{s.after_corrupt} intact records after the first); nothing was changed; "
                f"--salvage keeps every intact record and drops the damaged ones"
            )
        torn = s.torn
        skipped = s.skipped
        skipped_bytes = sum(b - a for a, b in s.corrupt)
        if s.corrupt or s.version != FORMAT:
            if s.corrupt:
                keep = lpath + ".corrupt"
                with open(keep, "wb") as f:  # the damaged original, for whoever looks into it
                    f.write(data)
                    f.flush()
                    os.fsync(f.fileno())
            _write_atomic(lpath, LOG_HEADER + b"".join(record(p) for p in s.records))
            converted = s.version != FORMAT
        elif torn:
            with open(lpath, "r+b") as f:
                f.truncate(s.end)
                f.flush()
                os.fsync(f.fileno())
        for payload in s.records:
            try:
                deltas.append(wire.decode(payload, Delta, rows=rows, cols=cols))
            except wire.WireError:
                bad += 1
    return Recovered(snap, deltas, torn, bad, skipped, skipped_bytes, converted)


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
        self._error_said = 0.0
        self._file = self._open_log()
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

    def _open_log(self):
        f = open(self.path, "ab")  # noqa: SIM115 - owned by the writer thread until close
        if f.tell() == 0:  # a new log: its format header first
            f.write(LOG_HEADER)
            f.flush()
            os.fsync(f.fileno())
        return f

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
            self._write_failed(e)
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

    def _write_failed(self, e: OSError, when: str = "") -> None:
        """Count a failed write of the log and say so: the first time, then at most once every
        ``ERROR_EVERY_S`` seconds with the count (a full disk fails every batch: a line each before)."""
        self.errors += 1
        now = time.monotonic()
        if self.errors > 1 and now - self._error_said < ERROR_EVERY_S and not when:
            return
        more = f" ({self.errors} failed writes so far)" if self.errors > 1 else ""
        print(f"misc-mapstore: cannot write the delta log {self.path}{when}: {e}{more}", file=sys.stderr, flush=True)
        self._error_said = now

    def _compact(self) -> None:
        snap, keep = self.compact_source()
        try:
            _write_atomic(os.path.join(self.dir, SNAPSHOT_NAME), SNAP_HEADER + record(wire.encode(snap)))
            # the snapshot now holds every logged delta; start the log again with the kept ones
            self._file.close()
            _write_atomic(self.path, LOG_HEADER + b"".join(record(wire.encode(d)) for d in keep))
        except OSError as e:
            self.errors += 1
            print(f"misc-mapstore: compaction failed in {self.dir}: {e}", file=sys.stderr, flush=True)
        finally:
            if self._file.closed:
                self._file = self._open_log()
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
            try:
                self._file.close()  # flushes what a full disk left in its buffer
            except OSError as e:  # an OSError traceback out of misc-mapstore's exit before
                self._write_failed(e, " at close")


class OtherRun(PersistError):
    """The data directory holds another run's map."""


def check_run(data_dir: str, run: str) -> None:
    """Raise ``OtherRun`` when ``data_dir`` holds the map of a run other than ``run`` (its ``run`` file,
    written by ``claim_run``); a directory without one (new, or of an older store) is anyone's."""
    try:
        with open(os.path.join(data_dir, RUN_NAME), encoding="utf-8", errors="replace") as f:
            held = f.read(200).strip()
    except (FileNotFoundError, NotADirectoryError):
        return
    if held and held != run:
        # before: loaded without a word; the world then refused the store's map, suggesting a new run id
        raise OtherRun(f"data dir {data_dir} holds the map of run {held!r}, not of run {run!r}: give --run {held} "
                       "to go on with that run, or an empty directory for a new one")


def claim_run(data_dir: str, run: str) -> None:
    """Record ``run`` as the run whose map ``data_dir`` holds (atomically, once)."""
    path = os.path.join(data_dir, RUN_NAME)
    if os.path.exists(path):
        return
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(run + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
