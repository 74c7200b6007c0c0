"""What a user outside the code sees of a run: the world's log, its status before the run, the key
space read with plain Zenoh calls (real processes over Zenoh on 127.0.0.1)."""

from __future__ import annotations

import time

from conftest import wait_until

from misc_world.node.node import PROGRESS_LOG_S, known_coverage, progress_line


def test_known_coverage_and_progress_line():
    assert known_coverage(0, 0) is None  # nothing known before a robot joins: not 1.0
    assert known_coverage(3, 4) == 0.75
    assert progress_line(False, 0, 0, 0, [], []) == \
        "progress: waiting for robots to join: the first starts the run (live 0: -)"
    # before: "waiting for robots (live 2: 1 2)", not saying that the world (--robots 3) waits for a third
    assert progress_line(False, 0, 0, 0, ["1", "2"], [], 3) == \
        "progress: waiting for robots to join: 2 of 3 in (live 2: 1 2)"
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
    assert {"misc-tick/1", "misc-obs/1", "misc-action/1", "misc-progress/1", "misc-report/1"} <= schemas, schemas
    ticks = {m["fields"]["tick"] for m in msgs if m["schema"] == "misc-tick/1"}
    assert ticks == set(range(min(ticks), rep["ticks"] + 1)), (min(ticks), max(ticks), rep["ticks"])
    # a robot's delta travels in its action (the delta key only for what a re-sync puts again)
    a = next(m for m in msgs if m["schema"] == "misc-action/1" and m["fields"]["cells"])
    assert a["key"].endswith(f"/robot/{a['fields']['robot']}/action") and a["fields"]["delta_seq"] >= 1
    for d in (m for m in msgs if m["schema"] == "misc-delta/1"):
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


def test_json_form_of_every_message_round_trips_and_is_checked_like_msgpack():
    from misc_mapstore.protocol import codec as wire
    from misc_mapstore.protocol import jsonview
    from misc_mapstore.protocol.lattice import Snapshot
    from misc_mapstore.protocol.messages import Control, Progress

    pr = Progress(120, 60.0, 400, 1115, ("1", "2"), (), 412, False)
    text = jsonview.encode_json(pr)
    assert text.startswith(b'{"schema":"misc-progress/1",')
    assert jsonview.decode_json(text, Progress) == pr == jsonview.decode_payload(text, Progress)
    assert jsonview.decode_payload(wire.encode(pr), Progress, jsonview.encoding_of(pr)) == pr
    assert jsonview.encoding_of(pr) == "application/msgpack;misc-progress/1"
    snap = Snapshot(2, 2, bytes([3, 0, 1, 2]), {"1": 2})
    assert jsonview.decode_json(jsonview.encode_json(snap), Snapshot) == snap
    ctl = jsonview.decode_payload(b'{"command": "status"}', Control, defaults={"robot": "", "cell": None})
    assert ctl == Control("status")
    for bad in (b'{"command": "fly"}', b'{"command": "kill", "robot": "a/b"}', b'[1]', b'{"command": 1}',
                b'{"schema": "misc-tick/1", "command": "status"}', b"{oops"):
        try:
            jsonview.decode_payload(bad, Control, defaults={"robot": "", "cell": None})
        except wire.WireError:
            continue
        raise AssertionError(bad)


# ------------------------------------------------------------------ the key space with plain Zenoh calls
# The calls below are those of the official zenoh-python examples (examples/z_get.py, z_sub.py,
# z_get_liveliness.py and their common.get_config_from_args with --mode client --connect EP
# --no-multicast-scouting): a reply's or sample's payload is printed with ``payload.to_string()``.


def example_config(endpoint: str):
    import json

    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(False))
    return conf


def z_get(conf, selector: str, payload=None, timeout: float = 3.0) -> list[tuple[str, str]]:
    """examples/z_get.py: every reply as (key, payload.to_string()); a binary payload raises."""
    import zenoh

    out = []
    with zenoh.open(conf) as session:
        replies = session.get(selector, target=zenoh.QueryTarget.BEST_MATCHING, payload=payload, timeout=timeout)
        for reply in replies:
            try:
                out.append((str(reply.ok.key_expr), reply.ok.payload.to_string()))
            except Exception:  # noqa: BLE001 - as the example: an ok reply that is not text lands here too
                out.append(("ERROR", reply.err.payload.to_string()))
    return out


def z_get_liveliness(conf, key: str, timeout: float = 3.0) -> list[str]:
    import zenoh

    with zenoh.open(conf) as session:
        return [str(reply.ok.key_expr) for reply in session.liveliness().get(key, timeout=timeout)]


