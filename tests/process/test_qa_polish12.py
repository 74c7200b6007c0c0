"""QA polish (session 12): small user-facing defects, against the real programs (processes on 127.0.0.1)."""

from __future__ import annotations

from conftest import module_cmd

AGENT = "misc_agent.agent"
CTL = "misc_world.launch.ctl"
SIM = "misc_world.launch.sim"
WORLD = "misc_world.node.cli"
STORE = "misc_world.launch.mapstore"
BENCH = "misc_world.bench.main"


def _one_line(procs, name: str, p, status: int = 2) -> str:
    assert p.wait(timeout=60) == status, procs.log(name)[-3000:]
    lines = procs.log(name).strip().splitlines()
    assert len(lines) == 1, lines[:5]
    return lines[0]


def test_a_negative_cell_is_refused_naming_the_option_not_taken_for_an_option(procs):
    # before: "argument --start: expected one argument" (argparse took -1,2 for an unknown option)
    why = "expected ROW,COL, two non-negative integers (0-based row and column) (see --help)"
    runs = {"agent": (AGENT, "--robot", "1", "--start", "-1,2"),
            "agent-eq": (AGENT, "--robot", "1", "--start=-1,2"),
            "ctl": (CTL, "add", "3", "--at", "-1,1"),
            "ctl-col": (CTL, "add", "3", "--at", "1,-1")}
    for tag, (module, *argv) in runs.items():
        line = _one_line(procs, tag, procs.start(tag, module_cmd(module, *argv)))
        opt, value = (argv[-1].split("=", 1) if "=" in argv[-1] else argv[-2:])
        assert f"error: argument {opt}: bad cell {value!r}: {why}" in line, (tag, line)


def test_an_empty_map_name_is_said_so_with_the_built_ins(procs, tmp_path):
    # before: ": is a directory, not a map file" (Path('') is the working directory)
    from misc_world.floorplan import builtin_names

    why = (f"the map name is empty: give a built-in map ({', '.join(builtin_names())}) "
           "or a map file (.txt, .yaml, .json)")
    runs = {"sim": (SIM, "--map", "", "--log-dir", str(tmp_path / "logs")),
            "grid": (SIM, "--engine", "grid", "--map", ""),
            "show": (WORLD, "show", ""),
            "run": (WORLD, "run", "--map", "", "--connect", "tcp/127.0.0.1:9"),
            "store": (STORE, "--listen", "tcp/127.0.0.1:0", "--run", "p12", "--map", "")}
    for tag, (module, *argv) in runs.items():
        line = _one_line(procs, tag, procs.start(tag, module_cmd(module, *argv)))
        assert line.endswith(why) and "directory" not in line, (tag, line)
    assert not (tmp_path / "logs" / "mapstore.log").exists()  # said before anything started


def test_every_bad_input_line_of_misc_bench_names_the_program_and_subcommand(procs):
    # before: "--robots: expected positive integers, got '0'" (team; algorithm, physics, micro, distributed
    # alike); viewer --robots 0 measured 0 robots and said TOO SLOW (status 1); viewer/ros2 --map nosuch a
    # traceback; ros2 printed argparse's usage over two lines
    cases = {"team": (["team", "--robots", "0"], "--robots: expected positive integers, got '0'"),
             "team-maps": (["team", "--maps", "nosuch"], "--maps: unknown built-in map(s) nosuch"),
             "algorithm": (["algorithm", "--jobs", "0"], "--jobs and --repeat must be at least 1"),
             "physics": (["physics", "--ticks", "0"], "--ticks must be at least 1"),
             "micro": (["micro", "--only", "x"], "--only: unknown part 'x'"),
             "distributed": (["distributed", "--robots", "0"], "--robots and --repeat must be at least 1"),
             "viewer": (["viewer", "--robots", "0"], "argument --robots: must be >= 1, got '0'"),
             "viewer-map": (["viewer", "--map", "nosuch"], "nosuch: no such map file or built-in map"),
             "viewer-dist": (["viewer", "distributed", "--map", "nosuch"], "nosuch: no such map file"),
             "ros2": (["ros2", "--bogus"], "unrecognized arguments: --bogus"),
             "ros2-map": (["ros2", "--map", "nosuch"], "nosuch: no such map file or built-in map")}
    for tag, (argv, words) in cases.items():
        p = procs.start(tag, module_cmd(BENCH, *argv))
        assert p.wait(timeout=60) == 2, procs.log(tag)[-3000:]
        err = [x for x in procs.log(tag).strip().splitlines() if not x.startswith(("$ ", "  git "))]
        assert len(err) == 1 and err[0].startswith(f"misc-bench {argv[0]}: {words}"), (tag, err[:5])


