"""QA session 14: the real mode as a demanding new user meets it (misc-sim: store, world and agent
processes over Zenoh on 127.0.0.1), each a defect found by trying it, with the behaviour it has now."""

from __future__ import annotations

import json

import pytest
from conftest import MAPS, module_cmd

SIM = "misc_world.launch.sim"
ISLANDS = str(MAPS / "qa14_islands.txt")  # four 2 x 2 rooms no door joins; robot 1 in the top-left one


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_an_add_into_a_closed_room_after_the_others_are_done_is_waited_for(procs, tmp_path, clock):
    # before: robot 1 covered its room by tick 5 and the run ended 'complete: yes' with coverable 4 and
    # 'robot 2 never joined', though the note before the run had counted robot 2's room as coverable
    report = tmp_path / "r.json"
    p = procs.start("sim", module_cmd(SIM, "--map", ISLANDS, "--robots", "1", "--add", "2@30=4,4",
                                      "--clock", clock, "--rtf", "8", "--report", str(report),
                                      "--log-dir", str(tmp_path / "logs")))
    assert p.wait(timeout=120) == 0, procs.log("sim")[-3000:]
    rep = json.loads(report.read_text())
    assert (rep["coverable_cells"], rep["covered_cells"], rep["complete"]) == (8, 8, True)
    assert rep["robots"]["2"]["status"] == "done" and rep["makespan_ticks"] > 30
    assert "never joined" not in procs.log("sim")
    assert "coverable 8  covered 8" in procs.log("sim")


def test_re_adding_a_killed_starting_robot_is_refused_as_already_in_the_run(procs):
    # before: 'misc-sim: error: --kill 1@5: robot 1 joins at tick 6 (--add); kill it at a later tick', as
    # if robot 1 were not one of the robots of --robots 2 (it starts at tick 0; ids are never used twice)
    p = procs.start("sim", module_cmd(SIM, "--map", ISLANDS, "--robots", "2", "--kill", "1@5", "--add", "1@6"))
    assert p.wait(timeout=60) == 2
    lines = procs.log("sim").strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("misc-sim: error: --add 1@6: robot 1 is already in the run "
                                                   "(--robots 2 starts robots 1-2)"), lines
    assert "add it as 3" in lines[0]


def test_a_realtime_run_whose_robots_all_failed_waits_for_the_add_due_then(procs, tmp_path):
    # the README: a run whose robots have all failed goes on to a scheduled --add while coverage is
    # incomplete.  Under the realtime clock, before: the add's tick came, its agent (started by misc-sim when
    # it sees that tick) had not asked for its body yet, and the run ended at once, 'robot 2 never joined'
    report = tmp_path / "r.json"
    p = procs.start("sim", module_cmd(SIM, "--map", ISLANDS, "--robots", "1", "--kill", "1@1", "--add", "2@3",
                                      "--clock", "realtime", "--rtf", "8", "--report", str(report),
                                      "--log-dir", str(tmp_path / "logs")))
    assert p.wait(timeout=120) == 0, procs.log("sim")[-3000:]
    rep = json.loads(report.read_text())
    assert (rep["coverable_cells"], rep["covered_cells"], rep["complete"]) == (4, 4, True)
    assert rep["robots"]["2"]["status"] == "done"


def test_misc_ctl_add_of_a_killed_robots_id_says_ids_are_used_once(system):
    # before: '"reason": "robot 1 already joined this run"', for a robot killed a moment before
    s = system(str(MAPS / "rooms.txt"), robots=2, world_args=("--clock", "realtime", "--rtf", "2"))
    s.start_all()
    s.wait_tick(3)
    assert s.ctl("kill", "1")["ok"]
    ans = s.ctl("add", "1")
    assert not ans["ok"] and ans["reason"] == ("robot 1 already joined this run (status failed): an id is used "
                                               "once, a failed robot's too; add another id"), ans
