"""Shared test fixtures: free TCP ports on 127.0.0.1, processes stopped by pid, bounded waits.

The tests are laid out like the code: ``tests/mapstore/``, ``tests/agent/``, ``tests/world/`` hold the
unit tests of each package; ``tests/process/`` the tests that start real processes over Zenoh on
127.0.0.1 (marked ``process``: ``pytest -m "not process"`` runs the unit tests alone).

- ``free_port()`` / fixture ``port``: a TCP port on 127.0.0.1 that was free a moment ago (misc-sim's own).
- fixture ``procs``: a :class:`Procs` that starts subprocesses (own session, output to files), finds
  lines in their output (``wait_line``) and at teardown stops every one it started by pid (SIGTERM, then
  SIGKILL after a grace), also on failure.
- ``wait_until(pred, timeout)``: poll a predicate, bounded.
- ``ROOT``, ``MAPS``: the repository and the test maps.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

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


def module_cmd(module: str, *args: str, func: str = "main") -> list[str]:
    """A command running ``module.func()`` with ``args`` as its argv, in this interpreter."""
    code = f"import sys; from {module} import {func} as _m; sys.exit(_m())"
    return [sys.executable, "-c", code, *map(str, args)]


class Procs:
    """Processes started by a test; all stopped by pid at teardown."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.started: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, cmd: list[str], **kw) -> subprocess.Popen:
        env = dict(os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        env.update(kw.pop("env", {}))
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
