"""misc-sim's own checks of --robots, --kill, --add, --report and --figure (both engines): one line, status 2;
and the options of every program: each has a help text, each number is checked."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from misc_world.launch.sim_args import parse_args


def _error(capsys, *argv: str) -> str:
    with pytest.raises(SystemExit) as info:
        parse_args(["--map", "open", *argv])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("misc-sim: error: "), err
    return err


def test_robots_0_needs_an_add_at_tick_0(capsys):
    # before: the distributed world waited for a first robot that misc-sim started only at tick 5 (its
    # clock never ran: a hang until --timeout); the grid engine ended at once, 0 of 0 cells, incomplete
    err = _error(capsys, "--robots", "0", "--add", "1@5")
    assert "--robots 0" in err and "tick 0" in err and "1@5" in err
    args = parse_args(["--map", "open", "--robots", "0", "--add", "1@0", "--add", "2@5"])
    assert [a.robot for a in args.add_events] == ["1", "2"]


def test_a_kill_of_an_added_robot_comes_after_its_add(capsys):
    # before: --add 2@3 --kill 2@3 (or 2@1) killed nobody (the robot was not there yet) and robot 2
    # then covered its share, status done, without a word
    for kill in ("2@3", "2@1"):
        err = _error(capsys, "--robots", "1", "--add", "2@3", "--kill", kill)
        assert f"--kill {kill}" in err and "joins at tick 3" in err
    args = parse_args(["--map", "open", "--robots", "1", "--add", "2@3", "--kill", "2@4"])
    assert [(k.robot, k.tick) for k in args.kill_events] == [("2", 4)]


def test_an_add_or_kill_the_run_cannot_reach_before_its_max_ticks_is_refused(capsys):
    # before: --add 2@40 --max-ticks 30 ran the clock to tick 30 (an add into a room nobody reaches: every
    # tick to the limit), then said 'robot 2 never joined' (QA session 14)
    err = _error(capsys, "--robots", "1", "--add", "2@40", "--max-ticks", "30")
    assert err.endswith("--add 2@40: the run stops at tick 30 at the latest (--max-ticks): give an earlier tick "
                        "or a larger --max-ticks (see --help)"), err
    err = _error(capsys, "--robots", "2", "--kill", "2@30", "--max-ticks", "30")
    assert "--kill 2@30: the run stops at tick 30" in err
    args = parse_args(["--map", "open", "--robots", "1", "--add", "2@29", "--kill", "1@29", "--max-ticks", "30"])
    assert args.add_events[0].tick == 29 and args.kill_events[0].tick == 29


def test_a_robot_killed_twice_or_added_twice_is_refused(capsys):
    # before: --kill 2@10 --kill 2@20 was taken and the second kill ignored without a word
    err = _error(capsys, "--robots", "2", "--kill", "2@10", "--kill", "2@20")
    assert "robot 2 is killed twice" in err and "2@10" in err and "2@20" in err
    err = _error(capsys, "--robots", "2", "--add", "3@10", "--add", "3@20")
    assert "robot 3 is added twice" in err


def test_a_report_or_figure_that_cannot_be_written_is_said_before_the_run(capsys, tmp_path):
    # before: the run went to its end, then a FileNotFoundError traceback and no report (status 1); an
    # --rrd there: a warning, no recording, status 0
    (tmp_path / "file").write_text("")
    for opt, path, why in (("--report", "/proc/nope/r.json", "No such file or directory"),
                           ("--report", str(tmp_path), "it is a directory"),
                           ("--figure", str(tmp_path / "file" / "f.png"), "is not a directory"),
                           ("--rrd", "/proc/nope/run-{process}.rrd", "No such file or directory")):
        err = _error(capsys, opt, path)
        assert err.startswith(f"misc-sim: error: cannot write {opt} {path}: ") and why in err, err
    args = parse_args(["--map", "open", "--report", str(tmp_path / "new" / "r.json")])
    assert args.report and (tmp_path / "new").is_dir()  # the directory is made, as the run would


def _options_without_help(parser: argparse.ArgumentParser, name: str) -> list[str]:
    out = []
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub, sp in a.choices.items():
                out += _options_without_help(sp, f"{name} {sub}")
        elif a.option_strings and not isinstance(a, argparse._HelpAction) and not a.help:
            out.append(f"{name} {a.option_strings[0]}")
    return out


def test_every_option_of_every_program_says_what_it_does():
    # before: misc-sim --seed, --policy, --clock; misc-world run --seed, --clock, --engine; misc-agent
    # --policy, --log-level; misc-ctl add --policy: no help at all
    from misc_agent.agent import build_parser as agent
    from misc_mapstore.store.service import build_parser as store
    from misc_world.launch.ctl import build_parser as ctl
    from misc_world.launch.sim_args import build_parser as sim
    from misc_world.node.cli import build_parser as world
    from misc_world.ros2.node import build_parser as ros2

    missing = []
    for name, build in (("misc-sim", sim), ("misc-world", world), ("misc-agent", agent), ("misc-ctl", ctl),
                        ("misc-mapstore", store), ("misc-ros2", ros2)):
        missing += _options_without_help(build(), name)
    assert missing == []


def test_log_levels_and_agent_timeouts_are_checked(capsys):
    # before: --log-level LOUD was a ValueError traceback (misc-agent, misc-world run); misc-agent
    # --spawn-timeout nan tried to reach the router for ever
    from misc_agent.agent import build_parser as agent
    from misc_world.node.cli import main as world

    for argv in (["--robot", "1", "--log-level", "LOUD"], ["--robot", "1", "--spawn-timeout", "nan"],
                 ["--robot", "1", "--idle-timeout", "-1"]):
        with pytest.raises(SystemExit) as info:
            agent().parse_args(argv)
        assert info.value.code == 2 and "Traceback" not in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        world(["run", "--map", "paper", "--log-level", "LOUD"])
    assert info.value.code == 2 and "not a log level: 'LOUD'" in capsys.readouterr().err
    assert agent().parse_args(["--robot", "1", "--log-level", "debug"]).log_level == "DEBUG"


def test_store_and_ctl_numbers_are_checked(capsys):
    # before: misc-mapstore --compact-interval nan never compacted (-1: all the time), --fsync-interval
    # nan was taken; misc-ctl --timeout nan / --hold nan / --seconds nan went to Zenoh as they were
    from misc_mapstore.store.service import build_parser as store
    from misc_world.launch.ctl import build_parser as ctl

    for parser, argv in ((store, ["--compact-interval", "nan"]), (store, ["--compact-interval", "-1"]),
                         (store, ["--fsync-interval", "nan"]), (ctl, ["--timeout", "nan", "status"]),
                         (ctl, ["--timeout", "0", "status"]), (ctl, ["add", "4", "--hold", "nan"]),
                         (ctl, ["watch", "--seconds", "-1"]), (ctl, ["watch", "--count", "x"])):
        with pytest.raises(SystemExit) as info:
            parser().parse_args(argv)
        assert info.value.code == 2, argv
        assert "Traceback" not in capsys.readouterr().err
    assert store().parse_args(["--fsync-interval", "0"]).fsync_interval == 0.0


def test_a_figure_is_a_png_file(capsys, tmp_path):
    # before: --figure run.jpg (or a name with no suffix) wrote a PNG under that name without a word
    for name in ("run.jpg", "run"):
        err = _error(capsys, "--figure", str(tmp_path / name))
        assert "--figure writes a PNG" in err and ".png" in err and name in err
    assert parse_args(["--map", "open", "--figure", str(tmp_path / "Run.PNG")]).figure.endswith("Run.PNG")


def test_misc_ctl_takes_its_run_and_zenoh_options_after_the_command_too():
    from misc_world.launch.ctl import build_parser

    p = build_parser()
    # before: "misc-ctl: error: unrecognized arguments: --connect tcp/127.0.0.1:7447" (status 2)
    a = p.parse_args(["status", "--connect", "tcp/127.0.0.1:7000", "--run", "demo", "--timeout", "2"])
    assert (a.command, a.connect, a.run, a.timeout) == ("status", ["tcp/127.0.0.1:7000"], "demo", 2.0)
    a = p.parse_args(["--run", "demo", "add", "4", "--at", "3,1", "--connect", "tcp/127.0.0.1:7000"])
    assert (a.run, a.robot, a.at, a.connect, a.timeout) == ("demo", "4", (3, 1), ["tcp/127.0.0.1:7000"], 5.0)
    a = p.parse_args(["--connect", "tcp/127.0.0.1:7000", "kill", "2"])  # before the command: as it was
    assert (a.connect, a.run, a.mode, a.zenoh_config) == (["tcp/127.0.0.1:7000"], "misc", None, None)
    a = p.parse_args(["watch", "--run", "r", "misc/r/progress", "--count", "1"])
    assert (a.run, a.keyexpr, a.count, a.connect) == ("r", "misc/r/progress", 1, [])


def _options_with_a_silent_default(parser: argparse.ArgumentParser, name: str) -> list[str]:
    out = []
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub, sp in a.choices.items():
                out += _options_with_a_silent_default(sp, f"{name} {sub}")
        elif a.option_strings and a.default not in (None, False, [], argparse.SUPPRESS) and \
                "default" not in (a.help or ""):
            out.append(f"{name} {a.option_strings[0]} (default {a.default!r})")
    return out


def test_every_option_with_a_default_says_it_and_the_help_examples_parse():
    # before: misc-world run --policy, --linger; misc-mapstore --fsync-interval, --compact-interval said no
    # default; misc-sim and misc-world run --help had no example
    import shlex

    from misc_agent.agent import build_parser as agent
    from misc_mapstore.store.service import build_parser as store
    from misc_world.launch.ctl import build_parser as ctl
    from misc_world.launch.sim_args import build_parser as sim
    from misc_world.node.cli import build_parser as world
    from misc_world.ros2.node import build_parser as ros2

    silent = []
    for name, build in (("misc-sim", sim), ("misc-world", world), ("misc-agent", agent), ("misc-ctl", ctl),
                        ("misc-mapstore", store), ("misc-ros2", ros2)):
        silent += _options_with_a_silent_default(build(), name)
    assert silent == []
    parsers = {"misc-sim": sim(), "misc-ctl": ctl(), "misc-agent": agent(), "misc-mapstore": store(),
               "misc-world": world(), "misc-ros2": ros2()}
    run = next(a for a in parsers["misc-world"]._actions if isinstance(a, argparse._SubParsersAction)).choices["run"]
    examples = 0
    # misc-agent, misc-mapstore, misc-ros2 and misc-world itself had neither an example nor their exit statuses
    for text in (*(p.epilog for p in parsers.values()), run.epilog):
        assert text and "example" in text and "exit status: 0 " in text, text
        for line in text.splitlines():
            line = line.strip().rstrip("&")
            if line.startswith("for i in"):
                line = line.split("do ", 1)[1].split(" & done")[0].replace("$i", "1")
            words = shlex.split(line.split("   ")[0]) if line.startswith("misc-") else []
            if words:
                parsers[words[0]].parse_args(words[1:])  # SystemExit(2) on a bad example
                examples += 1
    assert examples >= 19


def test_the_store_takes_its_grid_and_cell_size_from_rows_cols_and_cell_size():
    """misc-sim hands its store the grid it loaded (--rows, --cols, --cell-size) rather than --map, so the
    store does not compute a geometric plan's ground truth again before it is ready."""
    from misc_mapstore.store.service import GridShape, build_parser, grid_shape

    def shape(*argv):
        return grid_shape(build_parser().parse_args(list(argv)), None)

    assert shape("--rows", "35", "--cols", "45", "--cell-size", "20") == GridShape(35, 45, 20.0)
    assert shape("--rows", "3", "--cols", "4") == GridShape(3, 4, 1.0)
    with pytest.raises(SystemExit, match="--cell-size goes with --rows and --cols"):
        shape("--map", "paper", "--cell-size", "20")
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--rows", "3", "--cols", "4", "--cell-size", "nan"])


