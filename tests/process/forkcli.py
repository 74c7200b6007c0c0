"""Run a console script's main in a process forked from a multiprocessing forkserver (used by
tests/process/test_fault_injection.py).  Kept apart and light: a forked child imports this module, and the
programs themselves are preloaded in the forkserver."""

from __future__ import annotations

import os
import signal
import sys
import time
from importlib.metadata import entry_points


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
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(int(rc or 0))


def programs() -> list[str]:
    """The modules to preload: the three programs' and what they import lazily."""
    mods = [ep.module for name in ("misc-mapstore", "misc-world", "misc-agent")
            for ep in entry_points(group="console_scripts", name=name)]
    return ["zenoh", "numpy", *mods]
