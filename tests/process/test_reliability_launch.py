"""Issue 11, the launcher and its children: real misc-sim runs (store, world, agents as processes over
real Zenoh on 127.0.0.1).  Item 7: a second misc-agent for a live robot id is refused with one line
(status 2) and the run goes on; item 5: after SIGKILL of misc-sim every child ends (none is left
holding the port)."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import free_port, pids_of, port_open, processes_with, wait_until

BIN = Path(sys.executable).parent


def pids_with(marker: str) -> list[int]:
    """Live (not zombie) processes whose command line mentions ``marker``."""
    return pids_of(processes_with(marker))


def kill_all(pids: list[int]) -> None:
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.timeout(180)
def test_duplicate_agent_refused_and_children_end_when_misc_sim_is_sigkilled(procs, tmp_path):
    run = f"orphan{os.getpid()}x{free_port()}"
    logs = tmp_path / "logs"
    # realtime at rtf 2 (a tick every 0.25 s): the run lasts minutes, robot 1 is surely live meanwhile
    sim = procs.start("sim", [str(BIN / "misc-sim"), "--map", "paper", "--robots", "2", "--run", run,
                              "--clock", "realtime", "--rtf", "2",
                              "--log-dir", str(logs), "--timeout", "150"])
    try:
        # the run is under way: store, world and both agents are up
        wait_until(lambda: len(pids_with(run)) >= 4 and "has a body" in (logs / "agent-2.log").read_text()
                   if (logs / "agent-2.log").exists() else False, 90, interval=0.2, what="the run to start")
        m = re.search(r"listen=tcp/127\.0\.0\.1:(\d+)", (logs / "mapstore.log").read_text())
        assert m, (logs / "mapstore.log").read_text()
        port = int(m.group(1))
        children = [p for p in pids_with(run) if p != sim.pid]
        assert len(children) >= 4, children
        # item 7: robot 1 is live; a second agent for it is refused, naming why
        dup = subprocess.run([str(BIN / "misc-agent"), "--connect", f"tcp/127.0.0.1:{port}", "--run", run,
                              "--robot", "1"], capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
        assert dup.returncode == 2, dup.stdout + dup.stderr
        err = [ln for ln in dup.stderr.splitlines() if ln.startswith("misc-agent")]
        assert len(err) == 1 and "robot 1 is already running" in err[0], dup.stderr
        assert sim.poll() is None and "robot 1 failed" not in (logs / "world.log").read_text()
        os.kill(sim.pid, signal.SIGKILL)
        sim.wait(10)
        wait_until(lambda: not pids_with(run), 30, interval=0.2, what="every child of the killed misc-sim to end")
        assert not port_open(port), "the store still holds the port"
    finally:
        kill_all(pids_with(run))