@pytest.mark.parametrize("cmd,argv", [
    ("misc-ctl", []), ("misc-ctl", ["--run", "demo", "kill"]), ("misc-ctl", ["frob"]), ("misc-ctl", ["add"]),
    ("misc-ctl", ["status", "--bogus"]), ("misc-agent", []), ("misc-agent", ["--robot", "1", "--lease-ms", "x"]),
    ("misc-mapstore", ["--bogus"]), ("misc-ros2", ["--connect", "tcp/127.0.0.1:9"]),
])
def test_argument_errors_of_ctl_agent_store_and_ros2_are_one_line_status_2(cmd, argv, capsys):
    # before: argparse's usage lines (4 to 11 of them), then the error: misc-sim and misc-world said one line
    from misc_agent.agent import build_parser as agent
    from misc_mapstore.store.service import build_parser as store
    from misc_world.launch.ctl import build_parser as ctl
    from misc_world.ros2.node import build_parser as ros2

    build = {"misc-ctl": ctl, "misc-agent": agent, "misc-mapstore": store, "misc-ros2": ros2}[cmd]
    with pytest.raises(SystemExit) as e:
        build().parse_args(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"{cmd}") and ": error: " in err and err.rstrip().endswith("(see --help)"), err


def test_the_readme_fault_example_kills_and_adds_as_it_says(tmp_path, capsys):
    # README "Running and faults": its first command, with the grid engine; before, its add (5@200) came
    # after the run's end (tick 188): "robot 5 never joined", the example's own point missed
    import shlex

    from misc_world.launch.sim import main

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    line = next(x for x in readme.splitlines() if x.startswith("uv run misc-sim --engine grid --map gates"))
    argv = shlex.split(line.split("#")[0])[3:]
    argv[argv.index("--report") + 1] = str(tmp_path / "r.json")
    assert main([*argv, "--quiet"]) == 0, capsys.readouterr().err
    rep = json.loads((tmp_path / "r.json").read_text())
    kills = [argv[i + 1].split("@")[0] for i, a in enumerate(argv) if a == "--kill"]
    adds = [argv[i + 1].split("@")[0] for i, a in enumerate(argv) if a == "--add"]
    assert kills and adds
    for rid in kills:
        assert rep["robots"][rid]["status"] == "failed", rep["robots"][rid]
    for rid in adds:
        assert rid in rep["robots"] and rep["robots"][rid]["moves"] > 0, rep["robots"].keys()
    assert not [e for e in rep["events"] if e["event"] in ("add-never-joined", "add-refused")], rep["events"]
