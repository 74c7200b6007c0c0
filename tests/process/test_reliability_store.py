"""Issue 11, the store's data directory: per-record checksums that tell a damaged record from a torn
tail (item 2) and one store per directory (item 3).  Real misc-mapstore processes over real Zenoh on
127.0.0.1; every process stopped by pid."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import free_port, wait_until

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.keys import Keys
from misc_mapstore.protocol.lattice import Delta
from misc_mapstore.protocol.messages import SyncReply, SyncRequest
from misc_mapstore.store.persist import (
    FILE_HEADER_SIZE,
    HEADER,
    LOG_NAME,
    CorruptLog,
    record,
    record_v1,
    scan,
)
from misc_mapstore.store.service import MapStore
from misc_mapstore.zenoh_cfg import open_session

R, C = 12, 10
RUN = "rel"
KEYS = Keys(RUN)
BIN = Path(sys.executable).parent


def store_cmd(ep: str, data: Path, *extra: str) -> list[str]:
    return [str(BIN / "misc-mapstore"), "--run", RUN, "--rows", str(R), "--cols", str(C), "--listen", ep,
            "--data-dir", str(data), "--compact-interval", "3600", *extra]


def deltas(n: int) -> list[Delta]:
    """n deltas of writer w, each covering its own cell (so the grid tells which arrived)."""
    return [Delta("w", i, ((i // C, i % C, 3),)) for i in range(1, n + 1)]


def sync(session) -> SyncReply | None:
    for reply in session.get(KEYS.sync, payload=wire.encode(SyncRequest()), timeout=2.0):
        if reply.ok is not None:
            return wire.decode(reply.ok.payload.to_bytes(), SyncReply, rows=R, cols=C)
    return None


def ready(procs, name: str):
    return wait_until(lambda: "ready" in procs.log(name), 30, what=f"{name} ready")


def fill(procs, tmp_path: Path, n: int) -> tuple[Path, str]:
    """A store process acknowledges n deltas, then is SIGKILLed (no compaction): a log of n records."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    data = tmp_path / "data"
    p = procs.start("fill", store_cmd(ep, data))
    ready(procs, "fill")
    s = open_session("client", connect=[ep])
    try:
        payloads = [wire.encode(d) for d in deltas(n)]

        def acked():
            for pl in payloads:
                s.put(KEYS.delta("w"), pl)
            time.sleep(0.3)
            r = sync(s)
            return r is not None and r.versions.get("w", 0) >= n

        wait_until(acked, 30, interval=0.0, what="every delta acknowledged")
    finally:
        s.close()
    os.kill(p.pid, signal.SIGKILL)
    p.wait(5)
    return data, ep


def offsets(data: bytes) -> list[int]:
    """Start offsets of the format 2 records of a log."""
    out, pos = [], FILE_HEADER_SIZE
    while pos < len(data):
        out.append(pos)
        pos += HEADER.size + HEADER.unpack_from(data, pos)[1]
    return out


