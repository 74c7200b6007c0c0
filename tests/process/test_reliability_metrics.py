"""Issue 11 item 11: the repetition metric means something at every tick and at the end of any run,
and neither the report nor the live Rerun plot ever shows it below 0.  Real misc-sim runs (grid engine
in one process, and the distributed system over Zenoh on 127.0.0.1), recordings read back."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from misc_mapstore.viz.stream import read_rrd

BIN = Path(sys.executable).parent


def sim(tmp_path: Path, *args: str, timeout: float = 240) -> tuple[int, dict, dict]:
    rep, rrd = tmp_path / "r.json", tmp_path / "run.rrd"
    r = subprocess.run([str(BIN / "misc-sim"), *args, "--report", str(rep), "--rrd", str(rrd)],
                       capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    return r.returncode, json.loads(rep.read_text()), read_rrd(rrd)


def series(contents: dict, entity: str = "metrics/repetition") -> list[float]:
    return [float(x) for row in contents[entity] for x in row.components.get("Scalars:scalars", [])]


@pytest.mark.timeout(120)
def test_one_tick_run_has_a_repetition_in_0_1_and_no_paper_figure(tmp_path):
    rc, rep, rrd = sim(tmp_path, "--engine", "grid", "--map", "gates", "--robots", "3", "--max-ticks", "1")
    assert rc == 1 and not rep["complete"]
    assert 0.0 <= rep["repetition_rate"] <= 1.0 and rep["paper_repetition_rate"] is None
    assert rep["repeated_moves"] <= rep["total_moves"]
    vals = series(rrd)
    assert vals and min(vals) >= 0.0


@pytest.mark.timeout(120)
def test_complete_run_has_both_figures(tmp_path):
    rc, rep, rrd = sim(tmp_path, "--engine", "grid", "--map", "gates", "--robots", "3")
    assert rc == 0 and rep["complete"]
    n, moves = rep["coverable_cells"], rep["total_moves"]
    assert rep["paper_repetition_rate"] == pytest.approx(max(0.0, (moves - n) / n), abs=1e-6)
    assert rep["repetition_rate"] == pytest.approx(rep["repeated_moves"] / moves, abs=1e-6)
    vals = series(rrd)
    assert min(vals) >= 0.0 and vals[-1] == pytest.approx(rep["repetition_rate"], abs=1e-6)


@pytest.mark.timeout(180)
def test_distributed_live_plot_never_below_0(tmp_path):
    rc, rep, rrd = sim(tmp_path, "--map", "gates", "--robots", "2", "--max-ticks", "4", "--timeout", "120")
    assert rc == 1 and not rep["complete"] and rep["paper_repetition_rate"] is None
    assert 0.0 <= rep["repetition_rate"] <= 1.0
    vals = series(rrd)
    assert vals and min(vals) >= 0.0
