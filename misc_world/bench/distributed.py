"""``misc-bench distributed`` and ``misc-bench viewer``: what the processes and Zenoh cost.

``distributed`` (every figure from the same invocation):

1. the wall time of ``misc-sim`` (mapstore, world and one agent process per robot over Zenoh) with the
   world's exact grid engine (``--world-engine grid``) and with the physics engine, against the
   in-process grid engine on the same map and robots (paper, 3): the whole command against
   ``misc-sim --engine grid``, and the run itself (the world's clock, from the start to the last
   tick) against ``misc_world.launch.inprocess.run``;
2. the lockstep world's tick latency (mean, median, p95, measured by the world: the observations
   sent until the last action in, and with the step after it; ``MISC_WORLD_TICK_TIMES``) against a
   raw Zenoh ping-pong of the same message sizes (a router process and an echo process on
   127.0.0.1, this process pinging): the floor any tick pays;
3. K = 1, 2, 4, 8, 16 agent processes on a 60 x 60 open map (tick latency, run and command time,
   the in-process grid engine's time beside);
4. with ``--profile``: one more distributed paper run with every process under cProfile (a
   ``sitecustomize`` on ``PYTHONPATH``, no code change), the main threads' time split into
   waiting, Zenoh calls, message encoding, the planner and the world's step, and the top functions.

``viewer``: ``misc_world.bench.viewer.main`` (the Rerun overhead).

``main(argv)`` takes ``[SUB, *options]`` (``misc-bench SUB ...`` calls it); exit status 0 when the
measurements ran, 1 when a run failed (incomplete, timed out), 2 for bad options.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import pstats
import queue
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from rich.table import Table

from misc_mapstore.lifeline import stop_on_signals
from misc_world.bench.common import (
    BenchError,
    Parser,
    command_line,
    error_line,
    header,
    int_list,
    make_console,
    show_table,
    trim_pstats,
)

PROFILE_ENV = "MISC_BENCH_PROFILE_DIR"
TICK_TIMES_ENV = "MISC_WORLD_TICK_TIMES"  # misc_world.node.clocks writes per-tick timings there
DEFAULT_SCALE = "1,2,4,8,16"
QUICK_SCALE = "1,2"

# Every process started with this directory on PYTHONPATH runs under cProfile when PROFILE_ENV is set,
# and writes ``<role>-<pid>.prof`` there at exit (the main thread only: Zenoh's callback threads are
# not Python threads cProfile follows).
SITECUSTOMIZE = '''
import os as _os
if _os.environ.get("MISC_BENCH_PROFILE_DIR"):
    import atexit as _atexit
    import cProfile as _cProfile
    import sys as _sys

    _prof = _cProfile.Profile()
    _prof.enable()

    def _misc_bench_dump():
        _prof.disable()
        import signal as _signal

        _signal.signal(_signal.SIGTERM, _signal.SIG_IGN)  # a stop while writing: finish the file first
        m = _sys.modules
        if "misc_world.launch.sim" in m:
            role = "sim"
        elif "misc_agent.agent" in m:
            argv = _sys.argv
            rid = argv[argv.index("--robot") + 1] if "--robot" in argv[:-1] else "x"
            role = "agent-" + rid
        elif "misc_world.node.node" in m:
            role = "world"
        elif "misc_world.launch.mapstore" in m:
            role = "mapstore"
        else:
            role = "other"
        path = _os.path.join(_os.environ["MISC_BENCH_PROFILE_DIR"], f"{role}-{_os.getpid()}.prof")
        try:
            _prof.dump_stats(path + ".tmp")
            _os.replace(path + ".tmp", path)
        except OSError:
            pass

    _atexit.register(_misc_bench_dump)
'''


# -- small helpers ---------------------------------------------------------------------------------


def module_cmd(module: str, func: str, *args) -> list[str]:
    code = f"import sys; from {module} import {func} as _m; sys.exit(_m())"
    return [sys.executable, "-c", code, *map(str, args)]


def latency_stats(samples: Sequence[float]) -> dict:
    """n, mean, median, p95, max of a list of seconds (empty: n = 0 and None elsewhere)."""
    xs = sorted(float(x) for x in samples)
    if not xs:
        return {"n": 0, "mean": None, "median": None, "p95": None, "max": None}
    p95 = xs[min(len(xs) - 1, max(0, math.ceil(0.95 * len(xs)) - 1))]
    return {"n": len(xs), "mean": statistics.fmean(xs), "median": float(statistics.median(xs)), "p95": p95,
            "max": xs[-1]}


def _ms(x: float | None, digits: int = 3) -> str:
    return "-" if x is None else f"{1e3 * x:.{digits}f}"


def _s(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _ratio(a: float | None, b: float | None) -> str:
    return "-" if a is None or not b else f"{a / b:.2f}x"


def write_open_map(rows: int, cols: int, directory: Path) -> Path:
    """An open ``rows x cols`` map (``mapgen.open_map``) as an ASCII file misc-sim can load."""
    from misc_world.floorplan import to_ascii
    from misc_world.floorplan.mapgen import open_map

    path = Path(directory) / f"open-{rows}x{cols}.txt"
    path.write_text(to_ascii(open_map(rows, cols)) + "\n")
    return path


def _stop_pid(p: subprocess.Popen, grace: float = 10.0) -> None:
    """Stop a process this module started, by its pid: SIGTERM, SIGKILL after ``grace``."""
    if p.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.kill(p.pid, signal.SIGTERM)
    try:
        p.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=10)


# -- the in-process engine -------------------------------------------------------------------------


def _load(map_spec: str, robots: int):
    from misc_world.floorplan import load
    from misc_world.floorplan.starts import resolve_starts

    plan = load(str(map_spec))
    return plan, resolve_starts(plan, robots, {})


def inprocess_run(map_spec: str, robots: int, engine: str = "grid", repeat: int = 1) -> dict:
    """Wall time of ``misc_world.launch.inprocess.run`` (median of ``repeat``; grid or physics engine)."""
    from misc_world.launch.inprocess import RunConfig, run

    plan, starts = _load(map_spec, robots)
    walls, rep = [], {}
    for _ in range(max(1, repeat)):
        eng = None
        if engine == "physics":
            from misc_world.engines.physics import PhysicsWorld

            eng = PhysicsWorld(plan)
        t0 = time.perf_counter()
        rep = run(RunConfig(plan=plan, starts=starts, map_name=str(map_spec), engine=engine, max_ticks=20000),
                  engine=eng).report
        walls.append(time.perf_counter() - t0)
    wall = float(statistics.median(walls))
    return {"engine": engine, "wall_s": wall, "walls_s": walls, "ticks": rep["ticks"], "complete": rep["complete"],
            "moves": rep["total_moves"], "tick_s": wall / max(1, rep["ticks"])}


def message_sizes(map_spec: str, robots: int, ticks: int = 200) -> dict:
    """Mean encoded sizes (bytes) of what a lockstep tick sends: one robot's Observation plus the Tick
    (world -> agent) and its ActionMsg (agent -> world), over the first ``ticks`` ticks in process.
    The cells that changed in a tick stand for the robots' writes: shared out among the robots, in
    their actions' ``cells`` and in the next Tick's relayed deltas, as in a distributed run."""
    import numpy as np

    from misc_mapstore.protocol import codec as wire
    from misc_mapstore.protocol.messages import ActionMsg
    from misc_world.launch.inprocess import RunConfig, run

    plan, starts = _load(map_spec, robots)
    down: list[int] = []
    up: list[int] = []
    last: dict = {"grid": None, "relay": {}}

    def on_tick(t, core, grid, planners) -> None:  # noqa: ARG001
        a = np.asarray(grid.array)
        prev = last["grid"]
        rr, cc = np.nonzero(a != prev) if prev is not None else ((), ())
        last["grid"] = a.copy()
        live = list(core.live())
        writes: dict[str, list] = {rid: [] for rid in live}
        for i, (r, c) in enumerate(zip(rr, cc, strict=True)):
            if live:
                writes[live[i % len(live)]].append((int(r), int(c), int(a[r, c])))
        tick = len(wire.encode(core.tick_message(relay=last["relay"])))
        last["relay"] = {rid: ((max(1, core.slots[rid].delta_seq), tuple(w)),) for rid, w in writes.items() if w}
        for rid in live:
            down.append(len(wire.encode(core.observation(rid))) + tick)
            ann = core.slots[rid].announce
            if ann is not None:
                up.append(len(wire.encode(ActionMsg(rid, t, "forward", core.slots[rid].delta_seq, ann,
                                                    cells=tuple(writes[rid])))))

    run(RunConfig(plan=plan, starts=starts, map_name=str(map_spec), max_ticks=ticks), on_tick=on_tick)
    return {"request": round(statistics.fmean(down)) if down else 64,
            "reply": round(statistics.fmean(up)) if up else 64}


# -- misc-sim --------------------------------------------------------------------------------------


_HZ = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
KINDS = (("misc_agent", "agent"), ("misc_world.node.cli", "world"), ("misc_world.launch.mapstore", "mapstore"),
         ("misc_world.launch.sim", "sim"))


def _proc_cpu(pid: int) -> tuple[int, float] | None:
    """(parent pid, user + system CPU seconds) of a process from /proc, None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return int(fields[1]), (int(fields[11]) + int(fields[12])) / _HZ


