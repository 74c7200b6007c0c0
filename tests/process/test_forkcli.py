"""A forked program's exit status is read even when the forkserver's relay of it is lost (CPython then
reports 255: seen on CI as 'duplicate agent for robot 1 exited 255, not 2'), by the fault-injection
harness (``forkcli.exit_status``) and by ``conftest.Procs`` (``forkcli.Forked``).

The forkserver is killed in an interpreter of its own: this process's forkserver serves every test after
this one (``conftest.Procs.start``), and a killed one that somebody reaped is not started again."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import forkcli
from conftest import ROOT

SCRIPT = textwrap.dedent('''
    import multiprocessing as mp
    import multiprocessing.forkserver as mpfs
    import os
    import signal
    import sys
    import time

    import forkcli


    def bad_agent(log, after=0.0):
        time.sleep(after)
        forkcli.cli("misc-agent", ["--robot", "bad id!"], log)  # a real program: bad robot id, status 2


    def late_exit():
        time.sleep(1.5)
        return 2


    if __name__ == "__main__":
        tmp = sys.argv[1]
        c = mp.get_context("forkserver")
        p = c.Process(target=bad_agent, args=(f"{tmp}/agent.log",))
        p.start()
        p.join(60)
        print("plain", p.exitcode, forkcli.exit_status(p, f"{tmp}/agent.log"))

        # the relay lost: the forkserver dies before the children end, the pipe closes without a status
        q = c.Process(target=bad_agent, args=(f"{tmp}/late.log", 1.5))
        q.start()
        f = forkcli.start_module("__mp_main__", "late_exit", [], f"{tmp}/forked.log", dict(os.environ),
                                 os.getcwd(), ["late_exit"])
        os.kill(mpfs._forkserver._forkserver_pid, signal.SIGKILL)
        q.join(30)
        print("lost", q.exitcode, forkcli.exit_status(q, f"{tmp}/late.log"), f.wait(30))
''')


def test_exit_status_survives_a_lost_forkserver_relay(tmp_path: Path):
    script = tmp_path / "lost_relay.py"
    script.write_text(SCRIPT)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(forkcli.__file__).parent),
                                                        os.environ.get("PYTHONPATH", "")]))
    p = subprocess.run([sys.executable, str(script), str(tmp_path)], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=180)
    assert p.returncode == 0, p.stdout + p.stderr
    lines = dict(line.split(" ", 1) for line in p.stdout.splitlines())
    assert lines["plain"] == "2 2", p.stdout
    # 255 from the relay; 2, what the program returned, from its log (exit_status) or its status file (Forked)
    exitcode, from_log, forked = lines["lost"].split()
    assert from_log == "2" and forked == "2", p.stdout + p.stderr
    assert exitcode == "255", p.stdout  # (the relay was lost indeed)
