"""``misc-world show``: output, and every bad input exits 2 with one line on stderr."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import MAPS

from misc_world.node.cli import build_parser, main

YAML = ("image: {image}\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n")


def run_cli(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_show_paper(capsys):
    rc, out, err = run_cli(capsys, "show", "paper")
    assert rc == 0 and err == ""
    lines = out.splitlines()
    grid = lines[:35]
    assert all(len(line) == 45 and set(line) <= set("#.123") for line in grid)
    assert "grid:       35 rows x 45 cols" in out
    coverable = int(next(line for line in lines if line.startswith("coverable:")).split()[1])
    assert 1061 <= coverable <= 1173
    assert "".join(grid).count("1") == 1


def test_show_with_robots_and_override(capsys):
    rc, out, _ = run_cli(capsys, "show", str(MAPS / "rooms.txt"), "--robots", "3", "--start", "2=3,3")
    assert rc == 0
    assert out.splitlines()[3][3] == "2"
    assert "starts:     1=1,1, 2=3,3, 3=" in out


def test_show_ros_with_robot_diameter(capsys):
    rc, out, _ = run_cli(capsys, "show", str(MAPS / "tiny.yaml"), "--robot-diameter", "0.1")
    assert rc == 0 and "6 rows x 8 cols" in out and "cell size:  0.1" in out


def test_show_edge_blocked_pairs(capsys):
    rc, out, _ = run_cli(capsys, "show", str(MAPS / "thin_wall.json"))
    assert rc == 0 and "edge-blocked pairs: 1" in out


def test_maps_lists_builtins(capsys):
    rc, out, _ = run_cli(capsys, "maps")
    assert rc == 0 and out.startswith("paper")


def _bad_inputs(tmp: Path) -> list[tuple[list[str], str]]:
    (tmp / "ragged.txt").write_text("...\n..\n")
    (tmp / "char.txt").write_text("..\n.x\n")
    (tmp / "empty.txt").write_text("")
    (tmp / "dup.txt").write_text("1.\n.1\n")
    (tmp / "full.txt").write_text("##\n##\n")
    (tmp / "ok.txt").write_text("1.\n.#\n")
    (tmp / "noimage.yaml").write_text(YAML.format(image="gone.pgm"))
    (tmp / "text.pgm").write_text("hello")
    (tmp / "notimage.yaml").write_text(YAML.format(image="text.pgm"))
    (tmp / "nokey.yaml").write_text(YAML.format(image="text.pgm").replace("resolution: 0.05\n", ""))
    (tmp / "bad.json").write_text("{")
    return [
        (["show", str(tmp / "ragged.txt")], f"{tmp / 'ragged.txt'}:2:3: ragged"),
        (["show", str(tmp / "char.txt")], f"{tmp / 'char.txt'}:2:2: unknown character"),
        (["show", str(tmp / "empty.txt")], f"{tmp / 'empty.txt'}: empty"),
        (["show", str(tmp / "dup.txt")], f"{tmp / 'dup.txt'}:2:2: duplicate start"),
        (["show", str(tmp / "full.txt")], f"{tmp / 'full.txt'}: map has no free cell"),
        (["show", str(tmp / "ok.txt"), "--start", "1=1,1"], "is a blocked cell"),
        (["show", str(tmp / "ok.txt"), "--start", "1=5,5"], "outside"),
        (["show", str(tmp / "ok.txt"), "--robots", "2", "--start", "2=0,0"], "both start"),
        (["show", str(tmp / "noimage.yaml")], f"{tmp / 'noimage.yaml'}: image"),
        (["show", str(tmp / "notimage.yaml")], "not a readable image"),
        (["show", str(tmp / "nokey.yaml")], "missing key 'resolution'"),
        (["show", str(tmp / "bad.json")], f"{tmp / 'bad.json'}:1:2: bad JSON"),
        (["show", str(tmp / "nothere.txt")], "no such map file"),
        (["show", "not-a-builtin"], "no such map file or built-in map"),
    ]


def test_every_bad_input_exits_2_with_one_line(capsys, tmp_path):
    for argv, expected in _bad_inputs(tmp_path):
        rc, out, err = run_cli(capsys, *argv)
        assert rc == 2, argv
        assert out == ""
        assert err.count("\n") == 1 and err.startswith("misc-world: error: "), err
        assert expected in err, (argv, err)
        assert "Traceback" not in err


def test_bad_start_syntax_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as info:
        main(["show", "open", "--start", "one=1,2"])
    assert info.value.code == 2
    assert "expected ID=ROW,COL" in capsys.readouterr().err


def test_run_subcommand_arguments():
    args = build_parser().parse_args(["run", "--map", "paper", "--connect", "tcp/127.0.0.1:7447",
                                      "--connect", "tcp/127.0.0.1:7448", "--start", "1=2,3"])
    assert args.connect == ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"]
    assert args.listen == [] and args.run == "misc" and args.robots == 0
    assert (args.clock, args.rtf, args.deadline, args.max_ticks) == ("lockstep", 1.0, 2.0, None)
    assert (args.seed, args.engine, args.report, args.robot_diameter) == (0, "physics", None, None)
    assert args.start == [("1", (2, 3))]
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run"])  # --map is required


def test_console_entry_exits_2_without_traceback(tmp_path):
    (tmp_path / "bad.txt").write_text("..\n.?\n")
    proc = subprocess.run([sys.executable, "-m", "misc_world.node.cli", "show", str(tmp_path / "bad.txt")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"misc-world: error: {tmp_path / 'bad.txt'}:2:2: unknown character '?' " \
                                  "(expected '#', '.' or 1-9)"
    assert proc.stdout == ""


def test_large_maps_still_print(capsys, tmp_path):
    (tmp_path / "big.txt").write_text("\n".join(["." * 300] * 200) + "\n")
    rc, out, _ = run_cli(capsys, "show", str(tmp_path / "big.txt"))
    assert rc == 0 and len(out.splitlines()[199]) == 300
    assert np.isclose(float(out.split("coverable:")[1].split()[0]), 60000)


def test_run_with_a_report_that_cannot_be_written_exits_2_before_connecting(capsys, tmp_path):
    # before: the world ran the whole run, then died in a traceback writing the report
    rc, out, err = run_cli(capsys, "run", "--map", "open", "--connect", "tcp/127.0.0.1:1",
                           "--report", "/proc/nope/r.json")
    assert rc == 2 and out == ""
    assert err.strip() == "misc-world: cannot write --report /proc/nope/r.json: No such file or directory"


def test_run_with_no_endpoint_is_a_client_of_the_local_router(capsys):
    # before: a peer session with no endpoint (scouting off): it waited for robots nobody could send
    from misc_mapstore.zenoh_cfg import default_connect
    from misc_world.node.options import options_from_args

    args = build_parser().parse_args(["run", "--map", "paper"])
    default_connect(args)  # as run_main does
    assert args.connect == ["tcp/127.0.0.1:7447"] and options_from_args(args).mode == "client"
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    assert "either: tcp/127.0.0.1:7447)" in " ".join(capsys.readouterr().out.split())


def test_free_cells_no_robot_can_reach_are_named_before_the_run(capsys, tmp_path):
    """A room no robot can drive into from the starts (closed, or behind a door narrower than the robot)
    is not coverable: the run is complete without it.  Before, misc-sim and misc-world show said nothing
    of it (only show's free > coverable); now one note line, in the run's spec and in show, and none
    where a start or an add with a cell stands in the room."""
    from misc_world.core.spec import Add, run_spec
    from misc_world.launch.sim import main as sim_main

    f = tmp_path / "two.txt"
    f.write_text("#########\n#...#...#\n#...#...#\n#########\n")
    spec = run_spec(str(f), 1)
    assert len(spec.notes) == 1 and spec.notes[0].startswith("6 of the 12 free cells lie where no robot can drive")
    assert run_spec(str(f), 2, starts=["2=1,5"]).notes == ()
    assert run_spec(str(f), 1, adds=[Add("2", 5, (1, 5))]).notes == ()
    assert run_spec("paper", 3).notes == ()
    assert main(["show", str(f)]) == 0
    out = capsys.readouterr().out
    assert "note:       6 of the 12 free cells lie where no robot can drive from its start" in out
    assert sim_main(["--engine", "grid", "--map", str(f), "--robots", "1", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert err.count("note:") == 1 and "6 of the 12 free cells" in err and "--start ID=ROW,COL" in err
