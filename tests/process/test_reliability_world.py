"""Issue 11, the world and misc-sim: real processes over real Zenoh on 127.0.0.1.

- item 1: misc-sim whose store cannot listen (another store, or a plain TCP listener, on the port)
  stops at once with one line and status 1, writing no report;
- item 4: SIGTERM to misc-sim mid-run: every child stopped, the report written, marked interrupted and
  incomplete, status 1;
- item 9: misc-world stopped before any robot joined: status 1, a report that is not complete;
- item 12: a map beyond the size limit is refused at once (one line naming the limit) by misc-sim,
  misc-world run and misc-mapstore; a run whose every robot failed ends;
- items 6, 7, 8 (world side), realtime clock: a spawn get without a liveliness token is refused; a
  requester that holds the token but never acts is failed within its deadline; a second spawn for a
  robot that is driving its body is refused; a second world on the run exits 2 naming the first.
"""

from __future__ import annotations

import json
import re
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import free_port, wait_until

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.keys import Keys
from misc_mapstore.protocol.messages import SpawnReply, SpawnRequest
from misc_mapstore.zenoh_cfg import open_session

BIN = Path(sys.executable).parent


def run(cmd: list[str], timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL)


@pytest.mark.timeout(200)
def test_busy_listen_port_stops_misc_sim_with_one_line(procs, tmp_path):
    port = free_port()
    procs.start("other", [str(BIN / "misc-mapstore"), "--listen", f"tcp/127.0.0.1:{port}", "--run", "a",
                          "--map", "gates"])
    wait_until(lambda: "ready" in procs.log("other"), 60, what="the other store")
    rep = tmp_path / "b.json"
    rep.write_text('{"schema": "misc-report/1", "complete": true}\n')  # an earlier run's, in the same place
    r = run([BIN / "misc-sim", "--map", "gates", "--listen", f"tcp/127.0.0.1:{port}", "--run", "b",
             "--data-dir", tmp_path / "D", "--report", rep, "--quiet"])
    assert r.returncode == 1, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "misc-mapstore exited (2) at start-up" in lines[0] and "Address already in use" in \
        lines[0], r.stderr
    assert not rep.exists(), "an earlier run's report stands for this failed one"
    # a plain TCP listener on the port: the same line, no traceback
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        p2 = s.getsockname()[1]
        r = run([BIN / "misc-sim", "--map", "gates", "--listen", f"tcp/127.0.0.1:{p2}", "--quiet"])
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "misc-mapstore exited (2) at start-up" in lines[0], r.stderr
    # without the Rust source location zenoh appends ('... at /root/.cargo/...tcp.rs:61.'), as agent and world
    assert "Address already in use" in lines[0] and " at /" not in lines[0], r.stderr


def test_misc_world_with_no_router_to_reach_says_so_in_one_line():
    """``misc-world run --connect`` to an endpoint nobody listens on: after its retries (20 s by default,
    ``--connect-timeout``), one line and status 1 (it was a traceback, found by the session-3 re-check of
    issue 11)."""
    r = run([BIN / "misc-world", "run", "--map", "gates", "--robots", "1", "--connect",
             f"tcp/127.0.0.1:{free_port()}", "--connect-timeout", "2"], timeout=90)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    # what it waits for, once, then why it gave up (without the Rust source location zenoh appends)
    assert len(lines) == 2 and lines[0].startswith("misc-world: no router at tcp/127.0.0.1:"), r.stderr
    assert "trying for up to 2 s (--connect-timeout)" in lines[0], r.stderr
    assert lines[1].startswith("misc-world: cannot open zenoh session") and " at /" not in lines[1], r.stderr


def test_misc_agent_with_no_router_says_what_it_waits_for_then_gives_up_in_one_line():
    # before: 30 s of silence, then zenoh's text with its Rust source path ('... at /root/.cargo/...rs:447.')
    r = run([BIN / "misc-agent", "--connect", f"tcp/127.0.0.1:{free_port()}", "--run", "nobody", "--robot", "1",
             "--spawn-timeout", "1"], timeout=60)
    assert r.returncode == 3 and "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 2 and "no router at tcp/127.0.0.1:" in lines[0] and "(--spawn-timeout)" in lines[0], r.stderr
    assert lines[1].startswith("misc-agent: cannot open zenoh session") and " at /" not in lines[1], r.stderr


