"""Input a new user gets wrong, against the real processes (store, world, misc-ctl over Zenoh on 127.0.0.1)."""

from __future__ import annotations

import json

from conftest import MAPS, module_cmd

PILLARS = "pillars"  # 16 x 26 built-in


def test_ctl_add_off_the_map_is_refused_with_its_reason_not_counted_as_rejected(system, procs):
    # the world waits for its 2 robots: no agent is needed to ask it
    s = system(PILLARS, robots=2)
    s.start_store()
    s.connect()
    s.start_world()
    p = procs.start("ctl-add-off", module_cmd("misc_world.launch.ctl", "--connect", s.ep, "--run", s.run,
                                              "add", "9", "--at", "99,99", "--no-agent"))
    assert p.wait(timeout=30) == 1, procs.log("ctl-add-off")
    out = json.loads(procs.log("ctl-add-off"))
    # before: "malformed control message: control cell: cell (99, 99) outside the grid", and counted rejected
    assert out["ok"] is False and "outside the map" in out["reason"] and "malformed" not in out["reason"], out
    assert "16 rows x 26 cols" in out["reason"], out
    blocked = s.ctl("add", "9", (0, 0))
    assert blocked["ok"] is False and "blocked" in blocked["reason"], blocked
    st = s.ctl("status")
    assert st["rejected"] == 0, st


def test_world_on_a_run_with_no_store_warns_naming_the_runs_whose_store_is_there(system, procs):
    # the store on run t<port>, the world on another (a typo in --run): before, the run went on in silence
    # with no store (nothing persisted, the store's view empty) and completed
    s = system(PILLARS, robots=1)
    s.start_store()
    world = procs.start("world-typo", module_cmd("misc_world.node.cli", "run", "--map", PILLARS, "--robots", "1",
                                                 "--connect", s.ep, "--run", "typo", "--engine", "grid"))
    m = procs.wait_line(world, r"misc-world: warning: no store on run typo", timeout=30)
    line = m.string
    assert f"this router has the store of run {s.run}: check --run" in line, line
    procs.stop(world)
    # the run's own store up: no warning (it is said before the world's token is declared)
    s.connect()
    s.start_world()
    assert "warning: no store" not in procs.log("world")


def test_agent_on_a_run_with_no_world_names_the_runs_whose_world_is_there(system, procs):
    # before: "misc-agent 1: the world did not answer the spawn request", whatever the cause
    s = system(PILLARS, robots=2)
    s.start_store()
    s.connect()
    s.start_world()
    a = procs.start("agent-typo", module_cmd("misc_agent.agent", "--connect", s.ep, "--run", "typo", "--robot", "1",
                                             "--spawn-timeout", "1"))
    assert a.wait(timeout=60) == 3, procs.log("agent-typo")
    last = procs.log("agent-typo").strip().splitlines()[-1]
    assert last == (f"misc-agent 1: the world did not answer the spawn request within 1 s (--spawn-timeout); no "
                    f"world on run typo, but this router has the world of run {s.run}: check --run"), last


def test_realtime_clock_faster_than_the_robots_still_handles_their_actions(procs, tmp_path):
    # --rtf 1e12: a tick period of 5e-13 s.  Before, the clock never waited, so it never handled what came
    # in: the run ticked to --max-ticks with no move (and misc-ctl status went unanswered)
    report = tmp_path / "rt.json"
    p = procs.start("sim", module_cmd("misc_world.launch.sim", "--map", str(MAPS / "rooms.txt"), "--robots", "2",
                                      "--world-engine", "grid", "--clock", "realtime", "--rtf", "1e12",
                                      "--max-ticks", "100000", "--report", str(report), "--timeout", "100",
                                      # the world's clock spins a core: agents starved past the 2 s deadline
                                      # were failed (once in CI, at load); this is about handling, not speed
                                      "--deadline", "30"))
    assert p.wait(timeout=120) == 0, procs.log("sim")[-2000:]
    rep = json.loads(report.read_text())
    assert rep["complete"] and all(r["moves"] > 0 for r in rep["robots"].values()), rep["robots"]


def test_misc_sim_refuses_a_bad_listen_endpoint_or_a_data_dir_that_is_a_file_before_starting_anything(procs, tmp_path):
    # before: the store exited 2 at start-up after misc-sim had started it, and misc-sim said 1
    f = tmp_path / "f"
    f.write_text("x")
    cases = [(["--data-dir", str(f)], f"misc-sim: --data-dir {f} is a file, not a directory"),
             (["--listen", "tcp/127.0.0.1:99999"],
              "misc-sim: --listen tcp/127.0.0.1:99999: port 99999 is not a TCP port (0-65535)"),
             (["--listen", "udp/127.0.0.1:7447"],
              "misc-sim: --listen udp/127.0.0.1:7447: give a TCP endpoint tcp/HOST:PORT, e.g. tcp/127.0.0.1:7447")]
    for i, (extra, line) in enumerate(cases):
        p = procs.start(f"sim{i}", module_cmd("misc_world.launch.sim", "--map", str(MAPS / "rooms.txt"), "--robots",
                                              "1", "--log-dir", str(tmp_path / f"logs{i}"), *extra))
        assert p.wait(timeout=60) == 2, procs.log(f"sim{i}")
        assert procs.log(f"sim{i}").strip().splitlines() == [line]
        assert not (tmp_path / f"logs{i}" / "mapstore.log").exists()


def test_an_agent_whose_body_the_world_refuses_exits_4_so_systemd_does_not_start_it_again(system, procs):
    # before: status 3 (as for "no world answered"); the unit's RestartPreventExitStatus=2 4 then started a
    # refused agent (the run over, its id taken, its cell blocked) again every second, for ever
    s = system(PILLARS, robots=2)
    s.start_store()
    s.connect()
    s.start_world()
    a = procs.start("agent-walled", module_cmd("misc_agent.agent", "--connect", s.ep, "--run", s.run, "--robot", "1",
                                               "--start", "0,0", "--spawn-timeout", "20"))
    assert a.wait(timeout=60) == 4, procs.log("agent-walled")
    assert "spawn refused" in procs.log("agent-walled"), procs.log("agent-walled")
    unit = (MAPS.parents[1] / "deploy" / "systemd" / "misc-agent@.service").read_text()
    assert "RestartPreventExitStatus=2 4" in unit