def _proc_rss_mb(pid: int) -> float | None:
    """Resident set size of a process in MiB (``VmRSS`` of /proc/PID/status), None when gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


def _kind_of(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return "other"
    return next((k for needle, k in KINDS if needle in cmd), "other")


class CpuSampler:
    """CPU time of a process and its children (Linux /proc), sampled every ``interval`` seconds in a
    thread: how much of the machine each kind of process used in a time window."""

    def __init__(self, root: int, interval: float = 0.05, *, threads: bool = False) -> None:
        self.root = root
        self.interval = interval
        self.threads = threads  # also per thread (key (pid, tid)); self.thread_names[(pid, tid)]
        self.thread_names: dict[tuple[int, int], str] = {}
        self.samples: list[tuple[float, dict]] = []
        self.kinds: dict[int, str] = {root: "sim"}
        self.rss_mb: dict[int, float] = {}  # per process, the largest resident set seen (MiB)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="misc-bench-cpu", daemon=True)

    def start(self) -> CpuSampler:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.sample()
            self._stop.wait(self.interval)

    def sample(self) -> None:
        now = time.perf_counter()
        cpu: dict[int, float] = {}
        try:
            pids = [int(d) for d in os.listdir("/proc") if d.isdigit()]
        except OSError:
            return
        for pid in pids:
            st = _proc_cpu(pid)
            if st is None:
                continue
            if pid == self.root or st[0] == self.root:
                cpu[pid] = st[1]
                kind = self.kinds.get(pid)
                # a child seen between its fork and its exec has misc-sim's command line: asked again
                # until it is something else (before: the store counted as "sim" in some runs)
                if kind is None or (pid != self.root and kind in ("sim", "other")):
                    self.kinds[pid] = _kind_of(pid)
                rss = _proc_rss_mb(pid)
                if rss is not None and rss > self.rss_mb.get(pid, 0.0):
                    self.rss_mb[pid] = rss
                if self.threads:
                    for tid, name, c in _thread_cpu(pid):
                        cpu[(pid, tid)] = c
                        self.thread_names[(pid, tid)] = name
        self.samples.append((now, cpu))

    def window(self, t0: float, t1: float, *, by_thread: bool = False) -> dict:
        """CPU seconds per process kind between ``t0`` and ``t1`` (perf_counter), from the samples
        just around them (linear between samples); ``by_thread``: per (kind, thread class) instead."""
        if len(self.samples) < 2 or t1 <= t0:
            return {}

        def at(t: float, pid) -> float | None:
            prev = None
            for ts, cpu in self.samples:
                if pid not in cpu:
                    continue
                if ts >= t:
                    if prev is None:
                        return cpu[pid]
                    (pt, pc) = prev
                    return pc + (cpu[pid] - pc) * ((t - pt) / (ts - pt) if ts > pt else 1.0)
                prev = (ts, cpu[pid])
            return prev[1] if prev is not None else None

        out: dict = {}
        keys = list(self.thread_names) if by_thread else list(self.kinds)
        for key in keys:
            a, b = at(t0, key), at(t1, key)
            if a is None or b is None:
                continue
            if by_thread:
                pid, tid = key
                k = (self.kinds.get(pid, "other"), _thread_class(pid, tid, self.thread_names[key]))
            else:
                k = self.kinds[key]
            out[k] = out.get(k, 0.0) + max(0.0, b - a)
        return out


THREAD_CLASSES = ("main thread (Python)", "other Python threads (callbacks, workers)", "Zenoh threads (Rust)")


def _thread_class(pid: int, tid: int, name: str) -> str:
    """The main thread; a thread Python started (named like the interpreter: zenoh-python runs each
    callback subscriber's callable in one of these); or one of Zenoh's own (rx-0, tx-0, app-0, ...)."""
    if tid == pid:
        return THREAD_CLASSES[0]
    if name.startswith("python") or name == Path(sys.executable).name[:15]:
        return THREAD_CLASSES[1]
    return THREAD_CLASSES[2]


def _thread_cpu(pid: int) -> list[tuple[int, str, float]]:
    out = []
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for t in tids:
        try:
            with open(f"/proc/{pid}/task/{t}/stat") as f:
                st = f.read()
            fields = st.rsplit(")", 1)[1].split()
            out.append((int(t), st[st.index("(") + 1:st.rindex(")")], (int(fields[11]) + int(fields[12])) / _HZ))
        except (OSError, ValueError, IndexError):
            continue
    return out


def sim_run(map_spec: str, robots: int, *, engine: str = "distributed", world_engine: str = "grid",
            timeout: float = 300.0, work: Path, profile_dir: Path | None = None, tag: str = "run",
            code: Path | None = None, threads: bool = False) -> dict:
    """One ``misc-sim`` command, timed from outside.  ``engine="distributed"`` runs the processes
    (``--world-engine``), ``"grid"`` the in-process engine through the same command line.  Returns the
    command, its exit status and wall time, the report's figures and, for the distributed run, the
    world's per-tick timings (``MISC_WORLD_TICK_TIMES``) and the CPU each kind of process used per tick.
    ``code``: run the misc packages of that directory (a copy of another version, for before/after)."""
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    report = work / f"{tag}-report.json"
    times = work / f"{tag}-ticks.json"
    logs = work / f"{tag}-logs"
    for f in (report, times):
        f.unlink(missing_ok=True)
    args = ["--map", str(map_spec), "--robots", str(robots), "--quiet", "--report", str(report)]
    if engine == "grid":
        args += ["--engine", "grid"]
    else:
        args += ["--world-engine", world_engine, "--timeout", f"{timeout:.0f}", "--log-dir", str(logs),
                 "--run", f"bench-{os.getpid()}-{tag}"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop(PROFILE_ENV, None)
    env[TICK_TIMES_ENV] = str(times)
    paths = [str(Path(code).resolve())] if code is not None else []
    if profile_dir is not None:
        site = work / "site"
        site.mkdir(exist_ok=True)
        (site / "sitecustomize.py").write_text(SITECUSTOMIZE)
        paths.insert(0, str(site))
        env[PROFILE_ENV] = str(profile_dir)
    if paths:
        env["PYTHONPATH"] = os.pathsep.join([*paths, *filter(None, [env.get("PYTHONPATH")])])
    cmd = module_cmd("misc_world.launch.sim", "main", *args)
    out: dict = {"command": "misc-sim " + " ".join(args[: args.index("--quiet")] +
                                                   (["--engine", "grid"] if engine == "grid" else
                                                    ["--world-engine", world_engine])),
                 "engine": engine if engine == "grid" else f"distributed/{world_engine}", "robots": robots}
    with open(work / f"{tag}-out.txt", "wb") as log:
        t0 = time.perf_counter()
        p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                             cwd=str(Path(code).resolve()) if code is not None else None)
        sampler = CpuSampler(p.pid, 0.1 if threads else 0.05, threads=threads).start() if engine != "grid" else None
        try:
            rc = p.wait(timeout=timeout + 30)
        except subprocess.TimeoutExpired:
            _stop_pid(p)
            rc = None
        finally:
            if sampler is not None:
                sampler.stop()
        wall = time.perf_counter() - t0
    out.update({"rc": rc, "wall_s": wall, "timed_out": rc is None})
    try:
        rep = json.loads(report.read_text())
    except (OSError, ValueError):
        rep = None
    if sampler is not None:
        agents = [mb for pid, mb in sampler.rss_mb.items() if sampler.kinds.get(pid) == "agent"]
        if agents:  # the largest resident set each agent process reached, averaged and the largest
            out["agent_rss_mb"] = statistics.fmean(agents)
            out["agent_rss_max_mb"] = max(agents)
            out["agents_sampled"] = len(agents)
    if rep is not None:
        out.update({"ticks": rep["ticks"], "complete": bool(rep["complete"]), "run_s": rep.get("wall_time_s"),
                    "moves": rep["total_moves"]})
    else:
        out.update({"ticks": None, "complete": False, "run_s": None})
        with contextlib.suppress(OSError):
            out["output"] = (work / f"{tag}-out.txt").read_text(errors="replace")[-2000:]
    try:
        tt = json.loads(times.read_text())
    except (OSError, ValueError):
        tt = None
    if tt is not None:
        wait, step = tt["wait"], tt["step"]
        out["wait"] = latency_stats(wait)
        out["tick"] = latency_stats([a + b for a, b in zip(wait, step, strict=True)])
        out["step"] = latency_stats(step)
        out["first_wait_s"] = wait[0] if wait else None
        out["ticks_timed"] = len(wait)
        out["clock_s"] = sum(wait) + sum(step)
        if tt.get("t0") is not None:  # the world's perf_counter is this machine's monotonic clock, as ours
            out["startup_s"] = tt["t0"] - t0
            out["shutdown_s"] = t0 + wall - tt["t1"]
        if sampler is not None and tt.get("t0") is not None and wait:
            # the middle of the run (every process up, none ending): CPU per tick and cores used
            a, b = tt["t0"], tt["t1"]
            a, b = a + 0.1 * (b - a), b - 0.1 * (b - a)
            cpu = sampler.window(a, b)
            ticks_in = len(wait) * 0.8
            out["cpu"] = {"window_s": b - a, "by_kind_s": cpu, "cores": sum(cpu.values()) / (b - a) if b > a else None,
                          "ms_per_tick": {k: 1e3 * v / ticks_in for k, v in cpu.items()}}
            if threads:
                out["cpu"]["threads_ms_per_tick"] = {f"{k}/{c}": 1e3 * v / ticks_in
                                                     for (k, c), v in sampler.window(a, b, by_thread=True).items()}
    return out


# -- the raw Zenoh ping-pong -----------------------------------------------------------------------


def _until_term(limit: float) -> threading.Event:
    stop = threading.Event()
    stop_on_signals(stop)
    threading.Timer(limit, stop.set).start()  # bounded: never outlives the benchmark for long
    return stop


def router_main(argv: Sequence[str] | None = None) -> int:
    """``ENDPOINT [PREFIX]``: a plain Zenoh router listening there until SIGTERM (at most 600 s).  With a
    ``PREFIX`` it also takes every answer of the tick skeleton (``PREFIX/act/*``, payload read in a
    callback), as the map store, which runs in the router's process, takes every robot's action."""
    import zenoh

    from misc_mapstore.zenoh_cfg import session_config

    argv = list(sys.argv[1:] if argv is None else argv)
    stop = _until_term(600.0)
    s = zenoh.open(session_config("router", listen=[argv[0]]))
    sub = s.declare_subscriber(f"{argv[1]}/act/*", lambda smp: smp.payload.to_bytes()) if len(argv) > 1 else None
    try:
        stop.wait()
    finally:
        if sub is not None:
            with contextlib.suppress(Exception):
                sub.undeclare()
        s.close()
    os._exit(0)  # the limit timer thread: no need to wait for it


def echo_main(argv: Sequence[str] | None = None) -> int:
    """``ENDPOINT PREFIX REPLY_BYTES [ID]``: answers ``PREFIX/ping/raw`` from the Zenoh callback and
    ``PREFIX/ping/queued`` from the main thread through a queue (as the world and the agents do), with
    ``REPLY_BYTES`` bytes starting with the ping's first 8.  With an ``ID`` it also plays an agent's
    part of a tick: once both ``PREFIX/obs/ID`` and ``PREFIX/tick`` of a round have arrived, its main
    thread answers on ``PREFIX/act/ID``."""
    import zenoh

    from misc_mapstore.zenoh_cfg import session_config

    argv = list(sys.argv[1:] if argv is None else argv)
    endpoint, prefix, size = argv[0], argv[1], int(argv[2])
    rid = argv[3] if len(argv) > 3 else None
    stop = _until_term(600.0)
    pad = bytes(max(0, size - 8))
    endpoints = endpoint.split(",")  # more than one: a peer linked to each (the router and the pinger)
    s = zenoh.open(session_config("client" if len(endpoints) == 1 else "peer", connect=endpoints))
    inbox: queue.Queue = queue.Queue()
    raw_key, q_key = f"{prefix}/pong/raw", f"{prefix}/pong/queued"
    subs = [s.declare_subscriber(f"{prefix}/ping/raw", lambda smp: s.put(raw_key, smp.payload.to_bytes()[:8] + pad))]
    if rid is None:
        subs.append(s.declare_subscriber(f"{prefix}/ping/queued", lambda smp: inbox.put(("q", smp.payload.to_bytes()))))
    else:
        subs.append(s.declare_subscriber(f"{prefix}/obs/{rid}", lambda smp: inbox.put(("o", smp.payload.to_bytes()))))
        subs.append(s.declare_subscriber(f"{prefix}/tick", lambda smp: inbox.put(("t", smp.payload.to_bytes()))))
    seen: dict[bytes, set[str]] = {}
    try:
        while not stop.is_set():
            try:
                kind, data = inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            if kind == "q":
                s.put(q_key, data[:8] + pad)
                continue
            tag = data[:8]
            got = seen.setdefault(tag, set())
            got.add(kind)
            if len(got) == 2:
                del seen[tag]
                s.put(f"{prefix}/act/{rid}", tag + pad)
            if len(seen) > 64:
                seen.clear()
    finally:
        for x in subs:
            with contextlib.suppress(Exception):
                x.undeclare()
        s.close()
    os._exit(0)


def _cpu_of(procs: list[subprocess.Popen], router: subprocess.Popen) -> dict[str, float] | None:
    """CPU seconds so far of the router, the echoes (together) and this process (Linux /proc)."""
    r = _proc_cpu(router.pid)
    echoes = [_proc_cpu(p.pid) for p in procs if p is not router]
    if r is None or any(e is None for e in echoes):
        return None
    t = os.times()
    return {"echo": sum(e[1] for e in echoes), "pinger": t.user + t.system, "router": r[1]}


def _start_router(work: Path | None, log, prefix: str | None = None) -> tuple[subprocess.Popen, str]:
    from misc_world.launch.sim import free_port, wait_port

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    p = subprocess.Popen(module_cmd(__name__, "router_main", endpoint, *([prefix] if prefix else [])), stdout=log,
                         stderr=subprocess.STDOUT,
                         stdin=subprocess.DEVNULL)
    if not wait_port("127.0.0.1", port, 30.0):
        _stop_pid(p, 5.0)
        raise RuntimeError("the ping-pong router did not listen")
    return p, endpoint


def _round_trips(session, got: queue.Queue, send, replies: int, n: int, warmup: int, end: float,
                 what: str) -> list[float]:
    """``send(tag)`` then wait for ``replies`` answers carrying the tag; first until the echoes answer
    at all, then ``warmup`` + ``n`` timed rounds (the timed ones returned, seconds)."""
    seq = 0
    while True:  # the echoes may still be starting
        seq += 1
        tag = seq.to_bytes(8, "big")
        send(tag)
        have = 0
        t_try = time.monotonic() + 0.3
        while have < replies and time.monotonic() < t_try:
            try:
                if got.get(timeout=0.05) == tag:
                    have += 1
            except queue.Empty:
                pass
        if have >= replies:
            break
        if time.monotonic() > end:
            raise RuntimeError(f"ping-pong ({what}): the echo never answered")
    samples: list[float] = []
    for i in range(warmup + n):
        seq += 1
        tag = seq.to_bytes(8, "big")
        t0 = time.perf_counter()
        send(tag)
        have = 0
        while have < replies:
            try:
                r = got.get(timeout=max(0.01, min(2.0, end - time.monotonic())))
            except queue.Empty:
                raise RuntimeError(f"ping-pong ({what}): no answer to round {seq}") from None
            if r == tag:
                have += 1
        if i >= warmup:
            samples.append(time.perf_counter() - t0)
    return samples


def zenoh_pingpong(request_bytes: int, reply_bytes: int, n: int = 1000, *, warmup: int = 50,
                   work: Path | None = None, timeout: float = 60.0, fanout: Sequence[int] = (),
                   skeleton_cpu_for: int | None = None, direct: Sequence[int] = ()) -> dict:
    """Round trips through a Zenoh router on 127.0.0.1 (a router process, echo processes, this one):

    - ``raw``: one echo answers in its Zenoh callback;
    - ``queued``: it answers from its main thread (a queue in between, as in the world and the agents);
    - ``fanout[K]`` for each K in ``fanout``: a tick's messages without the planner: K echo
      processes, this side puts one ``obs`` per echo then one ``tick`` (the world's order), each echo
      answers from its main thread once it has both (one put: the action, which carries the delta),
      the router's process takes every answer too (as the map store there takes every action), and a
      round ends with the K-th answer;
    - ``direct[K]`` for each K in ``direct``: the same skeleton with direct links: this side and the K
      echoes are Zenoh peers (gossip off), this side listening on a 127.0.0.1 port of its own, every echo
      connected to it and to the router (whose process still takes every answer), so the observations,
      the tick and the answers need not pass the router.

    This side always waits in its main thread.  Statistics in seconds (``latency_stats``)."""
    import zenoh

    from misc_mapstore.zenoh_cfg import session_config

    prefix = f"misc-bench/pingpong/{os.getpid()}"
    log = open(Path(work) / "pingpong.log", "ab") if work is not None else subprocess.DEVNULL  # noqa: SIM115
    procs: list[subprocess.Popen] = []
    out: dict = {"request_bytes": request_bytes, "reply_bytes": reply_bytes, "n": n, "fanout": {}}
    session = None
    subs: list = []
    end = time.monotonic() + timeout
    try:
        router, endpoint = _start_router(work, log, prefix)
        procs.append(router)
        procs.append(subprocess.Popen(module_cmd(__name__, "echo_main", endpoint, prefix, reply_bytes),
                                      stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL))
        session = zenoh.open(session_config("client", connect=[endpoint]))
        got: queue.Queue = queue.Queue()
        cb = lambda smp: got.put(smp.payload.to_bytes()[:8])  # noqa: E731
        subs = [session.declare_subscriber(f"{prefix}/pong/*", cb), session.declare_subscriber(f"{prefix}/act/*", cb)]
        pad = bytes(max(0, request_bytes - 8))
        for mode in ("raw", "queued"):
            key = f"{prefix}/ping/{mode}"
            out[mode] = latency_stats(_round_trips(session, got, lambda tag, key=key: session.put(key, tag + pad),
                                                   1, n, warmup, end, mode))
        _stop_pid(procs.pop(), 5.0)
        # the tick's pattern: obs to each, then the tick to all (obs + tick together = request_bytes)
        obs_pad, tick_pad = bytes(max(0, request_bytes // 3 - 8)), bytes(max(0, request_bytes - request_bytes // 3 - 8))
        started = 0
        for k in sorted(set(fanout)):
            while started < k:
                started += 1
                procs.append(subprocess.Popen(module_cmd(__name__, "echo_main", endpoint, prefix, reply_bytes,
                                                         str(started)), stdout=log, stderr=subprocess.STDOUT,
                                              stdin=subprocess.DEVNULL))

            def send(tag: bytes, k: int = k) -> None:
                for i in range(1, k + 1):
                    session.put(f"{prefix}/obs/{i}", tag + obs_pad)
                session.put(f"{prefix}/tick", tag + tick_pad)

            # echoes beyond k do not exist yet; every echo up to ``started`` answers
            _round_trips(session, got, send, k, 0, warmup // 2 or 1, end + 30.0 * k, f"fan-out {k}")
            rounds = max(10, n // 2)
            cpu0 = _cpu_of(procs, router)
            samples = _round_trips(session, got, send, k, rounds, 0, end + 30.0 * k, f"fan-out {k}")
            cpu1 = _cpu_of(procs, router)
            out["fanout"][k] = latency_stats(samples)
            if cpu0 and cpu1 and k == skeleton_cpu_for:
                out["skeleton_cpu"] = {w: 1e3 * (cpu1[w] - cpu0[w]) / rounds for w in cpu0}
        if direct:
            for p in procs[1:]:  # the routed echoes would answer the same keys
                _stop_pid(p, 5.0)
            del procs[1:]
            out["direct"], cpu = _direct_skeleton(endpoint, prefix, sorted(set(direct)), max(10, n // 2),
                                                  warmup // 2 or 1, request_bytes, reply_bytes, log, procs, router,
                                                  end, skeleton_cpu_for)
            if cpu:
                out["direct_cpu"] = cpu
    finally:
        for x in subs:
            with contextlib.suppress(Exception):
                x.undeclare()
        if session is not None:
            session.close()
        for p in reversed(procs):
            _stop_pid(p, 5.0)
        if log is not subprocess.DEVNULL:
            log.close()
    return out


def _direct_skeleton(router_endpoint: str, prefix: str, ks: list[int], rounds: int, warmup: int,
                     request_bytes: int, reply_bytes: int, log, procs: list[subprocess.Popen],
                     router: subprocess.Popen, end: float, cpu_for: int | None) -> tuple[dict, dict | None]:
    """``zenoh_pingpong``'s ``direct`` skeletons (its docstring); the echoes started are appended to
    ``procs`` (the caller stops them).  Returns the statistics per K and the CPU per round for ``cpu_for``."""
    import zenoh

    from misc_mapstore.zenoh_cfg import session_config
    from misc_world.launch.sim import free_port

    mine = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(session_config("peer", listen=[mine], connect=[router_endpoint]))
    got: queue.Queue = queue.Queue()
    sub = session.declare_subscriber(f"{prefix}/act/*", lambda smp: got.put(smp.payload.to_bytes()[:8]))
    obs_pad, tick_pad = bytes(max(0, request_bytes // 3 - 8)), bytes(max(0, request_bytes - request_bytes // 3 - 8))
    stats: dict = {}
    cpu = None
    started = 0
    try:
        for k in ks:
            while started < k:
                started += 1
                procs.append(subprocess.Popen(module_cmd(__name__, "echo_main", f"{router_endpoint},{mine}", prefix,
                                                         reply_bytes, str(started)), stdout=log,
                                              stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL))

            def send(tag: bytes, k: int = k) -> None:
                for i in range(1, k + 1):
                    session.put(f"{prefix}/obs/{i}", tag + obs_pad)
                session.put(f"{prefix}/tick", tag + tick_pad)

            _round_trips(session, got, send, k, 0, warmup, end + 30.0 * k, f"direct fan-out {k}")
            cpu0 = _cpu_of(procs, router)
            stats[k] = latency_stats(_round_trips(session, got, send, k, rounds, 0, end + 30.0 * k,
                                                  f"direct fan-out {k}"))
            cpu1 = _cpu_of(procs, router)
            if cpu0 and cpu1 and k == cpu_for:
                cpu = {w: 1e3 * (cpu1[w] - cpu0[w]) / rounds for w in cpu0}
    finally:
        with contextlib.suppress(Exception):
            sub.undeclare()
        session.close()
    return stats, cpu


# -- profiles --------------------------------------------------------------------------------------

# (label, predicate over a pstats key (file, line, name)) -- cumulative time of these entry points
CATEGORIES: tuple[tuple[str, tuple[tuple[str, str], ...]], ...] = (
    ("waiting (queue / condition / sleep)", (("queue.py", "get"), ("threading.py", "wait"),
                                             ("~", "<built-in method time.sleep>"))),
    ("planner (Planner.step)", (("misc_agent/planner/planner.py", "step"),)),
    ("map replica (apply_up_to, publish)", (("misc_mapstore/replica.py", "apply_up_to"),
                                            ("misc_mapstore/replica.py", "publish"))),
    ("message encode / decode (wire, msgpack)", (("misc_mapstore/protocol/codec.py", "encode"),
                                                 ("misc_mapstore/protocol/codec.py", "decode"))),
    ("Zenoh calls (put, get, info)", (("~", "<method 'put' of"), ("~", "<method 'get' of"),
                                      ("~", "<method 'routers_zid' of"), ("~", "<method 'peers_zid' of"))),
    ("world step (WorldCore.step)", (("misc_world/core/world.py", "step"),)),
)


def _matches(key: tuple, rule: tuple[str, str]) -> bool:
    file, _, name = key
    where, what = rule
    if where == "~":
        return file == "~" and name.startswith(what)
    return file.replace(os.sep, "/").endswith(where) and name == what


def profile_split(stats: pstats.Stats, total: float) -> list[tuple[str, float, float]]:
    """(category, seconds, share of ``total``) by the cumulative time of the categories' entry points
    (the first match on a call path only: a Zenoh put inside a publish counts once, in the replica)."""
    raw = stats.stats  # key -> (cc, nc, tt, ct, callers)
    out = []
    for label, rules in CATEGORIES:
        keys = [k for k in raw if any(_matches(k, r) for r in rules)]
        ct = sum(raw[k][3] for k in keys)
        # subtract calls made from inside another key of the same category (recursion, nesting)
        for k in keys:
            for caller, v in raw[k][4].items():
                if caller in keys:
                    ct -= v[3]
        out.append((label, ct, ct / total if total else 0.0))
    return out


def load_profiles(directory: Path) -> dict[str, pstats.Stats]:
    """``role-pid.prof`` files merged per role kind: sim, world, mapstore, agent (all agents)."""
    by_kind: dict[str, list[str]] = {}
    for f in sorted(Path(directory).glob("*.prof")):
        role = f.name.rsplit("-", 1)[0]
        kind = "agent" if role.startswith("agent-") else role
        by_kind.setdefault(kind, []).append(str(f))
    out = {}
    for kind, files in by_kind.items():
        st, used = None, []
        for f in files:
            try:
                if st is None:
                    st = pstats.Stats(f, stream=io.StringIO())
                else:
                    st.add(f)
            except (OSError, EOFError, ValueError, TypeError):
                continue  # a process killed while writing its profile
            used.append(f)
        if st is not None:
            st.files = used  # type: ignore[attr-defined]
            out[kind] = st
    return out


def main_total(st: pstats.Stats) -> float:
    """The profiled main thread's time: the cumulative time of its outermost frame, or the time of every
    function together where that is more.  A process started with ``python -c`` (the world) has no frame
    without a caller but ``threading._shutdown``'s: its ``<module>`` is called by ``exec``, which the
    imports call too; before, its total was that (0.00 s) and its shares 80,000%."""
    return max(max((v[3] for v in st.stats.values() if not v[4]), default=0.0), st.total_tt)


# -- the command -----------------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    ap = Parser(prog="misc-bench distributed", description="The distributed system against the in-process "
                 "engine: wall-time ratio, tick latency against a raw Zenoh ping-pong, K agents on an open map.")
    ap.add_argument("--map", default="paper", help="map of the ratio and latency runs (default paper)")
    ap.add_argument("--robots", type=int, default=3, help="robots of those runs (default 3)")
    ap.add_argument("--engines", default="grid,physics", help="world engines of the distributed runs "
                    "(default grid,physics)")
    ap.add_argument("--scale", default=DEFAULT_SCALE, help=f"agent counts on the open map (default {DEFAULT_SCALE}; "
                    "'none' to skip)")
    ap.add_argument("--scale-size", type=int, default=60, help="side of the open map (default 60)")
    ap.add_argument("--big-k", type=int, default=64, help="agent processes of the many-robots run (0: skip; "
                    "default 64)")
    ap.add_argument("--big-k-cells", type=int, default=300, help="free cells per robot of that run's open map "
                    "(default 300: a 139 x 139 map for 64 robots)")
    ap.add_argument("--pings", type=int, default=1000, help="ping-pong round trips per mode (default 1000)")
    ap.add_argument("--repeat", type=int, default=1, help="in-process runs per figure (median; default 1)")
    ap.add_argument("--timeout", type=float, default=300.0, help="limit of one misc-sim run, s (default 300)")
    ap.add_argument("--profile", action="store_true", help="also profile a distributed run (cProfile in "
                    "every process)")
    ap.add_argument("--profile-top", type=int, default=12, help="functions listed per process kind (default 12)")
    ap.add_argument("--quick", action="store_true", help="small and fast: grid engine only, K = 1,2 on a 20 x 20 "
                    "map, 300 pings, no direct-link skeleton")
    ap.add_argument("--code", metavar="DIR", type=Path, default=None, help="run the distributed system from the "
                    "misc_* packages in DIR (a copy of another version: before/after comparisons; in-process figures "
                    "stay this checkout's)")
    ap.add_argument("--keep", metavar="DIR", default=None, help="keep reports, tick timings, logs and profiles here")
    ap.add_argument("--json", metavar="FILE", help="also write every figure as JSON")
    return ap


def cmd_distributed(rest: Sequence[str]) -> int:
    args = _parser().parse_args(list(rest))
    if args.quick:
        args.engines = "grid" if "--engines" not in rest else args.engines
        args.scale = QUICK_SCALE if "--scale" not in rest else args.scale
        args.scale_size = 20 if "--scale-size" not in rest else args.scale_size
        args.pings = 300 if "--pings" not in rest else args.pings
        args.big_k = 2 if "--big-k" not in rest else args.big_k
        args.big_k_cells = 50 if "--big-k-cells" not in rest else args.big_k_cells
    if args.big_k < 0 or args.big_k_cells < 4:
        raise BenchError("--big-k must be at least 0 (0: skip), --big-k-cells at least 4")
    if args.code is not None and not (args.code / "misc_world" / "launch" / "sim.py").is_file():
        raise BenchError(f"--code {args.code}: no misc_world/launch/sim.py there")
    engines = [e.strip() for e in args.engines.split(",") if e.strip()]
    if not engines or any(e not in ("grid", "physics") for e in engines):
        raise BenchError(f"--engines: use grid and/or physics, got {args.engines!r}")
    scale = [] if args.scale.strip().lower() in ("none", "0", "") else int_list(args.scale, "--scale")
    if args.robots < 1 or args.pings < 10 or args.repeat < 1 or args.scale_size < 4 or args.timeout <= 0:
        raise BenchError("--robots and --repeat must be at least 1, --pings at least 10, --scale-size at least 4, "
                         "--timeout positive")
    console = make_console()
    command = command_line("distributed", rest)
    prov = header(console, command)
    tmp = None
    if args.keep:
        work = Path(args.keep)
        work.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="misc-bench-distributed-")
        work = Path(tmp.name)
    payload: dict = {"command": command, "provenance": prov}
    failed = False
    try:
        failed |= _ratio_and_latency(console, command, args, engines, scale, work, payload)
        if scale:
            failed |= _scale(console, command, args, scale, work, payload)
        if args.big_k:
            failed |= _big_k(console, command, args, work, payload)
        if args.profile:
            failed |= _thread_split(console, command, args, work, payload)
            failed |= _profile(console, command, args, work, payload)
    finally:
        if tmp is not None:
            tmp.cleanup()
    payload["figures"] = figures(payload)
    if args.json:
        Path(args.json).write_text(json.dumps(payload, indent=1, default=str) + "\n")
    return 1 if failed else 0


FIGURES_SCHEMA = "misc-bench-distributed-figures/1"


def _stat_figures(out: dict, prefix: str, st: dict | None) -> None:
    """``prefix.n``, ``.mean_ms``, ``.median_ms``, ``.p95_ms``, ``.max_ms`` of a ``latency_stats`` dict."""
    if not st or not st.get("n"):
        return
    out[f"{prefix}.n"] = st["n"]
    for k in ("mean", "median", "p95", "max"):
        if st.get(k) is not None:
            out[f"{prefix}.{k}_ms"] = 1e3 * st[k]


def _run_figures(out: dict, prefix: str, r: dict | None) -> None:
    """One misc-sim run: complete, ticks, run and command seconds, tick statistics, CPU per tick."""
    if not r:
        return
    out[f"{prefix}.complete"] = bool(r.get("complete")) and r.get("rc") == 0
    for k in ("ticks", "moves"):
        if r.get(k) is not None:
            out[f"{prefix}.{k}"] = r[k]
    if r.get("run_s") is not None:
        out[f"{prefix}.run_s"] = r["run_s"]
    out[f"{prefix}.command_s"] = r.get("wall_s")
    for k in ("startup_s", "shutdown_s"):
        if r.get(k) is not None:
            out[f"{prefix}.{k}"] = r[k]
    _stat_figures(out, f"{prefix}.tick", r.get("tick"))
    _stat_figures(out, f"{prefix}.wait", r.get("wait"))
    _stat_figures(out, f"{prefix}.step", r.get("step"))
    cpu = (r.get("cpu") or {}).get("ms_per_tick")
    if cpu:
        out[f"{prefix}.cpu_ms_per_tick"] = sum(cpu.values())
        for kind, v in cpu.items():
            out[f"{prefix}.cpu_ms_per_tick.{kind}"] = v
        if (r.get("cpu") or {}).get("cores") is not None:
            out[f"{prefix}.cores"] = r["cpu"]["cores"]
    for k in ("agent_rss_mb", "agent_rss_max_mb"):
        if r.get(k) is not None:
            out[f"{prefix}.{k}"] = r[k]


def figures(payload: dict) -> dict:
    """Every figure the tables print, under stable flat names (``figures`` in the JSON), for comparing
    versions: ``ratio.*`` (the ratios of the issue's targets), ``pingpong.raw.*``, ``pingpong.queued.*``,
    ``skeleton.k<K>.*`` (milliseconds), ``message.*_bytes``, ``inprocess.*``, ``command_grid.*``,
    ``distributed.<engine>.*`` (the map's run: ``tick.mean_ms`` / ``median_ms`` / ``p95_ms``,
    ``cpu_ms_per_tick``, ``run_s``, ``command_s`` ...), ``scale.k<K>.*`` (the same per K on the open map),
    ``threads.*``, ``profile.*``."""
    out: dict = {"schema": FIGURES_SCHEMA}
    sizes = payload.get("message_sizes") or {}
    for k, v in sizes.items():
        if isinstance(v, (int, float)):
            out[f"message.{k}_bytes"] = v
    pp = payload.get("pingpong") or {}
    _stat_figures(out, "pingpong.raw", pp.get("raw"))
    _stat_figures(out, "pingpong.queued", pp.get("queued"))
    for k, st in sorted((pp.get("fanout") or {}).items(), key=lambda kv: int(kv[0])):
        _stat_figures(out, f"skeleton.k{k}", st)
    for w, v in (pp.get("skeleton_cpu") or {}).items():
        out[f"skeleton.cpu_ms_per_tick.{w}"] = v
    if pp.get("skeleton_cpu"):
        out["skeleton.cpu_ms_per_tick"] = sum(pp["skeleton_cpu"].values())
    for k, st in sorted((pp.get("direct") or {}).items(), key=lambda kv: int(kv[0])):
        _stat_figures(out, f"skeleton_direct.k{k}", st)
        sk = out.get(f"skeleton.k{k}.mean_ms")
        if sk and st.get("mean"):
            out[f"ratio.skeleton_direct.k{k}.over_skeleton"] = 1e3 * st["mean"] / sk
    for w, v in (pp.get("direct_cpu") or {}).items():
        out[f"skeleton_direct.cpu_ms_per_tick.{w}"] = v
    if pp.get("direct_cpu"):
        out["skeleton_direct.cpu_ms_per_tick"] = sum(pp["direct_cpu"].values())
    for name in ("inprocess", "inprocess_physics"):
        ip = payload.get(name)
        if ip:
            out[f"{name}.complete"] = ip.get("complete")
            out[f"{name}.ticks"] = ip.get("ticks")
            out[f"{name}.run_s"] = ip.get("wall_s")
            if ip.get("tick_s") is not None:
                out[f"{name}.tick.mean_ms"] = 1e3 * ip["tick_s"]
    _run_figures(out, "command_grid", payload.get("command_grid"))
    for e, r in (payload.get("distributed") or {}).items():
        _run_figures(out, f"distributed.{e}", r)
    scale = payload.get("scale") or {}
    if scale:
        out["scale.size"] = scale.get("size")
    for r in scale.get("rows", ()):
        k = r.get("robots")
        _run_figures(out, f"scale.k{k}", r)
        ip = r.get("inprocess") or {}
        if ip.get("wall_s") is not None:
            out[f"scale.k{k}.inprocess_s"] = ip["wall_s"]
    bk = payload.get("big_k") or {}
    if bk:
        out["big_k.size"] = bk.get("size")
        _run_figures(out, f"big_k.k{(bk.get('run') or {}).get('robots')}", bk.get("run"))
    _run_figures(out, "threads", payload.get("threads"))
    _run_figures(out, "profile", (payload.get("profile") or {}).get("run"))
    # the targets, from figures of this same invocation
    raw = out.get("pingpong.raw.mean_ms")
    for e in (payload.get("distributed") or {}):
        t = out.get(f"distributed.{e}.tick.mean_ms")
        if t is not None and raw:
            out[f"ratio.distributed.{e}.tick_over_pingpong"] = t / raw
    for r in scale.get("rows", ()):
        k = r.get("robots")
        t, sk = out.get(f"scale.k{k}.tick.mean_ms"), out.get(f"skeleton.k{k}.mean_ms")
        if t is not None and sk:
            out[f"ratio.scale.k{k}.tick_over_skeleton"] = t / sk
    c4, c16 = out.get("scale.k4.cpu_ms_per_tick"), out.get("scale.k16.cpu_ms_per_tick")
    if c4 and c16:
        out["ratio.scale.cpu_k16_over_k4"] = c16 / c4
    return out


def _run_ok(r: dict) -> bool:
    return bool(r.get("complete")) and r.get("rc") == 0


def _ratio_and_latency(console, command: str, args, engines: list[str], scale: list[int], work: Path,
                       payload: dict) -> bool:
    m, k = args.map, args.robots
    sizes = message_sizes(m, k)
    inproc = inprocess_run(m, k, "grid", args.repeat)
    inproc_phys = inprocess_run(m, k, "physics", args.repeat) if "physics" in engines else None
    cmd_grid = sim_run(m, k, engine="grid", work=work, tag="grid-cmd", timeout=args.timeout)
    dist = {e: sim_run(m, k, world_engine=e, work=work, tag=f"dist-{e}", timeout=args.timeout, code=args.code)
            for e in engines}
    fan = sorted({k, *scale})
    # the direct-link skeleton (misc-sim --direct-links) not with --quick: it doubled the quick run's time
    pp = zenoh_pingpong(sizes["request"], sizes["reply"], args.pings, work=work, fanout=fan, skeleton_cpu_for=k,
                        direct=() if args.quick else sorted({k, max(fan)}))
    payload.update({"message_sizes": sizes, "inprocess": inproc, "inprocess_physics": inproc_phys,
                    "command_grid": cmd_grid, "distributed": dist, "pingpong": pp})

    t = Table(title=f"Wall time: distributed (misc-sim, {k} agent processes over Zenoh) against the in-process "
              f"grid engine, {m}, {k} robots")
    for c in ("run", "complete", "ticks", "run s", "ms / tick", "ratio (run)", "command s", "ratio (command)"):
        t.add_column(c, justify="left" if c in ("run", "complete") else "right")
    ref_cmd = cmd_grid["wall_s"] if _run_ok(cmd_grid) else None
    t.add_row("in-process grid (inprocess.run)", "yes" if inproc["complete"] else "NO", f"{inproc['ticks']:,}",
              _s(inproc["wall_s"], 3), _ms(inproc["tick_s"]), "1.00x", "-", "-")
    t.add_row("misc-sim --engine grid", "yes" if cmd_grid.get("complete") else "NO", f"{cmd_grid.get('ticks') or 0:,}",
              "-", "-", "-", _s(cmd_grid["wall_s"]), "1.00x" if ref_cmd else "-")
    if inproc_phys is not None:
        t.add_row("in-process physics (inprocess.run + PhysicsWorld)", "yes" if inproc_phys["complete"] else "NO",
                  f"{inproc_phys['ticks']:,}", _s(inproc_phys["wall_s"], 3), _ms(inproc_phys["tick_s"]),
                  _ratio(inproc_phys["wall_s"], inproc["wall_s"]), "-", "-")
    failed = not _run_ok(cmd_grid)
    for e, r in dist.items():
        ok = _run_ok(r)
        failed |= not ok
        status = "yes" if r.get("complete") else ("[red]TIMED OUT[/red]" if r["timed_out"] else "[red]NO[/red]")
        ticks = r.get("ticks") or 0
        t.add_row(f"misc-sim --world-engine {e}", status, f"{ticks:,}", _s(r.get("run_s"), 3),
                  _ms(r["run_s"] / ticks if r.get("run_s") and ticks else None),
                  _ratio(r.get("run_s"), inproc["wall_s"]), _s(r["wall_s"]), _ratio(r["wall_s"], ref_cmd))
        if e == "physics" and inproc_phys is not None and r.get("run_s"):
            t.add_row("  (against in-process physics)", "", "", "", "", _ratio(r["run_s"], inproc_phys["wall_s"]),
                      "", "")
    show_table(console, t, command, "'run s': the world's clock from the start (every robot joined) to the last tick, "
          "against inprocess.run on the same map and starts; 'command s': the whole misc-sim command (process "
          "start-up, joining, the run, the report, stopping) against misc-sim --engine grid")

    lt = Table(title=f"Tick latency of the lockstep world ({m}, {k} agents) against a raw Zenoh ping-pong "
               f"({sizes['request']} B out, {sizes['reply']} B back, through a router on 127.0.0.1)")
    for c in ("what", "n", "mean ms", "median ms", "p95 ms", "max ms", "mean / ping-pong"):
        lt.add_column(c, justify="left" if c == "what" else "right")
    floor = pp["raw"]["mean"]

    def row(name: str, st: dict | None) -> None:
        if st is None or not st.get("n"):
            lt.add_row(name, "0", "-", "-", "-", "-", "-")
            return
        lt.add_row(name, f"{st['n']:,}", _ms(st["mean"]), _ms(st["median"]), _ms(st["p95"]), _ms(st["max"]),
                   _ratio(st["mean"], floor))

    row("Zenoh ping-pong, answered in the callback (raw)", pp["raw"])
    row("Zenoh ping-pong, answered from the main thread", pp["queued"])
    row(f"Zenoh tick skeleton: {k} echo processes (obs each, then tick; one answer each from main threads, "
        "taken by the router's process too)",
        pp["fanout"].get(k))
    row(f"the same skeleton with direct links: {k} echoes and this process as Zenoh peers, each echo linked to "
        "this process and to the router", (pp.get("direct") or {}).get(k))
    for e, r in dist.items():
        row(f"world tick, {e} engine: observations out -> last action in", r.get("wait"))
        row(f"world tick, {e} engine: with the step (whole tick)", r.get("tick"))
    row("in-process grid engine, one tick (mean only)", {"n": inproc["ticks"], "mean": inproc["tick_s"],
                                                         "median": None, "p95": None, "max": None})
    show_table(console, lt, command, "world ticks measured by the world process (MISC_WORLD_TICK_TIMES, every tick of "
          "the run; the first tick includes the replicas' first sync); ping-pong: router, echo and this process, "
          f"{pp['n']} round trips after a warm-up")

    ct = Table(title=f"CPU per tick by process ({m}, {k} agents; every thread, from /proc, the middle 80% of the run)")
    kinds = ("agent", "world", "mapstore", "sim")
    for c in ("run", *[f"{x} ms" for x in kinds], "total ms", "cores used", "tick ms"):
        ct.add_column(c, justify="left" if c == "run" else "right")
    for e, r in dist.items():
        cpu = r.get("cpu") or {}
        per = cpu.get("ms_per_tick") or {}
        ct.add_row(f"misc-sim --world-engine {e}", *[f"{per[x]:.3f}" if x in per else "-" for x in kinds],
                   f"{sum(per.values()):.3f}" if per else "-", _s(cpu.get("cores")),
                   _ms((r.get("tick") or {}).get("mean")))
    skel = (pp.get("fanout") or {}).get(k)
    if pp.get("skeleton_cpu"):
        sc = pp["skeleton_cpu"]
        ct.add_row(f"Zenoh tick skeleton, {k} echoes", f"{sc['echo']:.3f}", f"{sc['pinger']:.3f}", f"{sc['router']:.3f}",
                   "-", f"{sum(sc.values()):.3f}", "-", _ms(skel.get("mean") if skel else None))
    if pp.get("direct_cpu"):
        sc, dk = pp["direct_cpu"], (pp.get("direct") or {}).get(k)
        ct.add_row(f"the same, direct links (peers), {k} echoes", f"{sc['echo']:.3f}", f"{sc['pinger']:.3f}",
                   f"{sc['router']:.3f}", "-", f"{sum(sc.values()):.3f}", "-", _ms(dk.get("mean") if dk else None))
    show_table(console, ct, command, f"agent: all {k} agent processes together; on this machine's {os.cpu_count()} cores, "
          "shared with whatever else runs")
    return failed


def _scale(console, command: str, args, scale: list[int], work: Path, payload: dict) -> bool:
    n = args.scale_size
    path = write_open_map(n, n, work)
    rows = []
    failed = False
    t = Table(title=f"K agent processes on an open {n} x {n} map (misc-sim --world-engine grid)")
    skeleton = (payload.get("pingpong") or {}).get("fanout", {})
    direct = (payload.get("pingpong") or {}).get("direct", {})
    for c in ("K", "complete", "ticks", "tick mean ms", "median ms", "p95 ms", "Zenoh skeleton ms", "direct ms", "run s",
              "command s", "in-process s", "run / in-process", "robot-ticks/s", "CPU ms / tick"):
        t.add_column(c, justify="left" if c == "complete" else "right")
    for k in scale:
        r = sim_run(str(path), k, world_engine="grid", work=work, tag=f"scale-{k}", timeout=args.timeout,
                    code=args.code)
        ip = inprocess_run(str(path), k, "grid", args.repeat)
        r["inprocess"] = ip
        rows.append(r)
        failed |= not _run_ok(r)
        tk = r.get("tick") or {}
        ticks = r.get("ticks") or 0
        status = "yes" if r.get("complete") else ("[red]TIMED OUT[/red]" if r["timed_out"] else "[red]NO[/red]")
        cpu = (r.get("cpu") or {}).get("ms_per_tick")
        t.add_row(str(k), status, f"{ticks:,}", _ms(tk.get("mean")), _ms(tk.get("median")), _ms(tk.get("p95")),
                  _ms((skeleton.get(k) or {}).get("mean")), _ms((direct.get(k) or {}).get("mean")), _s(r.get("run_s")), _s(r["wall_s"]), _s(ip["wall_s"], 3),
                  _ratio(r.get("run_s"), ip["wall_s"]), f"{k * ticks / r['run_s']:,.0f}" if r.get("run_s") else "-",
                  f"{sum(cpu.values()):.2f}" if cpu else "-")
    payload["scale"] = {"size": n, "rows": rows}
    show_table(console, t, command, "tick: observations out until the step after the last action is done, measured by "
          "the world; 'Zenoh skeleton': the same messages with K echo processes and no planner (mean); 'direct': "
          "that skeleton with the echoes and the pinger as peers linked directly (not every K); 'run s': "
          "the world's clock; 'command s': the whole misc-sim command; 'CPU ms / tick': every process of the run "
          "(all threads, /proc) in the middle of the run")
    return failed


def _big_k(console, command: str, args, work: Path, payload: dict) -> bool:
    """K agent processes (``--big-k``) on an open map with ``--big-k-cells`` cells per robot: does the
    run complete, at what tick, CPU and memory per agent."""
    k = args.big_k
    n = max(4, math.ceil(math.sqrt(k * args.big_k_cells)))
    path = write_open_map(n, n, work)
    r = sim_run(str(path), k, world_engine="grid", work=work, tag=f"big-{k}", timeout=max(args.timeout, 1200.0),
                code=args.code)
    payload["big_k"] = {"size": n, "run": r}
    t = Table(title=f"{k} agent processes on an open {n} x {n} map ({n * n // k} cells per robot; misc-sim "
              "--world-engine grid)")
    for c in ("K", "complete", "ticks", "tick mean ms", "median ms", "p95 ms", "run s", "command s",
              "CPU ms / tick", "agent RSS MiB (mean / max)"):
        t.add_column(c, justify="left" if c == "complete" else "right")
    tk = r.get("tick") or {}
    cpu = (r.get("cpu") or {}).get("ms_per_tick")
    status = "yes" if r.get("complete") else ("[red]TIMED OUT[/red]" if r["timed_out"] else "[red]NO[/red]")
    t.add_row(str(k), status, f"{r.get('ticks') or 0:,}", _ms(tk.get("mean")), _ms(tk.get("median")),
              _ms(tk.get("p95")), _s(r.get("run_s")), _s(r["wall_s"]), f"{sum(cpu.values()):.2f}" if cpu else "-",
              f"{r['agent_rss_mb']:.0f} / {r['agent_rss_max_mb']:.0f}" if r.get("agent_rss_mb") else "-")
    show_table(console, t, command, "RSS: the largest resident set each agent process reached (/proc VmRSS), "
               "their mean and the largest; the machine's memory bounds K at about its size / RSS")
    return not _run_ok(r)


def _thread_split(console, command: str, args, work: Path, payload: dict) -> bool:
    """A distributed run (no profiler) with every thread's CPU sampled: where the CPU of a tick goes."""
    r = sim_run(args.map, args.robots, world_engine="grid", work=work, tag="threads", threads=True,
                timeout=args.timeout, code=args.code)
    per = (r.get("cpu") or {}).get("threads_ms_per_tick") or {}
    kinds = [k for k in ("agent", "world", "mapstore", "sim") if any(x.startswith(k + "/") for x in per)]
    t = Table(title=f"CPU of one distributed tick by process and thread (misc-sim --map {args.map} --robots "
              f"{args.robots} --world-engine grid, no profiler, /proc), ms per tick")
    t.add_column("threads")
    for k in kinds:
        t.add_column(k + (f" (x{args.robots})" if k == "agent" else ""), justify="right")
    t.add_column("all", justify="right")
    for c in THREAD_CLASSES:
        vals = [per.get(f"{k}/{c}", 0.0) for k in kinds]
        t.add_row(c, *[f"{v:.3f}" for v in vals], f"{sum(vals):.3f}")
    tot = [sum(per.get(f"{k}/{c}", 0.0) for c in THREAD_CLASSES) for k in kinds]
    t.add_row("all threads", *[f"{v:.3f}" for v in tot], f"{sum(tot):.3f}")
    tk = r.get("tick") or {}
    show_table(console, t, command, f"tick mean {_ms(tk.get('mean'))} ms in that run; the in-process engine's whole tick "
          "(3 planners, engine, recorder) is in the latency table above; the planner is part of the agents' main "
          "threads")
    payload["threads"] = r
    return not _run_ok(r)


def _profile(console, command: str, args, work: Path, payload: dict) -> bool:
    prof_dir = work / "profiles"
    prof_dir.mkdir(parents=True, exist_ok=True)
    for f in prof_dir.glob("*.prof"):
        f.unlink()
    r = sim_run(args.map, args.robots, world_engine="grid", work=work, tag="profiled", profile_dir=prof_dir,
                timeout=args.timeout, code=args.code)
    profiles = load_profiles(prof_dir)
    split_rows = {}
    t = Table(title=f"Where a distributed tick's time goes (misc-sim --map {args.map} --robots {args.robots} "
              "--world-engine grid, every process under cProfile, main threads)")
    kinds = [x for x in ("world", "agent", "mapstore") if x in profiles]
    t.add_column("category (cumulative time)")
    for kind in kinds:
        n = len(profiles[kind].files)  # type: ignore[attr-defined]
        t.add_column(kind + (f" (x{n})" if n > 1 else ""), justify="right")
    totals = {kind: main_total(profiles[kind]) for kind in kinds}
    splits = {kind: profile_split(profiles[kind], totals[kind]) for kind in kinds}
    for i, (label, _) in enumerate(CATEGORIES):
        t.add_row(label, *[f"{splits[k][i][1]:.2f} s  {100 * splits[k][i][2]:4.1f}%" for k in kinds])
    t.add_row("main thread total", *[f"{totals[k]:.2f} s" for k in kinds])
    for kind in kinds:
        split_rows[kind] = {"total_s": totals[kind], "split": [(a, b) for a, b, _ in splits[kind]]}
    tk = r.get("tick") or {}
    show_table(console, t, command, f"profiled run: {r.get('ticks')} ticks, tick mean {_ms(tk.get('mean'))} ms under "
          "cProfile (times inflated, Python code most); shares of each process kind's main thread, all agents "
          "together; categories are cumulative times of entry points and may nest (a put inside publish counts "
          "in both)")
    for kind in kinds:
        buf = io.StringIO()
        st = profiles[kind]
        st.stream = buf
        st.sort_stats("tottime").print_stats(args.profile_top)
        console.print(f"{kind}: top {args.profile_top} functions by own time (cProfile, {command}):", style="bold")
        console.print(trim_pstats(buf.getvalue()), markup=False, highlight=False)
    payload["profile"] = {"run": r, "split": split_rows}
    return not _run_ok(r)


# -- viewer ----------------------------------------------------------------------------------------


def cmd_viewer(rest: Sequence[str]) -> int:
    from misc_world.bench import viewer

    console = make_console()

    def announce() -> None:  # once the options are good: --help and a bad option are their own lines alone
        header(console, command_line("viewer", rest))
        sys.stdout.flush()

    return int(viewer.main(["viewer", *rest], announce=announce) or 0)


# -- main ------------------------------------------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> int:
    """``main(["distributed", *options])`` or ``main(["viewer", *options])``."""
    from misc_world.floorplan.errors import MapError

    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("distributed", "viewer"):
        print("usage: misc-bench distributed|viewer [options]", file=sys.stderr)
        return 2
    try:
        if argv[0] == "viewer":
            return cmd_viewer(argv[1:])
        return cmd_distributed(argv[1:])
    except (BenchError, MapError) as e:
        print(error_line(argv[0], e), file=sys.stderr)
        return 2
    except SystemExit as e:  # --help
        return int(e.code or 0) if isinstance(e.code, int) else 0


if __name__ == "__main__":
    raise SystemExit(main())
