"""misc-sim's own checks of --robots, --kill and --add (both engines): one line, status 2."""

from __future__ import annotations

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


def test_a_report_or_figure_that_cannot_be_written_is_said_before_the_run(capsys, tmp_path):
    # before: the run went to its end, then a FileNotFoundError traceback and no report (status 1)
    (tmp_path / "file").write_text("")
    for opt, path, why in (("--report", "/proc/nope/r.json", "No such file or directory"),
                           ("--report", str(tmp_path), "it is a directory"),
                           ("--figure", str(tmp_path / "file" / "f.png"), "is not a directory")):
        err = _error(capsys, opt, path)
        assert err.startswith(f"misc-sim: error: cannot write {opt} {path}: ") and why in err, err
    args = parse_args(["--map", "open", "--report", str(tmp_path / "new" / "r.json")])
    assert args.report and (tmp_path / "new").is_dir()  # the directory is made, as the run would
