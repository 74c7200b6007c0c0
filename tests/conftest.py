"""Shared test fixtures: free TCP ports on 127.0.0.1, processes stopped by pid, bounded waits.

The tests are laid out like the code: ``tests/mapstore/``, ``tests/agent/``, ``tests/world/`` hold the
unit tests of each package; ``tests/process/`` the tests that start real processes over Zenoh on
127.0.0.1 (marked ``process``: ``pytest -m "not process"`` runs the unit tests alone).

- ``free_port()`` / fixture ``port``: a TCP port on 127.0.0.1 that was free a moment ago (misc-sim's own).
- fixture ``procs``: a :class:`Procs` that starts subprocesses (own session, output to files), finds
  lines in their output (``wait_line``) and at teardown stops every one it started by pid (SIGTERM, then
  SIGKILL after a grace), also on failure.
- ``wait_until(pred, timeout)``: poll a predicate, bounded.
- ``processes_with(marker)``: live processes whose command line mentions ``marker`` (none may be left
  behind), ``pids_of`` their pids.
- fixture ``system``: a :class:`System` of store, world and agents started one by one over Zenoh on
  127.0.0.1 (for tests that reach inside a run: its ticks, report, ``misc-ctl``, snapshots).
- ``ROOT``, ``MAPS``: the repository and the test maps.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import forkcli
import numpy as np
import pytest
import zenoh

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.keys import Keys
from misc_mapstore.protocol.messages import Control, SyncReply, SyncRequest, Tick
from misc_mapstore.zenoh_cfg import session_config
from misc_world.floorplan import load
from misc_world.launch.sim import free_port  # noqa: F401 - the one definition, shared with misc-sim

ROOT = Path(__file__).resolve().parent.parent
MAPS = ROOT / "tests" / "maps"
PROCESS_TESTS = ROOT / "tests" / "process"


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Every test under tests/process/ is marked ``process``."""
    for item in items:
        if PROCESS_TESTS in Path(item.fspath).parents:
            item.add_marker(pytest.mark.process)


def port_open(port: int, host: str = "127.0.0.1") -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


def wait_until(pred, timeout: float, interval: float = 0.05, what: str = "condition"):
    """Call ``pred`` until it returns something truthy (returned) or ``timeout`` seconds pass."""
    end = time.monotonic() + timeout
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > end:
            raise TimeoutError(f"timed out after {timeout:.1f}s waiting for {what}")
        time.sleep(interval)


class ModuleCmd(list):
    """A ``python -c`` command line running ``module.func()`` (what :func:`module_cmd` makes): ``Procs.start``
    forks it from a preloaded forkserver instead (see forkcli); as a list it runs anywhere a command does."""

    def __init__(self, module: str, func: str, args: list[str]) -> None:
        code = f"import sys; from {module} import {func} as _m; sys.exit(_m())"
        super().__init__([sys.executable, "-c", code, *args])
        self.module, self.func, self.argv = module, func, args


def module_cmd(module: str, *args: str, func: str = "main") -> list[str]:
    """A command running ``module.func()`` with ``args`` as its argv, in this interpreter."""
    return ModuleCmd(module, func, [str(a) for a in args])


