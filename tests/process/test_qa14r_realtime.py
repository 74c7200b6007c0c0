"""QA session 14 (qa14r), the realtime clock as a user drives it: real store, world and agents as
processes over real Zenoh on 127.0.0.1, SIGKILL/SIGSTOP for faults."""

from __future__ import annotations

import signal
import time

import pytest


@pytest.mark.timeout(120)
def test_realtime_resends_a_lost_observation_before_the_deadline(system, tmp_path):
    # The world frozen (SIGSTOP, under the 2 s --deadline) while the store is SIGKILLed and started again:
    # each robot's action for its latest observation is in, not yet applied; thawed, the world, on the
    # new router before the agents are, applies them and sends the next observations, which an agent
    # whose link is not back yet never gets.  Before, the realtime clock re-sent such an observation only
    # after 4 x RESEND_S = 2 s, the deadline itself, so the robot was failed ("silent for 2.0s") in the
    # very tick of the re-send, though neither it nor its agent had done anything wrong.
    room = tmp_path / "room.txt"  # 60 cells: the run is over in seconds
    room.write_text("\n".join(["1........."] + ["." * 10] * 4 + [".........2"]) + "\n")
    s = system(str(room), robots=2, data_dir=tmp_path / "store-data",
               world_args=("--clock", "realtime", "--rtf", "2", "--deadline", "2"))
    s.start_all()
    s.wait_tick(6)
    s.world.send_signal(signal.SIGSTOP)
    try:
        time.sleep(0.3)  # the robots' actions for their latest observations come in
        s.store.kill()  # SIGKILL
        s.store.wait(10)
        s.start_store()
    finally:
        s.world.send_signal(signal.SIGCONT)
    rep = s.wait_report(120)
    world = s.procs.log("world")
    assert " silent for " not in world, world[-3000:]
    assert {r: v["status"] for r, v in rep["robots"].items()} == {"1": "done", "2": "done"}, world[-3000:]
    assert rep["complete"] is True, rep


@pytest.mark.timeout(120)
def test_realtime_deadline_under_the_tick_period_counts_from_the_observation(system, tmp_path):
    # --rtf 1 (a tick every 0.5 s) with --deadline 0.4: a robot acts within milliseconds of each
    # observation, but the next one comes only with the next tick.  Before, its silence was counted from
    # its last action, so the wait for that tick counted against it: every robot was failed at tick 1
    # ("silent for 0.5s (deadline 0.4s)") and the run ended with nothing covered.
    room = tmp_path / "room.txt"
    room.write_text("1....\n.....\n")
    s = system(str(room), robots=1, world_args=("--clock", "realtime", "--rtf", "1", "--deadline", "0.4"))
    s.start_all()
    rep = s.wait_report(60)
    world = s.procs.log("world")
    assert " silent for " not in world, world[-3000:]
    assert rep["robots"]["1"]["status"] == "done" and rep["complete"] is True, world[-3000:]


@pytest.mark.timeout(120)
def test_realtime_store_frozen_a_little_past_the_deadline_blames_no_robot(system, tmp_path):
    # The store (the run's router) frozen 2.6 s, between the 2 s --deadline and the deadline plus the
    # world's probe of its router (1 s): the robots fall silent as the store freezes; at the deadline
    # the world asks whether the router answers, and it does, but only once thawed, late in the probe.
    # Before, that late answer counted as "the router answers", and every robot was failed ("silent
    # for 2.2s") though their actions had only been held up in the frozen router: nothing covered after.
    room = tmp_path / "room.txt"  # 60 cells: the run is over in seconds
    room.write_text("\n".join(["1........."] + ["." * 10] * 4 + [".........2"]) + "\n")
    s = system(str(room), robots=2, world_args=("--clock", "realtime", "--rtf", "2", "--deadline", "2"))
    s.start_all()
    s.wait_tick(6)
    s.store.send_signal(signal.SIGSTOP)
    try:
        time.sleep(2.6)
    finally:
        s.store.send_signal(signal.SIGCONT)
    rep = s.wait_report(120)
    world = s.procs.log("world")
    assert " silent for " not in world, world[-3000:]
    assert {r: v["status"] for r, v in rep["robots"].items()} == {"1": "done", "2": "done"}, world[-3000:]
    assert rep["complete"] is True, rep
