"""QA round 8 (session 13): what a new user of the real mode met, against the real programs (processes on
127.0.0.1)."""

from __future__ import annotations

import json
import os
import re
import signal

from conftest import MAPS, module_cmd, wait_until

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


def test_a_world_stopped_by_a_signal_says_so_in_its_last_line(system, procs):
    # README's parts by hand, the world stopped with Ctrl-C (SIGINT) mid-run, then one waiting for its robots
    # stopped with SIGTERM.  Before, its last line was 'run R ended at tick 17: 35/1119 cells, complete=False',
    # as if the run had come to an end of its own (only the report said "interrupted")
    s = system("paper", robots=2, world_args=("--clock", "realtime", "--rtf", "4"))
    s.start_all()
    s.wait_tick(5)
    os.kill(s.world.pid, signal.SIGINT)
    assert s.world.wait(timeout=30) == 1, procs.log("world")[-3000:]
    log = procs.log("world")
    assert f"run {s.run} ended at tick" not in log, log[-2000:]
    assert re.search(rf"world WARNING run {s.run} stopped \(SIGINT\) at tick \d+, before it was over: \d+/1119 cells "
                     r"covered, incomplete", log), log[-2000:]
    assert json.loads(s.report_path.read_text())["interrupted"] is True
    for p in s.agents.values():
        p.wait(timeout=30)
    w = procs.start("world2", module_cmd("misc_world.node.cli", "run", "--map", "paper", "--connect", s.ep,
                                         "--run", "other", "--robots", "3"))
    procs.wait_line(w, r"waiting for robots to join", timeout=30)
    os.kill(w.pid, signal.SIGTERM)
    assert w.wait(timeout=30) == 1, procs.log("world2")[-3000:]
    assert "world WARNING run other stopped (SIGTERM) before it started (0 of 3 robots had joined)" in \
        procs.log("world2"), procs.log("world2")[-2000:]


def test_an_agent_asking_for_a_start_off_the_map_is_told_so_in_the_words_of_misc_ctl(system, procs):
    # misc-agent --start 500,500 on the paper plan (35 x 45): before, 'spawn refused: malformed spawn request:
    # spawn start: cell (500, 500) outside the grid', as if the agent were broken, and counted as rejected
    s = system("paper", robots=1)
    s.start_store()
    s.connect()
    s.start_world()
    p = s.start_agent("1", "--start", "500,500")
    assert p.wait(timeout=60) == 4, procs.log("agent-1")
    assert procs.log("agent-1").strip().splitlines() == [
        "misc-agent 1: spawn refused: cell [500, 500] is outside the map (35 rows x 45 cols: ROW 0-34, COL 0-44)"]
    assert s.ctl("status")["rejected"] == 0


def test_agents_with_a_body_ask_a_world_started_again_before_the_run_began(system, procs):
    # README's parts by hand: the world (waiting for --robots 3) SIGKILLed after robots 1 and 2 had their bodies,
    # and started again with the same command; then robot 3's agent.  Before, agents 1 and 2 waited for ever
    # for a run of the dead world (the new world's token read as the old one back), and the new world waited
    # for them ('waiting for robots to join: 1 of 3 in'): nothing ended
    s = system("gates", robots=3)
    s.start_store()
    s.connect()
    s.start_world()
    for rid in ("1", "2"):
        procs.wait_line(s.start_agent(rid), rf"robot {rid} has a body at", timeout=60)
    os.kill(s.world.pid, signal.SIGKILL)
    s.world.wait(timeout=10)
    first_log = procs.log("world")
    s.start_world()
    for rid in ("1", "2"):
        procs.wait_line(s.agents[rid], rf"robot {rid}: the world's token went before the run started and is up again "
                        r"\(a world started again, or a router restart\): asking it for a body", timeout=30)
    s.start_agent("3")
    assert s.world.wait(timeout=90) == 0, procs.log("world")[len(first_log):][-3000:]
    rep = json.loads(s.report_path.read_text())
    assert rep["complete"] and sorted(rep["robots"]) == ["1", "2", "3"], rep["robots"].keys()
    for rid, p in s.agents.items():
        assert p.wait(timeout=30) == 0, procs.log(f"agent-{rid}")[-2000:]