@pytest.mark.timeout(180)
def test_flipped_byte_in_the_middle_refuses_then_salvage_keeps_every_intact_record(procs, tmp_path):
    n = 60
    data, ep = fill(procs, tmp_path, n)
    log = data / LOG_NAME
    raw = log.read_bytes()
    offs = offsets(raw)
    assert len(offs) == n
    bad = 30  # the 30th record (delta seq 30): flip one byte of its payload
    flipped = bytearray(raw)
    flipped[offs[bad - 1] + HEADER.size + 2] ^= 0x40
    log.write_bytes(bytes(flipped))

    # restart: refused with the offset, status 2, nothing truncated
    r = subprocess.run(store_cmd(ep, data), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and f"corrupt record at offset {offs[bad - 1]}" in err[0] and "--salvage" in err[0], err
    assert log.read_bytes() == bytes(flipped), "the refused start changed the log"

    # --salvage: every intact record kept, the damaged one named as skipped
    p = procs.start("salvage", store_cmd(ep, data, "--salvage"))
    ready(procs, "salvage")
    out = procs.log("salvage")
    assert f"replayed {n - 1} deltas" in out and "skipped 1 damaged record" in out, out
    assert (data / "deltas.log.corrupt").read_bytes() == bytes(flipped)
    s = open_session("client", connect=[ep])
    try:
        rep = wait_until(lambda: sync(s), 20, what="a sync answer")
    finally:
        s.close()
    grid = rep.snapshot.array()
    for d in deltas(n):
        (r_, c_, _), = d.cells
        assert grid[r_, c_] == (0 if d.seq == bad else 3), d
    assert procs.stop(p) == 0
    # the salvaged directory starts again without --salvage
    p2 = procs.start("again", store_cmd(ep, data))
    ready(procs, "again")
    assert procs.stop(p2) == 0


@pytest.mark.timeout(120)
def test_torn_tail_is_cut_silently(procs, tmp_path):
    n = 20
    data, ep = fill(procs, tmp_path, n)
    log = data / LOG_NAME
    with open(log, "ab") as f:  # a crash in mid-write: half a record at the end
        f.write(record(wire.encode(Delta("w", n + 1, ((0, 0, 3),))))[:-5])
    p = procs.start("torn", store_cmd(ep, data))
    ready(procs, "torn")
    out = procs.log("torn")
    assert f"replayed {n} deltas" in out and "cut a torn record" in out, out
    assert procs.stop(p) == 0


def test_damage_in_the_last_complete_record_is_not_a_torn_tail(tmp_path):
    d = tmp_path / "d"
    st = MapStore(R, C, str(d), fsync_interval=0.001, compact_interval=3600)
    for x in deltas(5):
        st.receive("w", wire.encode(x))
    assert st.wait_durable(5)
    st.log._file.close()  # a crash: no compaction
    st.log = None
    st.lock.release()
    raw = bytearray((d / LOG_NAME).read_bytes())
    raw[-1] ^= 1
    (d / LOG_NAME).write_bytes(bytes(raw))
    with pytest.raises(CorruptLog, match="corrupt record at offset"):
        MapStore(R, C, str(d))
    assert (d / LOG_NAME).read_bytes() == bytes(raw)


def test_format_1_logs_are_still_read_and_rewritten(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    (d / LOG_NAME).write_bytes(b"".join(record_v1(wire.encode(x)) for x in deltas(7)))
    st = MapStore(R, C, str(d))
    assert st.stats.replayed == 7 and st.recovered.converted
    st.close()
    s = scan((d / LOG_NAME).read_bytes())
    assert s.version == 2


@pytest.mark.timeout(120)
def test_second_store_on_a_data_dir_exits_2_naming_the_holder(procs, tmp_path):
    data = tmp_path / "data"
    ep1, ep2 = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    first = procs.start("first", store_cmd(ep1, data))
    ready(procs, "first")
    before = sorted(os.listdir(data))
    r = subprocess.run(store_cmd(ep2, data), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and f"in use by another store (pid {first.pid}" in err[0], err
    assert sorted(os.listdir(data)) == before
    # a SIGKILLed holder leaves no stale lock
    os.kill(first.pid, signal.SIGKILL)
    first.wait(5)
    second = procs.start("second", store_cmd(ep2, data))
    ready(procs, "second")
    assert procs.stop(second) == 0


def _unit(name: str) -> dict[str, list[str]]:
    from conftest import ROOT

    out: dict[str, list[str]] = {}
    for line in (ROOT / "deploy" / "systemd" / name).read_text().splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            k, v = line.split("=", 1)
            out.setdefault(k.strip(), []).append(v.strip())
    return out


@pytest.mark.timeout(60)
def test_systemd_does_not_restart_a_store_that_exits_2(tmp_path):
    """Item 13: the unit restarts on failure but not on status 2, which is what a corrupt data
    directory makes misc-mapstore exit with."""
    unit = _unit("misc-mapstore.service")
    assert unit["Restart"] == ["on-failure"]
    prevented = {x for v in unit.get("RestartPreventExitStatus", []) for x in v.split()}
    assert "2" in prevented
    d = tmp_path / "d"
    st = MapStore(R, C, str(d), fsync_interval=0.001, compact_interval=3600)
    for x in deltas(5):
        st.receive("w", wire.encode(x))
    assert st.wait_durable(5)
    st.log._file.close()  # a crash
    st.log = None
    st.lock.release()
    raw = bytearray((d / LOG_NAME).read_bytes())
    raw[FILE_HEADER_SIZE + HEADER.size + 1] ^= 0x10  # the first record's payload
    (d / LOG_NAME).write_bytes(bytes(raw))
    r = subprocess.run(store_cmd(f"tcp/127.0.0.1:{free_port()}", d), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "corrupt record at offset 8" in r.stderr, r.stderr
    agent = _unit("misc-agent@.service")
    assert {"2", "4"} <= {x for v in agent.get("RestartPreventExitStatus", []) for x in v.split()}


@pytest.mark.timeout(120)
def test_second_store_on_a_run_refuses_naming_the_first(procs, tmp_path):
    """Item 8 (store): a store joining a Zenoh network where its run already has a store exits 2."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    procs.start("first", [str(BIN / "misc-mapstore"), "--run", RUN, "--rows", str(R), "--cols", str(C),
                          "--listen", ep])
    ready(procs, "first")
    r = subprocess.run([str(BIN / "misc-mapstore"), "--run", RUN, "--rows", str(R), "--cols", str(C),
                        "--connect", ep, "--listen", f"tcp/127.0.0.1:{free_port()}", "--clash-wait", "2"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and f"run {RUN} already has a store" in err[0] and KEYS.store_token in err[0], err
    # another run on the same network is fine
    other = procs.start("other", [str(BIN / "misc-mapstore"), "--run", "rel2", "--rows", str(R), "--cols", str(C),
                                  "--connect", ep, "--listen", f"tcp/127.0.0.1:{free_port()}"])
    ready(procs, "other")
    assert procs.stop(other) == 0


def test_a_data_dir_of_another_run_is_refused_naming_its_run(procs, tmp_path):
    # before: a store on run 'other' loaded run RUN's map without a word (the world then refused it,
    # its line suggesting a new run id, the one the user had just given)
    data = tmp_path / "data"
    ep = f"tcp/127.0.0.1:{free_port()}"
    first = procs.start("first", store_cmd(ep, data))
    ready(procs, "first")
    assert procs.stop(first) == 0
    before = {n: (data / n).read_bytes() for n in os.listdir(data) if n != "lock"}
    cmd = store_cmd(ep, data)
    cmd[cmd.index("--run") + 1] = "other"
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and f"holds the map of run '{RUN}', not of run 'other'" in err[0], err
    assert {n: (data / n).read_bytes() for n in os.listdir(data) if n != "lock"} == before
    again = procs.start("again", store_cmd(ep, data))  # its own run: goes on
    ready(procs, "again")
    assert procs.stop(again) == 0
