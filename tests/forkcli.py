"""Run a program's main in a process forked from a multiprocessing forkserver that imported the programs
once.  A fresh interpreter costs about a second of CPU before a program's first line (numpy, zenoh, the
programs' own imports); a forked child starts in a few milliseconds.  Each child is still its own OS process
with its own session id, its own Zenoh session and real signals.

- ``cli`` / ``exit_status``: the fault-injection harness (tests/process/test_fault_injection.py), by
  console-script name;
- ``start_module`` / :class:`Forked`: ``conftest.Procs.start`` runs every ``module_cmd`` this way, with the
  calls of ``subprocess.Popen`` the tests use (``pid``, ``poll``, ``wait``, ``returncode``, signals).

Kept apart and light: a forked child imports this module, and the programs are preloaded in the forkserver
(``context``)."""

from __future__ import annotations

import atexit
import io
import multiprocessing as mp
import os
import re
import signal
import subprocess
import sys
import time
from importlib.metadata import entry_points
from pathlib import Path


def cli(name: str, argv: list[str], log: str) -> None:
    """Run console script ``name`` with ``argv`` in this process, its output to ``log``; exit with its status."""
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    os.setsid()
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    print(f"[forkcli] {name} forked at {time.strftime('%H:%M:%S')}", flush=True)
    (ep,) = entry_points(group="console_scripts", name=name)
    sys.argv = [name, *argv]
    try:
        rc = ep.load()(argv)
    except SystemExit as e:
        rc = e.code if isinstance(e.code, int) else 1
    rc = int(rc or 0)
    print(f"[forkcli] {name} exit {rc}", flush=True)  # see exit_status: the forkserver's relay can lose it
    sys.stderr.flush()
    os._exit(rc)


def exit_status(p, log: str, wait: float = 30.0) -> int | None:
    """The exit status of forked process ``p`` whose output goes to file ``log``.  The status comes from
    the forkserver over a pipe; when that pipe ends early, CPython's popen_forkserver reports 255
    ("perhaps the forkserver process itself got killed"): seen once in 500 fault-injection trials on a
    loaded CI machine.  The status the program itself returned is then read from its log (waiting for the
    program to end, at most ``wait`` seconds); a program that printed none (killed) keeps 255."""
    rc = p.exitcode
    if rc != 255:
        return rc
    end = time.monotonic() + wait
    while True:
        text = Path(log).read_text(errors="replace") if os.path.exists(log) else ""
        said = re.findall(r"^\[forkcli\] \S+ exit (-?\d+)$", text, flags=re.M)
        if said:
            return int(said[-1])
        if time.monotonic() > end or not os.path.exists(f"/proc/{p.pid}"):  # (Linux, as the tests)
            return rc
        time.sleep(0.05)


def programs() -> list[str]:
    """The modules to preload: the three programs' and what they import lazily."""
    from misc_world.launch.entry import PROGRAMS  # (the entry points import their program when called)

    mods = [PROGRAMS[name] for name in ("misc-mapstore", "misc-world", "misc-agent")]
    return ["zenoh", "numpy", *mods]


_CTX = None

# imported lazily by the programs: preloaded too, so that a child imports nothing of weight
_LAZY = ["misc_world.node.main", "misc_world.floorplan", "misc_world.engines.grid", "misc_mapstore.replica",
         "misc_world.launch.mapstore", "misc_world.launch.ctl", "misc_world.launch.sim"]


def context():
    """The forkserver context, its server preloading the programs (one per test process)."""
    global _CTX
    if _CTX is None:
        c = mp.get_context("forkserver")
        # each forked child re-runs the parent's __main__ (multiprocessing's main fix-up): under pytest that is
        # the pytest script, whose import of _pytest.config cost 0.5-0.9 s of CPU per process; preloaded here
        # it is found in sys.modules (a child starts in 0.02 s)
        c.set_forkserver_preload(["_pytest.config", "forkcli", *programs(), *_LAZY])
        _CTX = c
    return _CTX


def _status_file(log: str) -> str:
    return f"{log}.status"


def run_module(module: str, func: str, argv: list[str], log: str, env: dict[str, str], cwd: str) -> None:
    """In the forked child: ``module.func()`` with ``sys.argv[1:] == argv``, as ``python -c`` would run it
    (``conftest.module_cmd``): output to ``log`` (unbuffered), stdin from /dev/null, the caller's environment
    and working directory, a session of its own, default signal handlers; on return, non-daemon threads are
    joined and atexit handlers run, as at an interpreter's exit."""
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), write_through=True, errors="backslashreplace")
    sys.stderr = io.TextIOWrapper(io.FileIO(2, "w", closefd=False), write_through=True, errors="backslashreplace")
    sys.stdin = io.TextIOWrapper(io.FileIO(0, "r", closefd=False))
    os.setsid()
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    os.environ.clear()
    os.environ.update(env)
    os.chdir(cwd)
    sys.argv = ["-c", *argv]
    rc: int
    try:
        mod = __import__(module, fromlist=[func])
        r = getattr(mod, func)()
        rc = r if isinstance(r, int) else (0 if r is None else 1)
    except SystemExit as e:
        if e.code is None:
            rc = 0
        elif isinstance(e.code, int):
            rc = e.code
        else:
            print(e.code, file=sys.stderr)
            rc = 1
    except BaseException:  # noqa: BLE001 - as the interpreter: the traceback, then status 1
        import traceback

        traceback.print_exc()
        rc = 1
    import threading

    threading._shutdown()  # (what the interpreter does at exit: wait for the non-daemon threads)
    atexit._run_exitfuncs()
    with open(_status_file(log), "w") as f:  # see Forked.poll: the forkserver's relay can lose it
        f.write(str(rc))
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc & 0xFF)


class Forked:
    """A program forked by :func:`start_module`, with the parts of ``subprocess.Popen`` the tests use."""

    def __init__(self, proc, args: list[str], log: str) -> None:
        self._p = proc
        self.args = args
        self.pid: int = proc.pid
        self._log = log
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None and self._p.exitcode is not None:
            rc = self._p.exitcode
            if rc == 255:  # the relay lost (see exit_status): what the program wrote, if it did
                with_status = _status_file(self._log)
                if os.path.exists(with_status):
                    rc = int(Path(with_status).read_text() or rc)
            self.returncode = rc
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        self._p.join(timeout)
        if self.poll() is None:
            raise subprocess.TimeoutExpired(self.args, timeout)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def start_module(module: str, func: str, argv: list[str], log: str, env: dict[str, str], cwd: str,
                 args: list[str]) -> Forked:
    """Fork ``module.func()`` with ``argv`` from the preloaded forkserver (see :func:`run_module`)."""
    p = context().Process(target=run_module, args=(module, func, [str(a) for a in argv], str(log), env, str(cwd)),
                          daemon=False)
    p.start()
    return Forked(p, args, str(log))
