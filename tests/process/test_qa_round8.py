"""QA round 8 (session 13): what a new user of the real mode met, against the real programs (processes on
127.0.0.1)."""

from __future__ import annotations

import json

from conftest import MAPS, module_cmd

SIM = "misc_world.launch.sim"


def test_misc_sim_covers_a_plan_where_a_robot_has_two_cells_to_take_back(procs, tmp_path):
    # the physics world and five agent processes on tests/maps/two_reopen.json (robots of 31.7): robot 2 stood
    # beside two cells marked OBSTACLE from their other sides and open from its own; it took one back and
    # forgot the other, and misc-sim said 'coverage incomplete', uncovered [6, 13] (status 1)
    report = tmp_path / "r.json"
    p = procs.start("sim", module_cmd(SIM, "--map", str(MAPS / "two_reopen.json"), "--robot-diameter", "31.7",
                                      "--robots", "5", "--report", str(report), "--log-dir", str(tmp_path / "logs")))
    assert p.wait(timeout=120) == 0, procs.log("sim")[-3000:]
    rep = json.loads(report.read_text())
    assert rep["complete"] and rep["covered_cells"] == rep["coverable_cells"] == 70, rep["uncovered"]
