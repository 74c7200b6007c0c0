"""The store's core without Zenoh: validation, merge, sync answers, the delta log and compaction."""

from __future__ import annotations

import os

import msgpack
import pytest

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.lattice import Delta, Replica
from misc_mapstore.protocol.messages import Announce, SyncRequest, Tick, TickRobot
from misc_mapstore.store.persist import (
    FILE_HEADER_SIZE,
    LOG_NAME,
    SNAPSHOT_NAME,
    PersistError,
    read_records,
    record,
)
from misc_mapstore.store.service import MapStore

R, C = 8, 10


def enc(d: Delta) -> bytes:
    return wire.encode(d)


def test_receive_validates_and_answers():
    st = MapStore(R, C)
    assert st.receive("1", enc(Delta("1", 1, ((0, 0, 3),)))) is not None
    assert st.receive("1", enc(Delta("1", 3, ((0, 2, 1),)))) is not None  # ahead of a gap
    assert st.receive("2", enc(Delta("2", 1, ((1, 1, 2),)))) is not None
    assert st.receive("1", enc(Delta("1", 1, ((0, 0, 3),)))) is None  # duplicate
    bad = [
        ("1", b"\x00garbage"),
        ("1", msgpack.packb({"schema": "misc-snapshot", "v": 1})),
        ("1", enc(Delta("1", 2, ((R, 0, 1),)))),
        ("1", enc(Delta("2", 2, ((0, 0, 1),)))),  # writer claims another robot's key
        (None, enc(Delta("1", 2, ((0, 0, 1),)))),
        ("1", enc(Delta("1", 2, ((0, 0, 1),) * 100))[:-1]),
    ]
    before = st.snapshot()
    for robot, blob in bad:
        with pytest.raises(wire.WireError):
            st.receive(robot, blob)
    small = MapStore(R, C, max_bytes=64)
    with pytest.raises(wire.WireError, match="exceeds"):
        small.receive("1", enc(Delta("1", 1, ((0, 0, 1),) * 100)))
    assert st.snapshot() == before
    assert st.stats.rejected == len(bad) and st.stats.duplicates == 1 and st.stats.applied == 3
    assert st.stats.received == len(bad) + 4

    full = st.answer(SyncRequest())
    assert full.snapshot is not None and full.versions == {"1": 1, "2": 1}
    assert full.snapshot.array()[0, 0] == 3 and full.snapshot.array()[0, 2] == 1
    assert [(d.writer, d.seq) for d in full.deltas] == [("1", 3)]  # the delta ahead of the gap
    part = st.answer(SyncRequest(versions={"1": 1}, want_snapshot=False))
    assert part.snapshot is None and [(d.writer, d.seq) for d in part.deltas] == [("1", 3), ("2", 1)]
    assert st.answer(SyncRequest(versions={"1": 3, "2": 1}, want_snapshot=False)).deltas == ()
    # answer bytes round trip; an empty query payload means "snapshot"
    assert wire.decode(st.answer_bytes(b""), type(full)).snapshot == full.snapshot
    with pytest.raises(wire.WireError):
        st.answer_bytes(b"\x01\x02")
    assert st.stats.bad_queries == 1


def tick(t: int, relayed: dict[str, tuple], *, announce: bool = True) -> bytes:
    """A ``misc-tick/1`` relaying ``relayed`` (robot -> ((seq, cells), ...)): its ``delta_seq`` the last one."""
    robots = {}
    for rid, deltas in relayed.items():
        ann = Announce(rid, (0, 0), (0, 1), None, 1, "boundary", False, None) if announce else None
        robots[rid] = TickRobot(max((q for q, _ in deltas), default=0), ann, deltas)
    return wire.encode(Tick(t, t * 0.5, robots, tuple(robots), (), False))


def test_receive_tick_takes_the_deltas_it_relays(tmp_path):
    """The world relays every robot's deltas in its Tick: the store takes them from there (one message a
    tick instead of one action per robot), as one from the delta key: in any order, twice (a Tick sent
    again for a late robot), beside the same delta's own put, and durably; a bad Tick is taken in no part."""
    st = MapStore(R, C)
    assert [(d.writer, d.seq) for d in st.receive_tick(tick(5, {"1": ((2, ((0, 1, 3),)),)}))] == [("1", 2)]  # a gap
    assert st.answer(SyncRequest()).versions == {}
    both = tick(6, {"1": ((1, ((0, 0, 3), (1, 0, 1))),), "3": ()}, announce=False)
    assert [(d.writer, d.seq) for d in st.receive_tick(both)] == [("1", 1)]
    assert st.receive_tick(both) == []  # sent again
    assert st.receive("2", enc(Delta("2", 1, ((2, 2, 2),)))) is not None
    assert st.receive_tick(tick(7, {"2": ((1, ((2, 2, 2),)),)})) == []  # the same delta, relayed
    bad = [
        tick(8, {"1": ((3, ((R, 0, 1),)),)}),  # outside the grid
        tick(8, {"1": ((3, ((0, 0, 1),)),), "2": ((2, ((0, 0, 9),)),)}),  # one good entry, one bad state
        enc(Delta("1", 3, ((0, 0, 1),))),  # not a Tick
    ]
    for blob in bad:
        with pytest.raises(wire.WireError):
            st.receive_tick(blob)
    assert st.stats.rejected == len(bad) and st.stats.duplicates == 2 and st.stats.applied == 3
    full = st.answer(SyncRequest())
    assert full.versions == {"1": 2, "2": 1}  # nothing of the bad Ticks
    a = full.snapshot.array()
    assert (a[0, 0], a[0, 1], a[1, 0], a[2, 2]) == (3, 3, 1, 2)
    logged = MapStore(R, C, str(tmp_path))  # with a data directory: logged, and a restart replays it
    try:
        assert logged.receive_tick(tick(5, {"1": ((1, ((4, 4, 3),)),)})) != []
        assert logged.wait_durable(5.0)
    finally:
        logged.close()
    again = MapStore(R, C, str(tmp_path))
    try:
        assert again.answer(SyncRequest()).versions == {"1": 1} and again.snapshot().array()[4, 4] == 3
    finally:
        again.close()


