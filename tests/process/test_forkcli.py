"""The fault-injection harness reads a forked program's exit status even when the forkserver's relay of it
is lost (CPython then reports 255: seen on CI as 'duplicate agent for robot 1 exited 255, not 2')."""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.forkserver as mpfs
import os
import signal
import time

import forkcli


def _bad_agent(log: str, after: float = 0.0) -> None:
    time.sleep(after)
    forkcli.cli("misc-agent", ["--robot", "bad id!"], log)  # a real program: bad robot id, status 2


def test_exit_status_survives_a_lost_forkserver_relay(tmp_path):
    log = tmp_path / "agent.log"
    c = mp.get_context("forkserver")
    p = c.Process(target=_bad_agent, args=(str(log),))
    p.start()
    p.join(60)
    assert p.exitcode == 2 and forkcli.exit_status(p, log) == 2

    # the relay lost: the forkserver dies before the child ends, the pipe closes without a status
    log = tmp_path / "late.log"
    q = c.Process(target=_bad_agent, args=(str(log), 1.5))
    q.start()
    os.kill(mpfs._forkserver._forkserver_pid, signal.SIGKILL)
    q.join(30)
    assert q.exitcode == 255
    assert forkcli.exit_status(q, log) == 2  # what the program returned, from its log
    os.waitpid(mpfs._forkserver._forkserver_pid, 0)  # reap it: the next user starts a new forkserver
