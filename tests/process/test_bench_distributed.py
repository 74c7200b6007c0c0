"""misc-bench distributed / viewer: real processes, real Zenoh on 127.0.0.1, small and fast."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from misc_world.bench.distributed import latency_stats, main, write_open_map, zenoh_pingpong
from misc_world.bench.main import main as bench_main


def test_latency_stats():
    st = latency_stats([0.004, 0.001, 0.002, 0.003])
    assert st["n"] == 4 and st["mean"] == pytest.approx(0.0025) and st["median"] == pytest.approx(0.0025)
    assert st["p95"] == 0.004 and st["max"] == 0.004
    assert latency_stats([])["mean"] is None


def test_open_map_file_loads(tmp_path: Path):
    from misc_world.floorplan import load

    plan = load(str(write_open_map(5, 7, tmp_path)))
    assert (plan.rows, plan.cols) == (5, 7) and not plan.blocked.any()


@pytest.mark.timeout(60)
def test_pingpong_and_fanout_through_a_router(tmp_path: Path):
    r = zenoh_pingpong(300, 100, 30, warmup=5, work=tmp_path, fanout=(2,))
    for st in (r["raw"], r["queued"], r["fanout"][2]):
        assert st["n"] >= 10 and 0 < st["median"] <= st["p95"] <= st["max"] < 2.0
    # every process it started (router, echoes: their arguments name this process's prefix) is gone
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert f"misc-bench/pingpong/{os.getpid()}" not in ps


@pytest.mark.timeout(120)
def test_quick_run_prints_the_ratio_and_latency_rows(tmp_path: Path, capsys):
    out_json = tmp_path / "bench.json"
    rc = bench_main(["distributed", "--quick", "--pings", "40", "--json", str(out_json), "--keep",
                     str(tmp_path / "work")])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "$ misc-bench distributed --quick" in text
    assert "ratio (run)" in text and "misc-sim --world-engine grid" in text
    assert "Zenoh ping-pong" in text and "world tick, grid engine" in text
    assert "K agent processes on an open 20 x 20 map" in text
    data = json.loads(out_json.read_text())
    dist = data["distributed"]["grid"]
    assert dist["complete"] and dist["rc"] == 0 and dist["tick"]["n"] == dist["ticks"] > 0
    assert dist["run_s"] > data["inprocess"]["wall_s"] > 0  # the ratio's two figures
    assert data["pingpong"]["raw"]["mean"] > 0
    assert [r["robots"] for r in data["scale"]["rows"]] == [1, 2]
    assert all(r["complete"] for r in data["scale"]["rows"])


def test_bad_options():
    assert main(["distributed", "--engines", "warp"]) == 2
    assert main(["distributed", "--scale", "0,x"]) == 2
    assert main(["nothing"]) == 2