def test_log_replay_torn_tail_and_compaction(tmp_path):
    d = str(tmp_path / "data")
    st = MapStore(R, C, d, fsync_interval=0.001, compact_interval=3600)
    ref = Replica(R, C)
    for i in range(1, 41):
        delta = Delta("a", i, ((i % R, i % C, 1 + i % 3),))
        ref.apply(delta)
        st.receive("a", enc(delta))
    assert st.wait_durable(5)
    assert st.snapshot() == ref.snapshot()
    # a crash: the process dies with the log as is, and a half-written record at its end
    with open(os.path.join(d, LOG_NAME), "ab") as f:
        f.write(record(enc(Delta("a", 41, ((0, 0, 3),))))[:-3])
    st.lock.release()  # the crashed process's lock goes with it
    st2 = MapStore(R, C, d)
    assert st2.stats.replayed == 40 and st2.recovered.torn_bytes > 0
    assert st2.snapshot() == ref.snapshot()
    with open(os.path.join(d, LOG_NAME), "rb") as f:
        recs, end = read_records(f.read())
    assert len(recs) == 40  # the torn tail was cut off
    st2.receive("a", enc(Delta("a", 41, ((0, 0, 3),))))
    ref.apply(Delta("a", 41, ((0, 0, 3),)))
    st2.receive("b", enc(Delta("b", 2, ((5, 5, 2),))))  # ahead of a gap: kept in the compacted log
    ref.apply(Delta("b", 2, ((5, 5, 2),)))
    st2.close()  # clean exit compacts
    assert os.path.exists(os.path.join(d, SNAPSHOT_NAME))
    st3 = MapStore(R, C, d)
    assert st3.stats.replayed == 1  # only b:2, which the snapshot's version vector does not cover
    assert st3.snapshot() == ref.snapshot()
    assert st3.answer(SyncRequest(versions={}, want_snapshot=False)).snapshot is not None  # history gone
    st3.close()
    with pytest.raises(PersistError, match="not 9 x 9"):
        MapStore(9, 9, d)


def test_periodic_compaction(tmp_path):
    import time

    d = str(tmp_path / "data")
    st = MapStore(R, C, d, fsync_interval=0.001, compact_interval=0.1)
    for i in range(1, 21):
        st.receive("a", enc(Delta("a", i, ((1, 1, 1),))))
    assert st.wait_durable(5)
    deadline = time.monotonic() + 5
    while st.log.compactions == 0 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert st.log.compactions >= 1
    assert os.path.getsize(os.path.join(d, LOG_NAME)) == FILE_HEADER_SIZE  # the header only
    snap = st.snapshot()
    # simulate a crash after compaction: a new store over the same directory sees everything
    st.lock.release()
    st2 = MapStore(R, C, d)
    assert st2.stats.replayed == 0 and st2.snapshot() == snap
    st2.close()
    st.close()


FULL_DISK = """
import resource, signal, sys
from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.lattice import Delta
from misc_mapstore.store.service import MapStore
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG, as on a full disk
st = MapStore(20, 20, sys.argv[1], fsync_interval=0, compact_interval=3600)
resource.setrlimit(resource.RLIMIT_FSIZE, (200, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
for i in range(1, 31):
    st.receive("a", wire.encode(Delta("a", i, tuple((i % 20, c, 1) for c in range(20)))))
    st.wait_durable(5)
st.close()
print("closed", st.stats.received)
"""


def test_a_full_disk_is_said_in_a_few_lines_and_close_does_not_raise(tmp_path):
    # a full data directory (here: RLIMIT_FSIZE, which fails writes as ENOSPC does): the store goes on
    # without acknowledging, says so once (then at most every 5 s), and exits cleanly.  Before: one
    # line per failed batch (164 in a 10 s paper run) and an OSError traceback out of close() at exit
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-c", FULL_DISK, str(tmp_path / "data")], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.strip() == "closed 30", p.stdout + p.stderr
    assert "Traceback" not in p.stderr, p.stderr
    lines = p.stderr.strip().splitlines()
    assert 1 <= len(lines) <= 4, p.stderr
    assert all("cannot write the delta log" in line or "compaction failed" in line for line in lines), p.stderr