class ZSub:
    """examples/z_sub.py's listener, recording (key, payload.to_string()) or the error it raised."""

    def __init__(self, conf, key: str) -> None:
        import threading

        import zenoh

        self.got: list[tuple[str, str]] = []
        self.errors: list[str] = []
        self._lock = threading.Lock()
        self.session = zenoh.open(conf)

        def listener(sample: zenoh.Sample):
            try:
                text = sample.payload.to_string()
            except Exception as e:  # noqa: BLE001 - z_sub.py would print a callback error here
                with self._lock:
                    self.errors.append(f"{sample.key_expr}: {e}")
                return
            with self._lock:
                self.got.append((str(sample.key_expr), text))

        self.sub = self.session.declare_subscriber(key, listener)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def test_plain_zenoh_clients_read_the_key_space_as_json(system, procs):  # noqa: F811
    """With a system running, the official examples' calls work: z_get misc/R/** gets a readable (JSON)
    reply from every queryable, each from its own key; z_get misc/R/map is the map as JSON; z_sub on
    misc/R/map and misc/R/progress prints JSON; z_get_liveliness lists every part; the explorations
    are not counted as rejected; every put carries its encoding."""
    import json

    from misc_mapstore.protocol import codec as wire
    from misc_mapstore.protocol import jsonview
    from misc_mapstore.protocol.messages import SyncReply, SyncRequest

    s = system("tee1", robots=2)
    s.start_store()
    s.connect()
    encodings: dict[str, set[str]] = {}

    def on_any(sample):
        leaf = str(sample.key_expr).rsplit("/", 1)[-1]
        encodings.setdefault(leaf, set()).add(str(sample.encoding))

    raw = s.session.declare_subscriber(s.keys.everything, on_any)
    s.start_world()
    conf = example_config(s.ep)
    subs = {leaf: ZSub(example_config(s.ep), f"misc/{s.run}/{leaf}") for leaf in ("map", "progress")}
    try:
        s.start_agent("1")
        wait_until(lambda: s.alive(s.keys.robot_token("1")), 30, what="robot 1's token")
        # the run waits for robot 2: explore it as a newcomer would
        everything = z_get(conf, f"misc/{s.run}/**")
        assert all(k != "ERROR" for k, _ in everything), everything
        keys = {k for k, _ in everything}
        assert {s.keys.map, s.keys.sync, s.keys.ctl, s.keys.report, s.keys.progress} <= keys, keys
        assert not any("*" in k for k in keys), keys
        for _key, text in everything:
            json.loads(text)  # readable: every reply is JSON
        (mk, mtext), = z_get(conf, s.keys.map)
        m = json.loads(mtext)
        assert mk == s.keys.map and m["schema"] == "misc-map/1"
        assert (m["rows"], m["cols"]) == (s.plan.rows, s.plan.cols) and len(m["cells"]) == m["rows"]
        assert m["states"] == {"unknown": 0, "planned": 1, "obstacle": 2, "covered": 3} and "versions" in m
        rep = json.loads(z_get(conf, s.keys.report)[0][1])
        assert rep["schema"] == "misc-report/1" and rep["final"] is False  # the report so far
        pr = json.loads(z_get(conf, s.keys.progress)[0][1])
        assert pr["schema"] == "misc-progress/1" and pr["finished"] is False
        st = json.loads(z_get(conf, s.keys.ctl)[0][1])
        assert st["ok"] and st["started"] is False
        assert json.loads(z_get(conf, s.keys.ctl, payload='{"command": "status"}')[0][1])["run"] == s.run
        no_body = json.loads(z_get(conf, s.keys.spawn("7"))[0][1])
        assert no_body["ok"] is False and no_body["robot"] == "7"
        alive = set(z_get_liveliness(conf, "misc/**"))
        assert {s.keys.store_token, s.keys.world_token, s.keys.robot_token("1")} <= alive, alive
        # binary, when asked for it
        for sel, payload in ((s.keys.map, wire.encode(SyncRequest({}, True))), (f"{s.keys.map}?format=msgpack", None)):
            got = [r.ok for r in s.session.get(sel, payload=payload, timeout=3.0) if r.ok is not None]
            assert len(got) == 1 and str(got[0].encoding) == "application/msgpack;misc-sync-reply/1", sel
            snap = wire.decode(got[0].payload.to_bytes(), SyncReply).snapshot
            assert snap is not None and (snap.rows, snap.cols) == (s.plan.rows, s.plan.cols)
        assert s.ctl("status")["rejected"] == 0  # exploring is not a bad message
        s.start_agent("2")
        final = s.wait_report(120)
        assert final["complete"] and final["final"] is True
        grid = s.snapshot()
        want = jsonview.grid_text(grid.tobytes(), *grid.shape)
        wait_until(lambda: subs["map"].got and json.loads(subs["map"].got[-1][1])["cells"] == want, 10,
                   what="the final map on misc/R/map")
        wait_until(lambda: subs["progress"].got and json.loads(subs["progress"].got[-1][1])["finished"], 10,
                   what="the last progress")
        for z in subs.values():
            assert not z.errors, z.errors[:3]
            assert all(json.loads(text) for _, text in z.got)
        assert final["rejected_messages"] == 0
    finally:
        for z in subs.values():
            z.close()
        raw.undeclare()
    msgpack_of = {"tick": "misc-tick/1", "obs": "misc-obs/1", "action": "misc-action/1", "delta": "misc-delta/1",
                  "gates": "misc-gates/1"}
    for leaf, schema in msgpack_of.items():
        if leaf == "delta" and leaf not in encodings:
            continue  # a robot's deltas travel in its actions; its delta key carries only re-sync puts
        assert encodings.get(leaf) == {f"application/msgpack;{schema}"}, (leaf, encodings.get(leaf))
    for leaf in ("progress", "report", "map"):
        assert encodings.get(leaf) == {"application/json"}, (leaf, encodings.get(leaf))
    print(f"z_get misc/{s.run}/**: {len(everything)} replies from {sorted(keys)}; map subscriber got "
          f"{len(subs['map'].got)} maps, progress {len(subs['progress'].got)}")
