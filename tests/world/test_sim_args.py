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
