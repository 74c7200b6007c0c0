"""The pieces started by hand, as README's "The parts, one per machine if you like" says, in the orders and
with the faults a new user meets (QA round 4): real processes over real Zenoh on 127.0.0.1."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import free_port, module_cmd, wait_until

BIN = Path(sys.executable).parent


def test_a_router_gone_for_good_ends_the_world_and_the_agent_in_bounded_time_naming_the_router(system, procs):
    # the store (the run's router) SIGKILLed mid-run and never started again: before, the world's clock
    # stopped for ever ("router link down", then nothing), and the agent gave up after --idle-timeout with
    # "nothing from the world", as if the world had gone
    s = system("paper", robots=1, world_args=("--link-timeout", "1"))
    s.start_store()
    s.connect()
    s.start_world()
    agent = s.start_agent("1", "--idle-timeout", "3")
    s.wait_tick(3)
    os.kill(s.store.pid, signal.SIGKILL)
    s.store.wait(timeout=10)
    assert s.world.wait(timeout=60) == 1, procs.log("world")
    world_log = procs.log("world")
    assert "no router link for 1 s (--link-timeout)" in world_log and "the run ends here, incomplete" in world_log
    report = json.loads(s.report_path.read_text())
    assert report["complete"] is False and report["interrupted"] is True, report
    assert agent.wait(timeout=60) == 3, procs.log("agent-1")
    agent_log = procs.log("agent-1")
    assert "router link down; waiting for it to come back" in agent_log, agent_log
    last = agent_log.strip().splitlines()[-1]
    assert "nothing from the world for 3 s (--idle-timeout); no link to the router for" in last, last


def test_the_spawn_timeout_hint_names_a_lost_router_not_a_missing_world(system):
    # an agent whose router (the store) went while it asked for its body: before, its last line said "no world
    # on run R (start misc-world run --run R)", though the world may well be up behind the router that went
    from misc_agent.agent import no_world_hint

    s = system("pillars", robots=1)
    s.start_store()
    s.connect()
    assert "no world on run" in no_world_hint(s.session, s.keys)  # a router that answers: no world, truly
    os.kill(s.store.pid, signal.SIGKILL)
    s.store.wait(timeout=10)
    wait_until(lambda: not s.session.info.routers_zid(), 30, what="the link to the killed router to go")
    hint = no_world_hint(s.session, s.keys)
    assert "no world on run" not in hint and "no link to the router" in hint, hint


def test_a_store_started_after_the_world_is_said_to_be_up_after_the_no_store_warning(procs, port, tmp_path):
    # README's parts started store last: the world (here the router itself, --listen) finds no store and
    # warns "nothing keeps it"; before, that stayed its last word although the store came and kept the map
    ep, run = f"tcp/127.0.0.1:{port}", f"late{port}"
    world = procs.start("world", module_cmd("misc_world.node.cli", "run", "--map", "pillars", "--robots", "1",
                                            "--listen", ep, "--run", run, "--engine", "grid"))
    procs.wait_line(world, rf"misc-world: warning: no store on run {run} ", timeout=60)
    store = procs.start("store", module_cmd("misc_world.launch.mapstore", "--connect", ep, "--run", run,
                                            "--map", "pillars"))
    procs.wait_line(store, r"misc-mapstore: ready", timeout=60)
    m = procs.wait_line(world, rf"misc-world: the store of run {run} is up now", timeout=60)
    assert f"misc/{run}/store" in m.string, m.string


def _importing(p: subprocess.Popen) -> bool:
    """The process has mapped numpy's native module: it is in the middle of its program's imports (or it
    ended: nothing more to wait for)."""
    if p.poll() is not None:
        return True
    try:
        return "_multiarray_umath" in Path(f"/proc/{p.pid}/maps").read_text()
    except OSError:
        return True


@pytest.mark.parametrize("program", ["misc-sim", "misc-agent"])
def test_ctrl_c_while_a_command_starts_is_one_line_and_no_traceback(program):
    # before: a Ctrl-C in the first second of a cold start (numpy, zenoh, pymunk, rerun being imported, before
    # any of the program's handlers) raised KeyboardInterrupt out of the console script: a traceback
    argv = {"misc-sim": ["--engine", "grid", "--map", "tee1", "--robots", "1"],
            "misc-agent": ["--connect", f"tcp/127.0.0.1:{free_port()}", "--robot", "1", "--spawn-timeout", "1"]}
    p = subprocess.Popen([str(BIN / program), *argv[program]], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        wait_until(lambda: _importing(p), 30, interval=0.002, what=f"{program} to import numpy")
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)
    text = err.decode(errors="replace")
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text
    assert p.returncode == 1, (p.returncode, text)