def test_data_dir_that_is_a_file_and_a_map_of_another_size_than_rows_cols_exit_2_in_one_line(tmp_path, capsys):
    from misc_world.launch.mapstore import main

    f = tmp_path / "f"
    f.write_text("x")
    # before: "[Errno 17] File exists: '.../f'" and "[Errno 20] Not a directory: '.../f/d'"
    assert main(["--rows", "3", "--cols", "3", "--data-dir", str(f)]) == 2
    assert capsys.readouterr().err == f"misc-mapstore: --data-dir {f} is a file, not a directory\n"
    assert main(["--rows", "3", "--cols", "3", "--data-dir", str(f / "d")]) == 2
    assert capsys.readouterr().err == f"misc-mapstore: --data-dir {f / 'd'}: Not a directory\n"
    # before: --rows/--cols won without a word (a 3 x 3 store; the world of --map paper then refused it)
    assert main(["--map", "paper", "--rows", "3", "--cols", "3", "--data-dir", str(tmp_path / "d")]) == 2
    assert capsys.readouterr().err == ("misc-mapstore: --map paper is a 35 x 45 grid, not --rows 3 --cols 3: "
                                       "give --map alone (or the same size)\n")
    assert not (tmp_path / "d").exists()


def test_cli_errors_exit_2(tmp_path, capsys):
    from misc_mapstore.store.service import main

    assert main(["--rows", "0", "--cols", "3"]) == 2
    assert main([]) == 2
    assert main(["--rows", "3"]) == 2
    assert main(["--run", "bad/run", "--rows", "3", "--cols", "3"]) == 2
    assert main(["--map", str(tmp_path / "nope.txt")]) == 2
    d = str(tmp_path / "d")
    MapStore(4, 4, d).close()
    MapStore(4, 4, d).close()  # an empty store compacts nothing; make a snapshot exist:
    st = MapStore(4, 4, d)
    st.receive("a", enc(Delta("a", 1, ((0, 0, 1),))))
    st.close()
    assert main(["--rows", "5", "--cols", "5", "--data-dir", d]) == 2
    err = capsys.readouterr().err
    assert "--rows" in err and "bad run id" in err and "not 5 x 5" in err


def test_lost_history_names_the_deltas_missing_below_the_first_a_store_took(tmp_path, capsys):
    # a store started mid-run with an empty map: robot 1's deltas 1-4 went to an earlier store
    from misc_mapstore.store.service import LOST_HISTORY_S, LostHistoryCheck

    st = MapStore(R, C)
    check = LostHistoryCheck("demo", st, now=0.0)
    assert st.receive("1", enc(Delta("1", 5, ((0, 0, 3),)))) is not None
    assert st.receive("1", enc(Delta("1", 6, ((0, 1, 3),)))) is not None
    assert st.receive("2", enc(Delta("2", 1, ((1, 1, 3),)))) is not None  # robot 2 from its start: nothing lost
    assert st.lost_history() == {"1": (1, 4)}
    assert check.poll(now=LOST_HISTORY_S[0] - 0.1) is None  # the robots' re-sync may still bring them
    line = check.poll(now=LOST_HISTORY_S[0])
    assert line is not None and "robot 1's deltas 1-4 are lost to it" in line and "robot 2" not in line, line
    assert capsys.readouterr().err == line + "\n"
    assert check.poll(now=LOST_HISTORY_S[0] + 5) is None  # said once
    # the missing ones arrive after all (a slow re-sync): nothing lost any more
    for s in (1, 2, 3, 4):
        st.receive("1", enc(Delta("1", s, ((2, s, 3),))))
    assert st.lost_history() == {}
    # a store replaying its data dir starts where it stopped: nothing lost
    d = tmp_path / "data"
    a = MapStore(R, C, str(d))
    for s in (1, 2, 3):
        a.receive("1", enc(Delta("1", s, ((3, s, 3),))))
    assert a.wait_durable()
    a.close()
    b = MapStore(R, C, str(d))
    assert b.receive("1", enc(Delta("1", 4, ((4, 4, 3),)))) is not None
    assert b.wait_durable()
    assert b.lost_history() == {}
    b.close()


def test_lost_history_of_one_delta_is_said_in_the_singular(capsys):
    # QA round 8: a store restarted without --data-dir said "robot 1's delta 1 are lost to it"
    from misc_mapstore.store.service import LOST_HISTORY_S, LostHistoryCheck

    st = MapStore(R, C)
    check = LostHistoryCheck("demo", st, now=0.0)
    assert st.receive("1", enc(Delta("1", 2, ((0, 0, 3),)))) is not None
    line = check.poll(now=LOST_HISTORY_S[0])
    assert line is not None and "robot 1's delta 1 is lost to it" in line, line
