"""Issue 11, fault injection: seeded trials of the distributed system (misc-mapstore, misc-world and
misc-agent as real processes over real Zenoh on 127.0.0.1, lockstep clock, a small map) under one
fault each, drawn from the seed:

- ``kill``: SIGKILL of one agent (never all of them);
- ``stop``: SIGSTOP of one agent past its deadline, then SIGCONT (it is failed; it comes back, is refused
  and exits);
- ``store``: SIGKILL of the store (the run's router) and a restart on the same data directory;
- ``duplicate``: a second misc-agent for a live robot id (refused, exit 2; the run goes on);
- ``phantom``: a plain Zenoh get on ``misc/R/robot/9/spawn`` with no payload and no liveliness token
  (refused: no robot 9 joins).

and asserts for every trial: complete coverage (a robot always survives); the store's grid equal to every
surviving agent's replica (``--dump-map``, written after a last two-way sync); no acknowledged delta lost
(a snapshot taken mid-run, just before the store's SIGKILL in ``store`` trials, is below the final grid
and its version vector below the final one); and no process left behind.

Processes are forked from a ``multiprocessing`` forkserver that imported the programs once (a fresh
interpreter per process would cost about a second of CPU each); every one is still its own OS process
with its own Zenoh session, killed with real signals.  ``FAULT_TRIALS`` (default 50) sets the count.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import forkcli
import numpy as np
import pytest
from conftest import free_port, port_open, wait_until

TRIALS = int(os.environ.get("FAULT_TRIALS", "50"))
PARALLEL = int(os.environ.get("FAULT_PARALLEL", "2"))
FAULTS = ("kill", "stop", "store", "duplicate", "phantom")
MAP = """\
######################
#1..................2#
#....................#
#.....###....###.....#
#.......#....#.......#
#....................#
#.....#..........#...#
#3...................#
######################
"""
DEADLINE = 1.0


ctx = forkcli.context  # the forkserver that preloaded the programs (shared with conftest.Procs)


@dataclass
class Trial:
    seed: int
    tmp: Path
    fault: str = ""
    restart_after: float = 0.0  # store trials: seconds the store stays down
    rng: random.Random = field(init=False)
    procs: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    def mark(self, what: str) -> None:
        self.notes.append(f"{what} {time.monotonic() - self.t0:.1f}")

    def __post_init__(self) -> None:
        self.t0 = time.monotonic()
        self.rng = random.Random(self.seed)
        self.fault = FAULTS[self.seed % len(FAULTS)]
        self.run = f"fi{os.getpid()}s{self.seed}"
        self.port = free_port()
        self.ep = f"tcp/127.0.0.1:{self.port}"
        self.k = self.rng.choice((2, 3))
        self.dir = self.tmp / f"trial{self.seed}"
        self.dir.mkdir(parents=True)
        self.map = self.dir / "map.txt"
        text = MAP if self.k == 3 else MAP.replace("3", ".")
        self.map.write_text(text)
        self.data = self.dir / "data"
        self.report_path = self.dir / "report.json"

    # -- processes ------------------------------------------------------------------------------

    def start(self, name: str, prog: str, argv: list[str]):
        p = ctx().Process(target=forkcli.cli, args=(prog, [str(a) for a in argv], str(self.dir / f"{name}.log")),
                          daemon=False)
        p.start()
        self.procs.append((name, p))
        return p

    def log(self, name: str) -> str:
        f = self.dir / f"{name}.log"
        return f.read_text(errors="replace") if f.exists() else ""

    def start_store(self, n: int):
        self.store_name = f"store{n}"
        p = self.start(self.store_name, "misc-mapstore", ["--listen", self.ep, "--run", self.run, "--map", self.map,
                                                      "--data-dir", self.data, "--fsync-interval", "0.005"])
        wait_until(lambda: port_open(self.port) and "ready" in self.log(f"store{n}"), 30, interval=0.05,
                   what=f"store {n} of trial {self.seed}")
        return p

    def agent_argv(self, rid: str) -> list:
        return ["--connect", self.ep, "--run", self.run, "--robot", rid, "--dump-map", self.dir / f"replica-{rid}.bin"]

    # -- the trial ------------------------------------------------------------------------------

    def go(self) -> dict:
        from misc_world.floorplan import load

        plan = load(str(self.map))
        self.rows, self.cols = plan.rows, plan.cols
        store = self.start_store(1)
        self.mark("store")
        from misc_mapstore.zenoh_cfg import open_session

        self.session = open_session("client", connect=[self.ep])
        try:
            return self._go(store)
        finally:
            with contextlib.suppress(Exception):
                self.session.close()

    def _go(self, store) -> dict:
        from misc_mapstore.protocol import codec as wire
        from misc_mapstore.protocol.keys import Keys
        from misc_mapstore.protocol.messages import Tick

        keys = self.keys = Keys(self.run)
        tick = [-1]

        def on_tick(s):
            try:
                t = wire.decode(s.payload.to_bytes(), Tick, rows=self.rows, cols=self.cols)
            except Exception:  # noqa: BLE001
                return
            tick[0] = max(tick[0], t.tick)

        sub = self.session.declare_subscriber(keys.tick, on_tick)
        world = self.start("world", "misc-world", [
            "run", "--map", self.map, "--connect", self.ep, "--run", self.run, "--robots", self.k,
            "--engine", "grid", "--deadline", DEADLINE, "--report", self.report_path, "--linger", "0.5"])
        at = self.rng.randint(2, 20)
        victim = str(self.rng.randint(1, self.k))
        extra: dict = {}
        ids = [str(r) for r in range(1, self.k + 1)]
        if self.fault == "duplicate":
            # the run is short: the duplicate comes while the run waits for its last robot (lockstep starts
            # when all K joined), so that the robot it copies is surely live
            victim = str(self.rng.randint(1, self.k - 1))
            agents = {r: self.start(f"agent-{r}", "misc-agent", self.agent_argv(r)) for r in ids[:-1]}
            wait_until(lambda: "has a body" in self.log(f"agent-{victim}"), 60, interval=0.05,
                       what=f"robot {victim}'s body")
            dup = self.start("duplicate", "misc-agent", ["--connect", self.ep, "--run", self.run, "--robot", victim])
            dup.join(60)
            extra["duplicate_rc"] = forkcli.exit_status(dup, self.dir / "duplicate.log")
            agents[ids[-1]] = self.start(f"agent-{ids[-1]}", "misc-agent", self.agent_argv(ids[-1]))
        else:
            agents = {r: self.start(f"agent-{r}", "misc-agent", self.agent_argv(r)) for r in ids}
        self.mark("started")
        wait_until(lambda: tick[0] >= at or world.exitcode is not None, 60, interval=0.01,
                   what=f"tick {at} in trial {self.seed}")
        self.mark(f"tick{at}")
        acked = self.snapshot()  # acknowledged: every cell and version in it must survive
        if self.fault == "kill":
            extra["kill_tick"] = tick[0]
            os.kill(agents[victim].pid, signal.SIGKILL)
        elif self.fault == "stop":
            os.kill(agents[victim].pid, signal.SIGSTOP)
            extra["stop_tick"] = tick[0]
            try:
                wait_until(lambda: f"robot {victim} failed" in self.log("world") or world.exitcode is not None,
                           30, interval=0.02, what="the world to fail the frozen robot")
            finally:
                os.kill(agents[victim].pid, signal.SIGCONT)
        elif self.fault == "store":
            acked = self.snapshot()
            os.kill(store.pid, signal.SIGKILL)
            store.join(10)
            time.sleep(self.restart_after)
            store = self.start_store(2)
        elif self.fault == "phantom":
            replies = list(self.session.get(keys.spawn("9"), timeout=5.0))
            # a get with no payload is answered in JSON (docs/protocol.md): a refusal, never a body
            oks = [json.loads(r.ok.payload.to_string()) for r in replies if r.ok is not None]
            extra["phantom"] = [(x.get("ok"), x.get("reason")) for x in oks]
        self.mark("fault")
        world.join(120)
        self.mark("world")
        assert world.exitcode is not None, f"trial {self.seed}: the world did not end\n{self.log('world')[-2000:]}"
        rep = json.loads(self.report_path.read_text())
        for p in agents.values():
            p.join(60)
        self.mark("agents")
        final = self.snapshot()
        sub.undeclare()
        os.kill(store.pid, signal.SIGTERM)
        store.join(30)
        self.mark("store")
        return {"report": rep, "acked": acked, "final": final, "agents": agents, "victim": victim,
                "world_rc": forkcli.exit_status(world, self.dir / "world.log"),
                "store_rc": forkcli.exit_status(store, self.dir / f"{self.store_name}.log"),
                "agent_rc": {r: forkcli.exit_status(p, self.dir / f"agent-{r}.log") for r, p in agents.items()}, **extra}

    def snapshot(self):
        from misc_mapstore.protocol import codec as wire
        from misc_mapstore.protocol.messages import SyncReply, SyncRequest

        req = wire.encode(SyncRequest(versions={}, want_snapshot=True))

        def get():
            for r in self.session.get(self.keys.sync, payload=req, timeout=3.0):
                if r.ok is not None:
                    rep = wire.decode(r.ok.payload.to_bytes(), SyncReply, rows=self.rows, cols=self.cols)
                    if rep.snapshot is not None:
                        return rep.snapshot
            return None

        return wait_until(get, 30, interval=0.1, what="a snapshot from the store")

    def left_behind(self) -> list[str]:
        left = []
        for name, p in self.procs:
            p.join(15)
            if p.exitcode is None:
                left.append(f"{name} (pid {p.pid})")
                with contextlib.suppress(ProcessLookupError):
                    os.kill(p.pid, signal.SIGCONT)
                    os.kill(p.pid, signal.SIGKILL)
                p.join(5)
        return left


def check(t: Trial, out: dict) -> list[str]:
    """Every problem of one trial."""
    from misc_mapstore.protocol import codec as wire
    from misc_mapstore.protocol.lattice import Snapshot

    bad = []
    rep, acked, final = out["report"], out["acked"], out["final"]
    survivors = [r for r in rep["robots"] if rep["robots"][r]["status"] != "failed"]
    if not rep["complete"]:
        bad.append(f"incomplete with {survivors} alive: uncovered {rep['uncovered'][:5]}")
    if out["world_rc"] != 0:
        bad.append(f"world exited {out['world_rc']}")
    if not (final.array() >= acked.array()).all():
        bad.append("acknowledged cells lost: the final grid is below a mid-run snapshot")
    for w, v in acked.versions.items():
        if final.versions.get(w, 0) < v:
            bad.append(f"writer {w}: acknowledged version {v} lost (final {final.versions.get(w, 0)})")
    for rid, rc in out["agent_rc"].items():
        if rc != 0:
            continue  # killed, or failed and refused
        dump = t.dir / f"replica-{rid}.bin"
        if not dump.exists():
            bad.append(f"agent {rid} exited 0 without its replica")
            continue
        d = wire.decode(dump.read_bytes(), Snapshot)
        if not np.array_equal(d.array(), final.array()):
            bad.append(f"agent {rid}'s replica differs from the store's grid")
    v = out["victim"]
    if t.fault == "kill":
        ended = [e["tick"] for e in rep["events"] if e.get("robot") == v and e["event"] in ("done", "stopped")]
        if ended and ended[0] <= out.get("kill_tick", -1) + 1:
            pass  # it had finished its work before it was killed (the snapshot before the kill takes time)
        elif f"robot {v} ends (" in t.log(f"agent-{v}"):
            pass  # its own log says it ended before the SIGKILL: the test's tick (kill_tick) lags the world's under load
        elif rep["robots"][v]["status"] != "failed" and out["agent_rc"][v] == -signal.SIGKILL:
            bad.append(f"killed robot {v} not failed in the report ({rep['robots'][v]['status']})")
    elif t.fault == "stop":
        ended = [e["tick"] for e in rep["events"] if e.get("robot") == v and e["event"] in ("done", "stopped")]
        if ended and ended[0] <= out.get("stop_tick", -1) + 1:
            pass  # it had finished its work before it was frozen: nothing to fail
        elif rep["robots"][v]["status"] != "failed":
            bad.append(f"frozen robot {v} not failed ({rep['robots'][v]['status']})")
    elif t.fault == "duplicate":
        if out.get("duplicate_rc") != 2:
            bad.append(f"duplicate agent for robot {v} exited {out.get('duplicate_rc')}, not 2")
        if rep["robots"][v]["status"] == "failed":
            bad.append(f"robot {v} failed after a duplicate was refused")
    elif t.fault == "phantom" and ("9" in rep["robots"] or any(ok for ok, _ in out.get("phantom", []))):
        bad.append(f"a spawn get without a token made robot 9 join: {out.get('phantom')}")
    if out["store_rc"] != 0:
        bad.append(f"store exited {out['store_rc']}")
    return bad


@pytest.mark.slow
@pytest.mark.timeout(1500)
def test_fault_injection_trials(tmp_path):
    results: dict[int, tuple[str, list[str], float]] = {}
    lock = threading.Lock()
    only = os.environ.get("FAULT_SEEDS")  # e.g. FAULT_SEEDS=31,37: just those trials (to look into one)
    seeds = [int(x) for x in only.split(",")] if only else list(range(TRIALS))

    def worker():
        while True:
            with lock:
                if not seeds:
                    return
                seed = seeds.pop(0)
            t = Trial(seed, tmp_path)
            t0 = time.monotonic()
            try:
                out = t.go()
                problems = check(t, out)
            except Exception as e:  # noqa: BLE001 - a trial that broke is a failed trial, with its logs
                problems = [f"{type(e).__name__}: {e}"]
            left = t.left_behind()
            if left:
                problems.append(f"processes left behind: {left}")
            with lock:
                results[seed] = (t.fault, problems, time.monotonic() - t0)
                print(f"trial {seed} {t.fault}: {' '.join(t.notes)} {problems or 'ok'}", flush=True)

    ctx()  # the forkserver up before the threads
    threads = [threading.Thread(target=worker) for _ in range(max(1, PARALLEL))]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    failed = {s: r for s, r in results.items() if r[1]}
    by_fault = {f: sum(1 for r in results.values() if r[0] == f) for f in FAULTS}
    took = sum(r[2] for r in results.values())
    print(f"fault injection: {len(results)} trials {by_fault}, {len(results) - len(failed)} passed, "
          f"{took:.0f} s of trial time; per trial: " + ", ".join(f"{s}:{r[0]}:{r[2]:.1f}s" for s, r in sorted(results.items())))
    assert len(results) == (len(only.split(",")) if only else TRIALS)
    assert not failed, "\n".join(f"seed {s} ({f}): {p}  [logs {tmp_path}/trial{s}]" for s, (f, p, _) in failed.items())