@pytest.mark.timeout(200)
def test_sigterm_writes_a_partial_report_marked_incomplete(procs, tmp_path):
    rep, logs, fig = tmp_path / "r.json", tmp_path / "logs", tmp_path / "r.png"
    sim = procs.start("sim", [str(BIN / "misc-sim"), "--map", "paper", "--robots", "2", "--report", str(rep),
                              "--figure", str(fig),
                              "--clock", "realtime", "--rtf", "2", "--log-dir", str(logs), "--quiet"])
    wait_until(lambda: (logs / "world.log").exists() and "starts with" in (logs / "world.log").read_text(), 90,
               interval=0.1, what="the run to start")
    sim.send_signal(signal.SIGTERM)
    assert sim.wait(60) == 1, procs.log("sim")
    report = json.loads(rep.read_text())
    assert report["interrupted"] is True and report["complete"] is False, report
    assert report["paper_repetition_rate"] is None and set(report["robots"]) == {"1", "2"}
    assert "partial report (incomplete)" in procs.log("sim")
    # the figure of the partial run, as the grid engine draws one (before: none, without a word)
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.timeout(200)
def test_misc_sim_timeout_writes_a_partial_report_marked_incomplete(procs, tmp_path):
    # before: 'no report within --timeout' and no report at all, though the world had written its own
    rep, logs = tmp_path / "r.json", tmp_path / "logs"
    # realtime at rtf 1 (a tick every 0.5 s): the paper run takes minutes, far beyond --timeout
    sim = procs.start("sim", [str(BIN / "misc-sim"), "--map", "paper", "--robots", "2", "--report", str(rep),
                              "--world-engine", "grid", "--clock", "realtime", "--timeout", "5",
                              "--log-dir", str(logs), "--quiet"])
    assert sim.wait(60) == 1, procs.log("sim")
    # (a world still importing when --timeout strikes has no report to keep: then there is none)
    assert "starts with 2 robots" in (logs / "world.log").read_text(), "the run did not start within --timeout"
    report = json.loads(rep.read_text())
    assert report["interrupted"] is True and report["complete"] is False and set(report["robots"]) == {"1", "2"}
    # the run still going is said as such (QA session 14; before: 'no report within --timeout 5s', as if
    # the world had failed to make one), and the tick it was stopped at, as after Ctrl-C
    assert re.search(r"misc-sim: the run was not over at tick \d+ after --timeout 5s \(a longer run needs a larger "
                     r"--timeout; logs in ", procs.log("sim")), procs.log("sim")
    assert re.search(rf"misc-sim: stopped on --timeout at tick {report['ticks']}; every process stopped, "
                     rf"partial report \(incomplete\) in {re.escape(str(rep))}", procs.log("sim")), procs.log("sim")