class Procs:
    """Processes started by a test; all stopped by pid at teardown."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.started: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, cmd: list[str], **kw) -> subprocess.Popen:
        """Start ``cmd``, its output to ``<name>.log``.  A :func:`module_cmd` is forked from the preloaded
        forkserver (forkcli: the same program, argv, environment and working directory, in a few ms instead
        of a second of CPU for a fresh interpreter); ``fresh=True`` (or MISC_TEST_FRESH=1 in the environment, for
        every test) runs it as a new interpreter instead."""
        env = dict(os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        env.update(kw.pop("env", {}))
        fresh = kw.pop("fresh", False) or os.environ.get("MISC_TEST_FRESH") == "1"
        if isinstance(cmd, ModuleCmd) and not fresh and set(kw) <= {"cwd"}:
            p = forkcli.start_module(cmd.module, cmd.func, cmd.argv, str(self.log_dir / f"{name}.log"), env,
                                     str(kw.pop("cwd", ROOT)), list(cmd))
            self.started.append((name, p))
            return p
        with open(self.log_dir / f"{name}.log", "ab") as log:
            p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 cwd=kw.pop("cwd", ROOT), env=env, start_new_session=True, **kw)
        self.started.append((name, p))
        return p

    def log(self, name: str) -> str:
        path = self.log_dir / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def wait_line(self, p: subprocess.Popen, pattern: str, timeout: float = 10.0) -> re.Match:
        """The first line of ``p``'s output matching ``pattern``, waiting for it at most ``timeout`` s."""
        name = next(n for n, q in self.started if q is p)
        end = time.monotonic() + timeout
        while True:
            for line in self.log(name).splitlines():
                if m := re.search(pattern, line):
                    return m
            if time.monotonic() > end:
                raise AssertionError(f"no line matching {pattern!r} in the output of {name}:\n{self.log(name)}")
            time.sleep(0.05)

    def alive(self) -> list[str]:
        return [n for n, p in self.started if p.poll() is None]

    def stop(self, p: subprocess.Popen, grace: float = 5.0) -> int | None:
        if p.poll() is None:
            try:
                os.kill(p.pid, signal.SIGCONT)  # a stopped process cannot handle SIGTERM
                os.kill(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(p.pid, signal.SIGKILL)
                p.wait(timeout=5)
        return p.returncode

    def stop_all(self) -> None:
        for _, p in reversed(self.started):
            self.stop(p)


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def procs(tmp_path):
    d = tmp_path / "logs"
    d.mkdir(exist_ok=True)
    ps = Procs(d)
    try:
        yield ps
    finally:
        ps.stop_all()


def processes_with(marker: str) -> list[str]:
    """Live processes (not zombies) other than this one whose command line mentions ``marker``, each as
    ``"pid state command"``: none may be left behind (``pids_of`` gives their pids)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if marker in cmd:
            try:
                state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
            except (OSError, IndexError):
                state = "?"
            if state not in ("Z", "X"):
                out.append(f"{d.name} {state} {cmd[:160]}")
    return out


def pids_of(lines: list[str]) -> list[int]:
    """The pids of :func:`processes_with`'s lines."""
    return [int(line.split(" ", 1)[0]) for line in lines]


# ------------------------------------------------------------- a system started piece by piece


class System:
    """Store, world and agents started one by one (for tests that reach inside the run)."""

    def __init__(self, procs, tmp_path: Path, port: int, map_spec: str, *, run_id: str, robots: int,
                 engine: str = "grid", data_dir: Path | None = None, world_args: tuple[str, ...] = ()) -> None:
        self.procs = procs
        self.tmp = tmp_path
        self.port = port
        self.ep = f"tcp/127.0.0.1:{port}"
        self.map = map_spec
        self.run = run_id
        self.keys = Keys(run_id)
        self.robots = robots
        self.engine = engine
        self.data_dir = data_dir
        self.world_args = world_args
        self.report_path = tmp_path / f"{run_id}-report.json"
        self.agents: dict[str, subprocess.Popen] = {}
        self.plan = load(map_spec)
        self.session: zenoh.Session | None = None
        self.tick = -1
        self.last_tick: Tick | None = None
        self.report: dict | None = None
        self._subs: list = []
        self.store_n = 0

    def start_store(self) -> subprocess.Popen:
        args = ["--listen", self.ep, "--run", self.run, "--map", self.map]
        if self.data_dir is not None:
            args += ["--data-dir", str(self.data_dir)]
        self.store_n += 1
        name = f"store{self.store_n}"
        self.store = self.procs.start(name, module_cmd("misc_world.launch.mapstore", *args))
        # "ready": its queryables are declared (its router listens a little before, while it checks that the
        # run has no other store)
        wait_until(lambda: port_open(self.port) and "misc-mapstore: ready" in self.procs.log(name), 20,
                   what="the store's router and queryables")
        return self.store

    def connect(self) -> None:
        self.session = zenoh.open(session_config("client", connect=[self.ep]))
        rows, cols = self.plan.rows, self.plan.cols

        def on_tick(s):
            try:
                t = wire.decode(s.payload.to_bytes(), Tick, rows=rows, cols=cols)
            except wire.WireError:
                return
            if t.tick >= self.tick:
                self.tick, self.last_tick = t.tick, t

        def on_report(s):
            try:
                rep = json.loads(s.payload.to_bytes())
            except ValueError:
                return
            if isinstance(rep, dict) and rep.get("schema") == "misc-report/1":
                self.report = rep

        self._subs = [self.session.declare_subscriber(self.keys.tick, on_tick),
                      self.session.declare_subscriber(self.keys.report, on_report)]

    def start_world(self) -> subprocess.Popen:
        args = ["run", "--map", self.map, "--connect", self.ep, "--run", self.run, "--robots", str(self.robots),
                "--engine", self.engine, "--report", str(self.report_path), *self.world_args]
        self.world = self.procs.start("world", module_cmd("misc_world.node.cli", *args))
        wait_until(lambda: self.alive(self.keys.world_token), 30, what="the world's token")
        return self.world

    def start_agent(self, rid: str, *extra: str) -> subprocess.Popen:
        p = self.procs.start(f"agent-{rid}", module_cmd("misc_agent.agent", "--connect", self.ep, "--run", self.run,
                                                        "--robot", rid, *extra))
        self.agents[rid] = p
        return p

    def start_all(self) -> None:
        self.start_store()
        self.connect()
        self.start_world()
        for i in range(1, self.robots + 1):
            self.start_agent(str(i))

    def alive(self, key: str) -> bool:
        return any(r.ok is not None for r in self.session.liveliness().get(key, timeout=1.0))

    def ctl(self, command: str, robot: str = "", cell=None) -> dict:
        for r in self.session.get(self.keys.ctl, payload=wire.encode(Control(command, robot, cell)), timeout=5.0):
            if r.ok is not None:
                return json.loads(r.ok.payload.to_bytes())
        raise AssertionError("no answer from the world's ctl queryable")

    def snapshot(self) -> np.ndarray:
        req = wire.encode(SyncRequest(versions={}, want_snapshot=True))
        for r in self.session.get(self.keys.sync, payload=req, timeout=3.0):
            if r.ok is not None:
                rep = wire.decode(r.ok.payload.to_bytes(), SyncReply, rows=self.plan.rows, cols=self.plan.cols)
                if rep.snapshot is not None:
                    return rep.snapshot.array().copy()
        raise AssertionError("no snapshot from the store")

    def wait_tick(self, t: int, timeout: float = 60.0) -> None:
        wait_until(lambda: self.tick >= t, timeout, interval=0.002, what=f"tick {t}")

    def wait_report(self, timeout: float = 120.0) -> dict:
        def got():
            if self.report is not None:
                return self.report
            if self.report_path.exists() and self.world.poll() is not None:
                return json.loads(self.report_path.read_text())
            return None

        return wait_until(got, timeout, interval=0.1, what="the report")

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._subs = []
        if self.session is not None:
            self.session.close()
            self.session = None


@pytest.fixture
def system(procs, tmp_path, port):
    """``system(map, robots=K, ...)`` makes a :class:`System` (run id ``t<port>`` unless ``run_id=``);
    its session is closed at teardown (its processes are ``procs``', stopped by pid)."""
    made: list[System] = []

    def make(map_spec: str, **kw) -> System:
        s = System(procs, tmp_path, port, map_spec, run_id=kw.pop("run_id", f"t{port}"), **kw)
        made.append(s)
        return s

    try:
        yield make
    finally:
        for s in made:
            s.close()
