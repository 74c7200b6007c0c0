"""What a user outside the code sees of a run: the world's log, its status before the run, the key
space read with plain Zenoh calls (real processes over Zenoh on 127.0.0.1)."""

from __future__ import annotations

import time

from conftest import wait_until
from test_distributed import system  # noqa: F401 - the fixture

from misc_world.node.node import PROGRESS_LOG_S, known_coverage, progress_line


def test_known_coverage_and_progress_line():
    assert known_coverage(0, 0) is None  # nothing known before a robot joins: not 1.0
    assert known_coverage(3, 4) == 0.75
    assert progress_line(False, 0, 0, 0, [], []) == "progress: waiting for robots (live 0: -)"
    line = progress_line(True, 120, 50, 200, ["1", "3"], ["2"])
    assert line == "progress: tick 120, coverage 25.0% (50/200 cells), live 2: 1 3, failed 1: 2"


def test_world_status_before_the_run_and_a_progress_line_every_10s(system, procs):  # noqa: F811
    """Before any robot joins, status says coverage null (coverable 0), not 1.0; the world logs a
    progress line at least every PROGRESS_LOG_S seconds while it waits."""
    s = system("tee1", robots=2)
    s.start_store()
    s.connect()
    s.start_world()
    t0 = time.monotonic()
    st = s.ctl("status")
    assert st["started"] is False and st["coverable"] == 0 and st["coverage"] is None, st
    wait_until(lambda: procs.log("world").count("progress: waiting for robots") >= 1, 2 * PROGRESS_LOG_S + 10,
               interval=0.2, what="a progress line in the world's log")
    took = time.monotonic() - t0
    print(f"a progress line within {took:.1f} s (PROGRESS_LOG_S={PROGRESS_LOG_S:g})")


def test_ctl_watch_prints_every_message_of_a_run_as_json_lines(system, procs):  # noqa: F811
    """``misc-ctl watch`` (default misc/R/**) during a whole run: one JSON line per message, each with
    key, schema and fields; every tick of the run is there, and every kind of message the run sends."""
    import json
    import signal

    from conftest import module_cmd

    s = system("tee1", robots=2)
    s.start_store()
    s.connect()
    s.start_world()
    w = procs.start("watch", module_cmd("misc_world.launch.ctl", "--connect", s.ep, "--run", s.run, "watch"))
    wait_until(lambda: "misc-ctl: watching misc/" in procs.log("watch"), 30, what="watch to subscribe")
    for r in ("1", "2"):
        s.start_agent(r)
    rep = s.wait_report(120)
    assert rep["complete"]
    wait_until(lambda: '"misc-report/1"' in procs.log("watch"), 10, what="the report in watch's output")
    w.send_signal(signal.SIGINT)
    assert w.wait(timeout=20) == 0
    lines = [ln for ln in procs.log("watch").splitlines() if ln.startswith("{")]
    msgs = [json.loads(ln) for ln in lines]
    assert msgs and all(set(m) >= {"key", "schema", "fields", "encoding"} for m in msgs), msgs[:3]
    bad = [m for m in msgs if m["schema"] is None]
    assert not bad, bad[:3]
    schemas = {m["schema"] for m in msgs}
    assert {"misc-tick/1", "misc-obs/1", "misc-action/1", "misc-delta/1", "misc-progress/1",
            "misc-report/1"} <= schemas, schemas
    ticks = {m["fields"]["tick"] for m in msgs if m["schema"] == "misc-tick/1"}
    assert ticks == set(range(min(ticks), rep["ticks"] + 1)), (min(ticks), max(ticks), rep["ticks"])
    d = next(m for m in msgs if m["schema"] == "misc-delta/1")
    assert d["key"].endswith(f"/robot/{d['fields']['writer']}/delta") and d["fields"]["cells"]
    print(f"watch: {len(msgs)} lines, schemas {sorted(schemas)}, ticks {min(ticks)}..{max(ticks)}")


def test_jsonview_describes_every_kind_of_payload():
    from misc_mapstore.protocol import codec as wire
    from misc_mapstore.protocol import jsonview
    from misc_mapstore.protocol.lattice import Delta, Snapshot
    from misc_mapstore.protocol.messages import SyncReply

    snap = Snapshot(2, 3, bytes([0, 1, 2, 3, 3, 0]), {"1": 4})
    assert jsonview.grid_text(snap.cells, 2, 3) == ["012", "330"]
    assert jsonview.parse_grid_text(["012", "330"], 2, 3) == snap.cells
    for bad in (["01", "330"], ["014", "330"], ["01x", "330"]):
        try:
            jsonview.parse_grid_text(bad, 2, 3)
        except ValueError:
            continue
        raise AssertionError(bad)
    m = jsonview.map_json(snap)
    assert m["schema"] == "misc-map/1" and m["cells"] == ["012", "330"] and m["states"]["covered"] == 3
    d = jsonview.describe(wire.encode(Delta("1", 5, ((0, 1, 3),))))
    assert d == {"schema": "misc-delta/1", "fields": {"writer": "1", "seq": 5, "cells": [[0, 1, 3]]}}
    r = jsonview.describe(wire.encode(SyncReply(snap, (), {"1": 4})))
    assert r["schema"] == "misc-sync-reply/1" and r["fields"]["snapshot"]["cells"] == ["012", "330"]
    assert jsonview.describe(b'{"schema": "misc-report/1", "map": "x"}', "application/json") == {
        "schema": "misc-report/1", "fields": {"map": "x"}}
    bad = jsonview.describe(b"\x93\x01\x02")
    assert bad["schema"] is None and bad["error"]