@pytest.mark.timeout(200)
def test_world_stopped_before_anyone_joined_is_not_complete(procs, tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    procs.start("store", [str(BIN / "misc-mapstore"), "--listen", ep, "--run", "e", "--map", "gates"])
    wait_until(lambda: "ready" in procs.log("store"), 60, what="the store")
    rep = tmp_path / "r.json"
    world = procs.start("world", [str(BIN / "misc-world"), "run", "--map", "gates", "--robots", "3", "--connect", ep,
                                  "--run", "e", "--report", str(rep), "--linger", "0"])
    s = open_session("client", connect=[ep])
    try:
        wait_until(lambda: any(r.ok is not None for r in s.liveliness().get(Keys("e").world_token, timeout=1.0)),
                   60, what="the world's token")
    finally:
        s.close()
    world.send_signal(signal.SIGTERM)
    assert world.wait(60) == 1, procs.log("world")
    report = json.loads(rep.read_text())
    assert report["complete"] is False and report["interrupted"] is True and report["robots"] == {}


@pytest.mark.timeout(200)
def test_huge_map_refused_at_once_and_a_run_whose_robots_all_failed_ends(tmp_path):
    big = tmp_path / "big.txt"
    big.write_text("#" * 1000 + "\n" + ("#" + "." * 998 + "#\n") * 999 + "#" * 1000 + "\n")  # 1001 x 1000
    for cmd in ([BIN / "misc-sim", "--map", big, "--robots", "2"],
                [BIN / "misc-world", "run", "--map", big, "--connect", "tcp/127.0.0.1:9"],
                [BIN / "misc-mapstore", "--map", big, "--listen", "tcp/127.0.0.1:9"]):
        r = run(cmd)
        assert r.returncode == 2, (cmd, r.stdout, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "1001 x 1000" in lines[0] and "limit is 1,000,000 cells" in lines[0], r.stderr
    # a geometric plan whose cells are too small: refused before its ground truth is computed (before,
    # after 30-60 s of it: the paper plan at --robot-diameter 0.5 is 1260 x 1620 cells)
    for cmd in ([BIN / "misc-sim", "--map", "paper", "--robots", "3"],
                [BIN / "misc-world", "run", "--map", "paper", "--connect", "tcp/127.0.0.1:9"],
                [BIN / "misc-mapstore", "--map", "paper", "--listen", "tcp/127.0.0.1:9"]):
        r = run([*cmd, "--robot-diameter", "0.5"], timeout=15)
        assert r.returncode == 2, (cmd, r.stdout, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "1260 x 1620" in lines[0] and "limit is 1,000,000 cells" in lines[0], r.stderr
    rep = tmp_path / "r.json"
    r = run([BIN / "misc-sim", "--map", "gates", "--robots", "2", "--kill", "1@3", "--kill", "2@3", "--report", rep,
             "--quiet"], timeout=150)
    assert r.returncode == 1, r.stderr
    report = json.loads(rep.read_text())
    assert {x["status"] for x in report["robots"].values()} == {"failed"} and not report["complete"]


@pytest.mark.timeout(240)
def test_realtime_world_gives_bodies_only_to_token_holders_that_act(procs, tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    run_id = "ph"
    keys = Keys(run_id)
    # pillars: one robot needs about 400 ticks (20 s at rtf 10), time enough for the checks below
    procs.start("store", [str(BIN / "misc-mapstore"), "--listen", ep, "--run", run_id, "--map", "pillars"])
    wait_until(lambda: "ready" in procs.log("store"), 60, what="the store")
    rep = tmp_path / "r.json"
    world = procs.start("world", [str(BIN / "misc-world"), "run", "--map", "pillars", "--robots", "1", "--connect", ep,
                                  "--run", run_id, "--clock", "realtime", "--rtf", "10", "--deadline", "1",
                                  "--engine", "grid", "--report", str(rep), "--linger", "0"])
    procs.start("agent-1", [str(BIN / "misc-agent"), "--connect", ep, "--run", run_id, "--robot", "1"])
    s = open_session("client", connect=[ep])
    tokens = []
    try:
        wait_until(lambda: "starts with" in procs.log("world"), 90, what="the run to start")

        def spawn(rid: str, payload: bytes | None) -> SpawnReply:
            for r in s.get(keys.spawn(rid), payload=payload, timeout=10.0):
                if r.ok is not None:
                    return wire.decode(r.ok.payload.to_bytes(), SpawnReply)
            raise AssertionError("no spawn answer")

        # item 6: no token, no body: a spawn request from a session holding no token for robot 9 ...
        no = spawn("9", wire.encode(SpawnRequest("9", None)))
        assert not no.ok and "holds no liveliness token" in no.reason, no
        # ... and a plain get with no payload: a JSON refusal (docs/protocol.md), no body
        plain = [json.loads(r.ok.payload.to_string()) for r in s.get(keys.spawn("9"), timeout=10.0)
                 if r.ok is not None]
        assert plain and plain[0]["ok"] is False and plain[0]["robot"] == "9", plain
        # item 8: a second world on this run
        r = run([BIN / "misc-world", "run", "--map", "pillars", "--connect", ep, "--run", run_id, "--robots", "1"])
        assert r.returncode == 2 and "already has a world" in r.stderr and keys.world_token in r.stderr, r.stderr
        # item 7 (world side): robot 1 drives its body; a second spawn for it is refused
        wait_until(lambda: "robot 1" in procs.log("agent-1") and "planning" in procs.log("agent-1")
                   or "first plan" in procs.log("agent-1"), 60, what="robot 1 to act")
        tokens.append(s.liveliness().declare_token(keys.robot_token("1")))
        wait_until(lambda: "1" in json.dumps(ctl_status(s, keys).get("live", [])), 20, what="robot 1 live")
        dup = wait_until(lambda: _refused(spawn("1", wire.encode(SpawnRequest("1", None)))), 20,
                         what="a refusal for the live robot 1")
        assert "is live" in dup.reason, dup
        # item 6: a token holder that never acts is failed within its deadline, under the realtime clock
        tokens.append(s.liveliness().declare_token(keys.robot_token("9")))
        got = wait_until(lambda: _granted(spawn("9", wire.encode(SpawnRequest("9", None)))), 20,
                         what="a body for the token holder 9")
        assert got.ok
        wait_until(lambda: "robot 9 silent" in procs.log("world"), 30, what="the silent robot 9 to be failed")
    finally:
        for t in tokens:
            t.undeclare()
        s.close()
    assert world.wait(180) == 0, procs.log("world")[-3000:]
    report = json.loads(rep.read_text())
    assert report["complete"] and report["robots"]["9"]["status"] == "failed"
    assert report["robots"]["1"]["status"] != "failed"


def ctl_status(session, keys: Keys) -> dict:
    from misc_mapstore.protocol.messages import Control

    for r in session.get(keys.ctl, payload=wire.encode(Control("status", "", None)), timeout=5.0):
        if r.ok is not None:
            return json.loads(r.ok.payload.to_bytes())
    return {}


def _refused(rep: SpawnReply) -> SpawnReply | None:
    return rep if not rep.ok else None


def _granted(rep: SpawnReply) -> SpawnReply | None:
    return rep if rep.ok else None
