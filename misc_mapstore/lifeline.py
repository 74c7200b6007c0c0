"""Children end when their launcher dies (issue 11 item 5).

A launcher (misc-sim) puts its pid in the environment of every process it starts
(``MISC_PARENT_PID``); such a child calls :func:`follow_parent` first thing.  On Linux it asks the
kernel for a parent-death signal (``prctl(PR_SET_PDEATHSIG, SIGTERM)`` through ctypes): when the
launcher dies, even by SIGKILL, the child gets SIGTERM and shuts down as on Ctrl-C (the store
fsyncs and compacts, the world writes its report).  A child whose launcher is already gone when it
starts (the race before ``prctl``) ends at once.  The variable is removed from the child's environment,
so what the child starts in turn is not tied to the launcher.  Without the variable (systemd, a shell,
another machine) nothing changes.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading

ENV = "MISC_PARENT_PID"
PR_SET_PDEATHSIG = 1


def child_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for a child that must end with this process."""
    out = dict(os.environ if env is None else env)
    out[ENV] = str(os.getpid())
    return out


def follow_parent(sig: int = signal.SIGTERM) -> int:
    """If started by a launcher (``MISC_PARENT_PID``), end with it.  The launcher's pid when tied to one
    (a caller may also poll :func:`parent_gone`), else 0."""
    want = os.environ.pop(ENV, None)
    if not want:
        return 0
    try:
        parent = int(want)
    except ValueError:
        return 0
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the launcher died before prctl took effect
        os.kill(os.getpid(), sig)
    threading.Thread(target=_watch_parent, args=(parent,), name="misc-lifeline", daemon=True).start()
    return parent


ORPHAN_S = 15.0  # a child still alive this long after its launcher died is ended (exit status 1)


def _watch_parent(parent: int) -> None:
    """Keeps faulthandler's C watchdog (it needs no GIL) re-armed while the launcher lives.  Once it is
    gone the SIGTERM of the parent-death signal normally ends the process; if that cannot run (a main
    thread blocked in a native call), the watchdog prints the stacks and exits ``ORPHAN_S`` later."""
    import faulthandler
    import time

    while not parent_gone(parent):
        faulthandler.dump_traceback_later(ORPHAN_S, exit=True)
        time.sleep(1.0)


def parent_gone(parent: int) -> bool:
    """True when this process was tied to launcher ``parent`` and has been handed to another parent
    (the launcher died: a check beside the parent-death signal)."""
    return bool(parent) and os.getppid() != parent


def stop_on_signals(stop: threading.Event, signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)) -> dict:
    """Set ``stop`` on these signals; returns the handlers replaced (to put back with ``signal.signal``).
    The first signal's name is left in ``stop.signal_name`` ("SIGINT").

    A Python signal handler runs in the main thread between any two bytecodes, also while that thread
    holds ``stop``'s own lock (inside ``stop.wait`` or ``stop.set``, or a first handler's ``stop.set``
    when a second signal comes): setting the Event there waits forever for that lock (seen: an agent
    left behind after SIGKILL of misc-sim, four nested handlers in ``Event.set``).  The handler only
    starts a thread that sets it; the interrupted frame goes on and releases the lock."""

    def handler(signum, frame) -> None:  # noqa: ARG001
        if not stop.is_set():  # reads a flag, takes no lock
            stop.signal_name = signal.Signals(signum).name  # the first signal, for a program's last line
            threading.Thread(target=stop.set, name="misc-signal", daemon=True).start()

    return {s: signal.signal(s, handler) for s in signals}
