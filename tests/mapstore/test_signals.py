"""SIGTERM ends a program whatever its main thread was doing (``lifeline.stop_on_signals``).

Seen after SIGKILL of misc-sim: an agent got several SIGTERMs at once; its handler, ``stop.set()``, ran
inside the same handler's ``stop.set()`` (a signal handler runs in the main thread, between any two
bytecodes, so also inside the Event's own lock) and waited forever for the lock the interrupted frame
held: the agent stayed behind until the launcher watchdog ended it 15 s later (its stack, printed by
faulthandler: four nested handlers in ``Event.set``).  Real processes, real signals."""

from __future__ import annotations

import importlib
import inspect
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# the handler runs while the main thread holds the Event's lock (as when a signal lands inside
# stop.set() or stop.wait()): it must return, and the Event must be set soon after
PROGRAM = """
import signal, threading
from misc_mapstore import lifeline
stop = threading.Event()
{install}
handler = signal.getsignal(signal.SIGTERM)
with stop._cond:
    handler(signal.SIGTERM, None)
print("stopped" if stop.wait(1) else "not stopped", flush=True)
"""
NEW = "lifeline.stop_on_signals(stop)"
OLD = "signal.signal(signal.SIGTERM, lambda *_: stop.set())"


def _inside_the_lock(install: str) -> str:
    proc = subprocess.Popen([sys.executable, "-c", PROGRAM.format(install=install)], stdout=subprocess.PIPE,
                            text=True, cwd=ROOT)
    try:
        out, _ = proc.communicate(timeout=2.5)  # the old handler hangs for good: 2.5 s tell
        return out.strip()
    except subprocess.TimeoutExpired:
        return "hung"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def test_the_handler_returns_even_inside_the_events_lock():
    assert _inside_the_lock(OLD) == "hung"  # the handler the programs had
    assert _inside_the_lock(NEW) == "stopped"


def test_a_burst_of_sigterm_ends_an_agent(tmp_path):
    # a real misc-agent waiting for a router that is not there; 100 SIGTERMs at once end it, status 0
    from conftest import free_port

    agent = subprocess.Popen([sys.executable, "-m", "misc_agent.agent", "--connect",
                              f"tcp/127.0.0.1:{free_port()}", "--run", "sig", "--robot", "1",
                              "--spawn-timeout", "60"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True)
    try:
        time.sleep(2.0)  # past start-up: its handlers are installed
        assert agent.poll() is None
        for _ in range(100):
            os.kill(agent.pid, signal.SIGTERM)
        agent.wait(20)
    finally:
        if agent.poll() is None:
            agent.kill()
            agent.wait(5)
            pytest.fail("misc-agent did not end on SIGTERM")


@pytest.mark.parametrize("module", ["misc_agent.agent", "misc_world.node.main", "misc_world.launch.sim",
                                    "misc_mapstore.store.service", "misc_world.ros2.node", "misc_world.launch.ctl",
                                    "misc_world.bench.distributed"])
def test_every_program_stops_on_signals_through_the_safe_handler(module):
    src = inspect.getsource(importlib.import_module(module))
    assert "stop.set())" not in src
    assert "signal.signal(s, _stop)" not in src
