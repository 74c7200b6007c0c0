"""misc-bench distributed / viewer: real processes, real Zenoh on 127.0.0.1, small and fast."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from conftest import processes_with

from misc_world.bench.distributed import figures, latency_stats, main, write_open_map, zenoh_pingpong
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
    r = zenoh_pingpong(300, 100, 30, warmup=5, work=tmp_path, fanout=(2,), skeleton_cpu_for=2, direct=(2,))
    for st in (r["raw"], r["queued"], r["fanout"][2], r["direct"][2]):
        assert st["n"] >= 10 and 0 < st["median"] <= st["p95"] <= st["max"] < 2.0
    # every process it started (router, echoes: their arguments name this process's prefix) is gone
    assert not processes_with(f"misc-bench/pingpong/{os.getpid()}")  # (from /proc: no procps needed)


@pytest.mark.timeout(240)
def test_quick_run_prints_the_ratio_and_latency_rows(tmp_path: Path, capsys):
    out_json = tmp_path / "bench.json"
    # a small map for the ratio and latency runs (the benchmark's default is the paper plan): the test
    # checks that every figure is measured and named, not the figures
    rc = bench_main(["distributed", "--quick", "--pings", "40", "--map", "tee1", "--json", str(out_json), "--keep",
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
    fig = data["figures"]  # every printed figure under a stable name
    assert fig["schema"] == "misc-bench-distributed-figures/1"
    for name in ("pingpong.raw.mean_ms", "pingpong.queued.p95_ms", "skeleton.k1.mean_ms", "skeleton.k2.median_ms",
                 "distributed.grid.tick.mean_ms", "distributed.grid.tick.median_ms", "distributed.grid.tick.p95_ms",
                 "distributed.grid.run_s", "distributed.grid.command_s", "command_grid.command_s",
                 "inprocess.run_s", "scale.k1.tick.mean_ms", "scale.k2.tick.p95_ms", "scale.k2.run_s",
                 "scale.k2.command_s", "ratio.distributed.grid.tick_over_pingpong", "ratio.scale.k2.tick_over_skeleton"):
        assert isinstance(fig[name], (int, float)) and fig[name] > 0, name
    assert fig["distributed.grid.tick.mean_ms"] == pytest.approx(1e3 * dist["tick"]["mean"])
    assert data["big_k"]["run"]["complete"] and fig["big_k.k2.complete"] is True
    assert fig["big_k.k2.agent_rss_mb"] > 10 and fig["scale.k2.agent_rss_max_mb"] >= fig["scale.k2.agent_rss_mb"]
    assert "2 agent processes on an open 10 x 10 map" in text


def test_bad_options():
    assert main(["distributed", "--engines", "warp"]) == 2
    assert main(["distributed", "--scale", "0,x"]) == 2
    assert main(["nothing"]) == 2


def test_figures_names_every_printed_figure():
    st = {"n": 10, "mean": 0.002, "median": 0.0015, "p95": 0.004, "max": 0.005}

    def run(k, cpu):
        return {"robots": k, "complete": True, "rc": 0, "ticks": 100, "moves": 90, "run_s": 1.5, "wall_s": 4.0,
                "tick": st, "wait": st, "step": st, "cpu": {"ms_per_tick": {"agent": cpu, "world": 1.0}, "cores": 1.2},
                "inprocess": {"wall_s": 0.1}}

    payload = {"message_sizes": {"request": 300, "reply": 100}, "pingpong": {
        "raw": {**st, "mean": 0.001}, "queued": st, "fanout": {4: st, 16: {**st, "mean": 0.004}},
        "skeleton_cpu": {"echo": 1.0, "pinger": 0.5, "router": 0.5}, "direct": {16: {**st, "mean": 0.003}},
        "direct_cpu": {"echo": 1.0, "pinger": 0.5, "router": 0.25}},
        "inprocess": {"complete": True, "ticks": 100, "wall_s": 0.2, "tick_s": 0.002},
        "command_grid": run(3, 1.0), "distributed": {"grid": run(3, 2.0)},
        "scale": {"size": 60, "rows": [run(4, 3.0), run(16, 11.0)]}}
    fig = figures(payload)
    assert fig["pingpong.raw.mean_ms"] == pytest.approx(1.0) and fig["skeleton.k16.mean_ms"] == pytest.approx(4.0)
    assert fig["skeleton.cpu_ms_per_tick"] == pytest.approx(2.0) and fig["message.request_bytes"] == 300
    assert fig["skeleton_direct.k16.mean_ms"] == pytest.approx(3.0)
    assert fig["ratio.skeleton_direct.k16.over_skeleton"] == pytest.approx(0.75)
    assert fig["skeleton_direct.cpu_ms_per_tick"] == pytest.approx(1.75)
    assert fig["distributed.grid.tick.median_ms"] == pytest.approx(1.5)
    assert fig["distributed.grid.tick.p95_ms"] == pytest.approx(4.0)
    assert fig["distributed.grid.cpu_ms_per_tick"] == pytest.approx(3.0)
    assert fig["distributed.grid.cpu_ms_per_tick.agent"] == pytest.approx(2.0)
    assert fig["scale.k16.run_s"] == 1.5 and fig["scale.k16.command_s"] == 4.0 and fig["scale.k16.inprocess_s"] == 0.1
    assert fig["ratio.distributed.grid.tick_over_pingpong"] == pytest.approx(2.0)
    assert fig["ratio.scale.k16.tick_over_skeleton"] == pytest.approx(0.5)
    assert fig["ratio.scale.cpu_k16_over_k4"] == pytest.approx(12.0 / 4.0)
    assert figures({}) == {"schema": "misc-bench-distributed-figures/1"}