def test_agent_dump_map_that_cannot_be_written_is_refused_before_it_joins(procs, tmp_path):
    # before: the agent joined, ran its robot, and only at exit logged "cannot write the replica to DIR"
    (tmp_path / "file").write_text("x")
    cases = {"dir": (str(tmp_path), "it is a directory"),
             "parent-file": (str(tmp_path / "file" / "map.msgpack"), f"{tmp_path / 'file'} is not a directory")}
    for tag, (path, why) in cases.items():
        p = procs.start(tag, module_cmd(AGENT, "--robot", "1", "--run", "p12", "--connect", "tcp/127.0.0.1:9",
                                        "--spawn-timeout", "1", "--dump-map", path))
        assert _one_line(procs, tag, p) == f"misc-agent: cannot write --dump-map {path}: {why}", tag


def test_an_agent_stopped_by_ctrl_c_says_so_with_its_robots_state(system, procs):
    # before: status 0 and nothing after "has a body at ..." (the world, the store, misc-sim say they stopped)
    import signal

    s = system("pillars", robots=2)  # the world waits for robot 2: robot 1 has a body, the run not started
    s.start_store()
    s.connect()
    s.start_world()
    a = s.start_agent("1")
    m = procs.wait_line(a, r"robot 1 has a body at \[(\d+), (\d+)\] heading (\d)", timeout=30)
    a.send_signal(signal.SIGINT)
    assert a.wait(timeout=30) == 0, procs.log("agent-1")[-3000:]
    last = procs.log("agent-1").strip().splitlines()[-1]
    assert last.endswith(f"INFO robot 1: stopped (SIGINT) before the run started: at [{m[1]}, {m[2]}] heading "
                         f"{m[3]}, phase boundary"), last
    # in the run: the tick it was stopped at
    b = s.start_agent("2")
    c = s.start_agent("1")  # back after its lease: the run starts
    procs.wait_line(c, r"robot 1: first plan at tick", timeout=60)
    b.send_signal(signal.SIGTERM)
    assert b.wait(timeout=30) == 0, procs.log("agent-2")[-3000:]
    last = procs.log("agent-2").strip().splitlines()[-1]
    assert " INFO robot 2: stopped (SIGTERM) at tick " in last and "heading" in last and ", phase " in last, last


def test_an_agent_whose_robot_the_operator_killed_says_so_in_one_line(system, procs):
    # before: two warnings, "the world failed this robot at tick N; re-syncing and asking to rejoin" and
    # "the world failed this robot: robot 2 already joined this run (status failed) and cannot rejoin"
    s = system("pillars", robots=2)
    s.start_all()
    procs.wait_line(s.agents["2"], r"robot 2: first plan at tick", timeout=60)
    ans = s.ctl("kill", "2")
    assert ans["ok"], ans
    assert s.agents["2"].wait(timeout=30) == 4, procs.log("agent-2")[-3000:]
    warned = [x.split(" WARNING ", 1)[1] for x in procs.log("agent-2").splitlines() if " WARNING " in x]
    assert warned == [f"robot 2: killed by the operator at tick {ans['tick']} (misc-ctl kill): a killed robot "
                      "cannot rejoin; ending"], warned
