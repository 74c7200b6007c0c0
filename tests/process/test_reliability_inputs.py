"""Issue 11 item 10 (and the command-line half of item 7): bad numeric input to misc-sim (both
engines), misc-world run and misc-mapstore is one line on stderr and status 2, before any process
starts (misc-sim's --log-dir, where every child's output would go, is never created)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent

BAD_SIM = [
    ["--robot-diameter", "inf"], ["--robot-diameter", "nan"], ["--robot-diameter", "0"],
    ["--robot-diameter", "-1"], ["--max-ticks", "-1"], ["--max-ticks", "0"], ["--deadline", "0"],
    ["--deadline", "nan"], ["--timeout", "-5"], ["--timeout", "inf"], ["--rtf", "0"], ["--rtf", "inf"],
    ["--rejoin-grace", "-1"], ["--add", "4@10", "--add", "4@20"],
]


def one_line_status_2(cmd: list[str]) -> str:
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert r.returncode == 2, (cmd, r.returncode, r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, (cmd, r.stderr)
    return lines[0]


ISSUE_CASES = [["--robot-diameter", "inf"], ["--max-ticks", "-1"], ["--deadline", "0"], ["--timeout", "-5"],
               ["--add", "4@10", "--add", "4@20"]]


@pytest.mark.parametrize("bad", ISSUE_CASES, ids=lambda b: " ".join(b))
def test_misc_sim_bad_numbers_as_a_process(tmp_path, bad):
    """The issue's commands, as processes: nothing is started (the log dir stays absent)."""
    logs = tmp_path / "logs"
    line = one_line_status_2([str(BIN / "misc-sim"), "--map", "gates", "--log-dir", str(logs),
                              "--report", str(tmp_path / "r.json"), *bad])
    assert line.startswith("misc-sim: error:") and bad[0] in line, line
    assert not logs.exists() and not (tmp_path / "r.json").exists()


def test_grid_engine_refuses_an_infinite_diameter(tmp_path):
    line = one_line_status_2([str(BIN / "misc-sim"), "--map", "gates", "--engine", "grid",
                              "--report", str(tmp_path / "r.json"), "--robot-diameter", "inf"])
    assert "--robot-diameter" in line and not (tmp_path / "r.json").exists()


@pytest.mark.parametrize("engine", ["physics", "grid"])
@pytest.mark.parametrize("bad", BAD_SIM, ids=lambda b: " ".join(b))
def test_misc_sim_bad_numbers(tmp_path, capsys, engine, bad):
    """Every variant, through misc-sim's main in this process (a process each would cost ~3 s)."""
    from misc_world.launch.sim import main

    logs = tmp_path / "logs"
    with pytest.raises(SystemExit) as e:
        main(["--map", "gates", "--engine", engine, "--log-dir", str(logs), "--report", str(tmp_path / "r.json"),
              *bad])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("misc-sim: error:") and bad[0] in err[0], err
    assert not logs.exists() and not (tmp_path / "r.json").exists()


@pytest.mark.parametrize("bad", [["--robot-diameter", "inf"], ["--max-ticks", "-1"], ["--deadline", "0"],
                                 ["--rtf", "nan"], ["--rejoin-grace", "-2"], ["--linger", "-1"]],
                         ids=lambda b: " ".join(b))
def test_misc_world_run_bad_numbers(bad):
    line = one_line_status_2([str(BIN / "misc-world"), "run", "--map", "gates", "--connect",
                              "tcp/127.0.0.1:9", *bad])
    assert line.startswith("misc-world run: error:") and bad[0] in line, line


def test_misc_mapstore_bad_diameter():
    line = one_line_status_2([str(BIN / "misc-mapstore"), "--map", "gates", "--robot-diameter", "inf",
                              "--listen", "tcp/127.0.0.1:9"])
    assert "--robot-diameter" in line


def test_misc_sim_log_dir_that_cannot_be_made(tmp_path, capsys):
    # before: misc-sim --log-dir /proc/x (or under a file) died in a FileNotFoundError / NotADirectoryError
    # traceback, status 1 (misc-sim's main in this process: it returns before any child starts)
    from misc_world.launch.sim import main

    (tmp_path / "file").write_text("")
    assert main(["--map", "gates", "--log-dir", str(tmp_path / "file" / "logs"), "--report",
                 str(tmp_path / "r.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("misc-sim: cannot write --log-dir"), err


@pytest.mark.parametrize("opt", ["--rrd", "--mcap"])
def test_misc_world_run_output_paths_checked_at_start(tmp_path, opt):
    # before: --rrd gave a warning and no recording; --mcap's misc-ros2 exited 2 at its start while the
    # world went on waiting for robots, saying so only when it ended
    (tmp_path / "file").write_text("")
    bad = str(tmp_path / "file" / "out")
    line = one_line_status_2([str(BIN / "misc-world"), "run", "--map", "gates", "--connect", "tcp/127.0.0.1:9",
                              "--connect-timeout", "1", opt, bad])
    assert f"cannot write {opt} {bad}" in line, line


def test_misc_sim_mcap_path_checked_at_start(tmp_path, capsys):
    from misc_world.launch.sim import main

    (tmp_path / "file").write_text("")
    with pytest.raises(SystemExit) as e:
        main(["--map", "gates", "--mcap", str(tmp_path / "file" / "r.mcap")])
    assert e.value.code == 2 and "cannot write --mcap" in capsys.readouterr().err
