"""Run a console script's main in a process forked from a multiprocessing forkserver (used by
tests/process/test_fault_injection.py).  Kept apart and light: a forked child imports this module, and the
programs themselves are preloaded in the forkserver."""

from __future__ import annotations

import os
import re
import signal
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
    mods = [ep.module for name in ("misc-mapstore", "misc-world", "misc-agent")
            for ep in entry_points(group="console_scripts", name=name)]
    return ["zenoh", "numpy", *mods]