def test_a_bad_run_or_robot_id_is_refused_with_the_rule_it_breaks(procs):
    # before: misc-agent, misc-mapstore and misc-ctl said only "bad run id 'my run'" (misc-world said the rule)
    rule = "letters, digits, '_', '.', '-' (at most 64)"
    robot_rule = "letters, digits, '_', '.', '-', starting with a letter or digit (at most 32)"
    ep = "tcp/127.0.0.1:9"
    cases = {
        "agent": (module_cmd("misc_agent.agent", "--connect", ep, "--run", "my run", "--robot", "1"),
                  f"misc-agent: bad run id 'my run': {rule}"),
        "agent-robot": (module_cmd("misc_agent.agent", "--connect", ep, "--robot", "a/b"),
                        f"misc-agent: bad robot id 'a/b': {robot_rule}"),
        "store": (module_cmd("misc_world.launch.mapstore", "--listen", "tcp/127.0.0.1:0", "--run", "my run",
                             "--map", "paper"), f"misc-mapstore: bad run id 'my run': {rule}"),
        "world": (module_cmd("misc_world.node.cli", "run", "--map", "paper", "--connect", ep, "--run", "my run"),
                  f"misc-world: bad run id 'my run': {rule}"),
        "ctl": (module_cmd("misc_world.launch.ctl", "--connect", ep, "--run", "my run", "status"),
                f"misc-ctl: error: bad run id 'my run': {rule} (see --help)"),
        "ctl-robot": (module_cmd("misc_world.launch.ctl", "--connect", ep, "kill", "a/b"),
                      f"misc-ctl: error: bad robot id 'a/b': {robot_rule} (see --help)"),
    }
    for name, (cmd, want) in cases.items():
        p = procs.start(name, cmd)
        assert p.wait(timeout=60) == 2, procs.log(name)
        assert procs.log(name).strip().splitlines() == [want], (name, procs.log(name))


def test_an_agent_refused_its_failed_robot_is_told_how_to_let_it_come_back(system, procs):
    # an agent SIGKILLed mid-run and started again with the same id (README's parts by hand, the world's
    # default --rejoin-grace 0): before, 'spawn refused: robot 2 already joined this run (status failed) and
    # cannot rejoin', without a word of --rejoin-grace
    s = system("paper", robots=2, world_args=("--clock", "realtime", "--rtf", "4"))
    s.start_all()
    s.wait_tick(3)
    os.kill(s.agents["2"].pid, signal.SIGKILL)
    s.agents["2"].wait(timeout=10)
    wait_until(lambda: "2" in (s.last_tick.failed if s.last_tick else ()), 30, what="robot 2 failed")
    again = procs.start("again", module_cmd("misc_agent.agent", "--connect", s.ep, "--run", s.run, "--robot", "2"))
    assert again.wait(timeout=60) == 4, procs.log("again")
    assert procs.log("again").strip().splitlines() == [
        "misc-agent 2: spawn refused: robot 2 already joined this run (status failed) and cannot rejoin (the "
        "world's --rejoin-grace is 0: a lost robot is failed for good; give misc-world run / misc-sim "
        "--rejoin-grace S to let it come back within S seconds)"], procs.log("again")


def test_misc_sim_completes_when_a_robot_is_killed_with_a_suspect_untried(procs, tmp_path):
    # the physics world and three agent processes on tests/maps/killed_suspect.json, robot 1 SIGKILLed at tick
    # 23 with a cell it marked OBSTACLE by a bump still to try (only it knew): before, 'coverage incomplete',
    # uncovered [4, 0] (status 1).  The survivors learn it from its last announce, relayed in the Tick
    report = tmp_path / "r.json"
    p = procs.start("sim", module_cmd(SIM, "--map", str(MAPS / "killed_suspect.json"), "--robots", "3",
                                      "--kill", "1@23", "--report", str(report), "--log-dir", str(tmp_path / "logs")))
    assert p.wait(timeout=120) == 0, procs.log("sim")[-3000:]
    assert "tick 23: SIGKILL robot 1" in procs.log("sim")
    rep = json.loads(report.read_text())
    assert rep["complete"] and rep["covered_cells"] == rep["coverable_cells"] == 29, rep["uncovered"]
    assert rep["robots"]["1"]["status"] == "failed"


def test_misc_ctl_with_no_world_on_the_router_says_it_may_still_be_connecting_again(system, procs):
    # after the store (which holds the router) is started again, the world takes a few seconds to connect again;
    # a misc-ctl add in that window said only 'no world on this router (its run is over, or not started)', as if
    # the run were gone (QA round 8)
    s = system("pillars", robots=1)
    s.start_store()
    p = procs.start("ctl", module_cmd("misc_world.launch.ctl", "--connect", s.ep, "--run", s.run, "--timeout", "1",
                                      "status"))
    assert p.wait(timeout=60) != 0, procs.log("ctl")
    assert "still connecting again after a router restart: try again in a few seconds" in procs.log("ctl"), \
        procs.log("ctl")
