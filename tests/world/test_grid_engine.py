"""The in-process grid engine and the planner on whole runs, checked independently (tests/pathcheck.py).

- every built-in map with K = 1..6: complete, the checker passes, two runs give the same report;
- both policies complete on the built-ins without faults;
- seeded random maps of every kind (misc_world.floorplan.mapgen), K = 1..5, random kills of up to K-1 robots at
  random ticks and random additions (with and without a cell), in batches of 10 seeds so that a
  failure names its seeds (reproduce one with ``scenario(seed)``);
- the checker itself catches tampered runs;
- the report schema of ARCHITECTURE.md, and ``misc-sim --engine grid`` exit statuses (0 complete,
  1 incomplete, 2 bad input) and byte-for-byte determinism, through the real command.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import random
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from pathcheck import assert_run_ok, check_run, run_traced, strip_wall_time

from misc_mapstore.protocol.messages import Action
from misc_world.core.spec import Add, Kill
from misc_world.floorplan import builtin_names, load
from misc_world.floorplan.groundtruth import coverable
from misc_world.floorplan.mapgen import KINDS, random_map
from misc_world.floorplan.starts import resolve_starts
from misc_world.launch.inprocess import RunConfig, run

BUILTINS = builtin_names()
SEEDS_PER_BATCH = 10
BATCHES = 30  # 300 random maps


def max_ticks_for(plan) -> int:
    """Generous for any sane run, small enough that a stalled run fails fast."""
    return 8 * int((~plan.blocked).sum()) + 400


def builtin_cfg(name: str, k: int, policy: str = "rejoin") -> RunConfig:
    plan = load(name)
    return RunConfig(plan=plan, starts=resolve_starts(plan, k), map_name=name, policy=policy,
                     max_ticks=max_ticks_for(plan))


def _json(report: dict) -> str:
    return json.dumps(strip_wall_time(report), indent=1)


# -- built-in maps ----------------------------------------------------------------------------------


@pytest.mark.parametrize("k", range(1, 7))
@pytest.mark.parametrize("name", BUILTINS)
def test_builtin_complete_checked_deterministic(name, k):
    cfg = builtin_cfg(name, k)
    res, trace = run_traced(cfg)
    assert_run_ok(cfg, res, trace, label=f"map {name} K={k}")
    again = run(builtin_cfg(name, k))
    assert _json(again.report) == _json(res.report), f"map {name} K={k}: two runs gave different reports"


@pytest.mark.parametrize("policy", ["paper", "rejoin"])
@pytest.mark.parametrize("name", BUILTINS)
def test_policies_complete_without_faults(name, policy):
    failures = []
    for k in (1, 2, 3, 4):
        cfg = builtin_cfg(name, k, policy)
        res, trace = run_traced(cfg)
        problems = check_run(cfg, res, trace)
        statuses = {rid: r["status"] for rid, r in res.report["robots"].items()}
        allowed = {"done", "stopped"} if policy == "paper" else {"done"}
        if set(statuses.values()) - allowed:
            problems.append(f"statuses {statuses} (allowed with policy {policy}: {sorted(allowed)})")
        if res.report["policy"] != policy:
            problems.append(f"report policy {res.report['policy']!r}")
        if problems:
            failures.append(f"K={k}: " + "; ".join(problems[:4]))
    assert not failures, f"map {name}, policy {policy}:\n  " + "\n  ".join(failures)


# -- random maps with kills and additions -----------------------------------------------------------


def scenario(seed: int) -> RunConfig:
    """The random run of one seed: map kind and K from the seed, kills of up to K-1 of the initial
    robots at random ticks, 0-2 additions at random ticks (half of them at a random coverable cell,
    which may be refused when occupied, half without a cell)."""
    kind = KINDS[seed % len(KINDS)]
    plan = random_map(seed, kind)
    rng = random.Random(seed * 7919 + 1)
    k = 1 + seed % 5
    starts = resolve_starts(plan, k)
    cov = coverable(plan, starts)
    n = int(cov.sum())
    horizon = max(2, n // k)  # roughly the ticks a fault-free run takes
    victims = rng.sample(sorted(starts), rng.randint(0, k - 1))
    kills = [Kill(r, rng.randrange(horizon)) for r in victims]
    cells = [(int(r), int(c)) for r, c in np.argwhere(cov)]
    adds = []
    for i in range(rng.randint(0, 2)):
        cell = rng.choice(cells) if rng.random() < 0.5 else None
        adds.append(Add(str(k + 1 + i), rng.randrange(horizon), cell))
    return RunConfig(plan=plan, starts=starts, map_name=plan.name, seed=seed, kills=kills, adds=adds,
                     max_ticks=max_ticks_for(plan))


def describe(cfg: RunConfig) -> str:
    kills = ",".join(f"{k.robot}@{k.tick}" for k in cfg.kills) or "-"
    adds = ",".join(f"{a.robot}@{a.tick}" + (f"={a.cell[0]},{a.cell[1]}" if a.cell else "") for a in cfg.adds) or "-"
    return (f"seed {cfg.seed} map {cfg.map_name} ({cfg.plan.rows}x{cfg.plan.cols}) K={len(cfg.starts)} "
            f"kills {kills} adds {adds}")


@pytest.mark.parametrize("batch", range(BATCHES))
def test_random_maps_with_faults(batch):
    failures = []
    for seed in range(batch * SEEDS_PER_BATCH, (batch + 1) * SEEDS_PER_BATCH):
        cfg = scenario(seed)
        res, trace = run_traced(cfg)
        problems = check_run(cfg, res, trace)
        if problems:
            failures.append(f"{describe(cfg)}:\n      " + "\n      ".join(problems[:4]))
    assert not failures, f"{len(failures)} of {SEEDS_PER_BATCH} seeds fail:\n  " + "\n  ".join(failures)


# seeds beyond the batches that failed in a wider sweep (seeds 0..999); kept as regression cases
EXTRA_SEEDS = [
    454,
    512,
]


@pytest.mark.parametrize("seed", EXTRA_SEEDS)
def test_random_map_regressions(seed):
    cfg = scenario(seed)
    res, trace = run_traced(cfg)
    problems = check_run(cfg, res, trace)
    assert not problems, f"{describe(cfg)}:\n  " + "\n  ".join(problems[:6])


def test_random_scenarios_cover_every_kind_and_fault():
    cfgs = [scenario(s) for s in range(BATCHES * SEEDS_PER_BATCH)]
    assert {c.map_name.split("-")[1] for c in cfgs} == set(KINDS)
    assert {len(c.starts) for c in cfgs} == {1, 2, 3, 4, 5}
    assert sum(bool(c.kills) for c in cfgs) > 100
    assert any(len(c.kills) == len(c.starts) - 1 > 0 for c in cfgs)
    assert sum(a.cell is None for c in cfgs for a in c.adds) > 50
    assert sum(a.cell is not None for c in cfgs for a in c.adds) > 50


# -- the checker catches what it should ------------------------------------------------------------


def _good_run():
    cfg = builtin_cfg("tee2", 2)
    res, trace = run_traced(cfg)
    assert check_run(cfg, res, trace) == []
    return cfg, res, trace


def test_checker_catches_tampered_reports():
    cfg, res, trace = _good_run()
    rep = res.report

    def problems_with(mutate) -> list[str]:
        r2 = copy.deepcopy(res)
        t2 = copy.deepcopy(trace)
        mutate(r2.report, t2)
        return check_run(cfg, r2, t2)

    def drop_cell(rep, _):
        del rep["robots"]["1"]["path"][5]

    def wall_cell(rep, _):
        rep["robots"]["1"]["path"][3] = [0, 0]

    def share_cell(_, tr):
        tr.positions[4]["2"] = tr.positions[4]["1"]

    def jump(_, tr):
        r, c = tr.positions[6]["1"]
        tr.positions[6]["1"] = (r, c + 3)

    def moves(rep, _):
        rep["total_moves"] += 1

    def rate(rep, _):
        rep["repetition_rate"] += 0.01

    def forget_cell(rep, _):
        rep["robots"]["2"]["path"].pop()

    assert any("not 4-adjacent" in p for p in problems_with(drop_cell))
    assert any("blocked" in p or "not drivable" in p for p in problems_with(wall_cell))
    assert any("both in cell" in p for p in problems_with(share_cell))
    assert any("jumped" in p for p in problems_with(jump))
    assert any("total_moves" in p for p in problems_with(moves))
    assert any("repetition_rate" in p for p in problems_with(rate))
    assert any("differs from the traced" in p for p in problems_with(forget_cell))
    assert rep["complete"]


def test_checker_catches_uncovered_cells_and_walls_in_the_map():
    cfg, res, trace = _good_run()
    cfg2 = RunConfig(plan=cfg.plan, starts=cfg.starts, max_ticks=30)  # cut short: incomplete
    r2, t2 = run_traced(cfg2)
    assert not r2.report["complete"]
    assert any("incomplete" in p for p in check_run(cfg2, r2, t2))
    assert check_run(cfg2, r2, t2, expect_complete=False) == []
    grid = res.grid.copy()
    cell = tuple(res.report["robots"]["1"]["path"][-1])
    # a free cell written OBSTACLE and never covered is what a robot contact taken for a wall leaves
    grid.data[cell[0] * grid.cols + cell[1]] = 2
    tampered = dataclasses.replace(res, grid=grid)
    assert any("OBSTACLE" in p for p in check_run(cfg, tampered, trace))


# -- the report and the command --------------------------------------------------------------------

ROBOT_FIELDS = {"start": list, "moves": int, "new_cells": int, "turns": int, "bumps": int, "status": str,
                "path": list, "fallback_moves": int}
TOP_FIELDS = {"schema": str, "map": str, "engine": str, "clock": str, "seed": int, "grid": dict,
              "coverable_cells": int, "covered_cells": int, "walled_off_cells": int, "complete": bool,
              "uncovered": list, "total_moves": int, "repeated_moves": int,
              "repetition_rate": float, "makespan_ticks": int,
              "lower_bound_moves": int, "robots": dict, "events": list, "wall_time_s": float}


def check_schema(rep: dict) -> None:
    for key, typ in TOP_FIELDS.items():
        assert key in rep, f"report lacks {key!r}"
        v = rep[key]
        if typ is float:
            assert isinstance(v, (int, float)) and not isinstance(v, bool), (key, v)
        elif typ is int and key == "makespan_ticks":
            assert v is None or (isinstance(v, int) and not isinstance(v, bool)), (key, v)
        else:
            assert isinstance(v, typ) and (typ is bool or not isinstance(v, bool)), (key, v)
    assert rep["schema"] == "misc-report/1"
    assert rep["engine"] == "grid" and rep["clock"] == "lockstep"
    g = rep["grid"]
    assert isinstance(g["rows"], int) and isinstance(g["cols"], int) and isinstance(g["cell_size"], float)
    for cell in rep["uncovered"]:
        assert isinstance(cell, list) and len(cell) == 2 and all(isinstance(x, int) for x in cell)
    assert rep["robots"], "no robots"
    for rid, r in rep["robots"].items():
        assert isinstance(rid, str)
        for key, typ in ROBOT_FIELDS.items():
            assert key in r, f"robot {rid} lacks {key!r}"
            assert isinstance(r[key], typ) and (typ is bool or not isinstance(r[key], bool)), (rid, key)
        assert r["status"] in ("done", "stopped", "failed", "running")
        assert len(r["start"]) == 2 and r["path"][0] == r["start"]
        assert all(isinstance(c, list) and len(c) == 2 and all(isinstance(x, int) for x in c) for c in r["path"])
    for e in rep["events"]:
        assert isinstance(e["tick"], int) and isinstance(e["event"], str)
        if "robot" in e:
            assert isinstance(e["robot"], str)


def test_report_schema_in_process():
    cfg = builtin_cfg("paper", 3)
    cfg.kills = [Kill("2", 40)]
    cfg.adds = [Add("4", 60, None)]
    res, trace = run_traced(cfg)
    rep = json.loads(json.dumps(res.report))  # what a report file holds
    check_schema(rep)
    assert [e for e in rep["events"] if e["event"] == "kill"] == [{"tick": 40, "event": "kill", "robot": "2"}]
    assert any(e["event"] == "add" and e["robot"] == "4" for e in rep["events"])
    assert rep["robots"]["2"]["status"] == "failed"
    assert_run_ok(cfg, res, trace, label="paper K=3 kill 2@40 add 4@60")


def _sim_cmd() -> list[str]:
    return [sys.executable, "-m", "misc_world.launch.sim"]


def _sim(args: list[str], tmp_path: Path, cmd: list[str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([*(cmd or _sim_cmd()), "--engine", "grid", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=180)


def test_sim_complete_exit_0_and_report_file(tmp_path):
    out = tmp_path / "r.json"
    p = _sim(["--map", "paper", "--robots", "3", "--report", str(out)], tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    rep = json.loads(out.read_text())
    check_schema(rep)
    assert rep["complete"] and rep["map"] == "paper"
    # the same run in process gives the same report (the command adds nothing of its own)
    res = run(RunConfig(plan=load("paper"), starts=resolve_starts(load("paper"), 3), map_name="paper",
                        max_ticks=20000))
    assert _json(res.report) == _json(rep)


def test_sim_report_byte_for_byte_deterministic(tmp_path):
    texts = []
    for i in range(2):
        out = tmp_path / f"r{i}.json"
        p = _sim(["--map", "gates", "--robots", "4", "--kill", "2@30", "--add", "5@20", "--add", "6@25=13,10",
                  "--report", str(out), "--quiet"], tmp_path)
        assert p.returncode in (0, 1), p.stderr
        texts.append("\n".join(ln for ln in out.read_text().splitlines() if '"wall_time_s"' not in ln))
    assert texts[0] == texts[1]


def test_an_in_process_run_without_a_viewer_option_does_not_import_rerun(tmp_path):
    """rerun's import is about 1.5 s of CPU (more where nothing is compiled to .pyc): a grid-engine run with
    no --viewer/--connect-viewer/--serve-viewer/--rrd does without it (it imported it for every run)."""
    code = ("import sys; from misc_world.launch.sim import main; rc = main(sys.argv[1:]); "
            "print('rerun loaded:', 'rerun' in sys.modules); sys.exit(rc)")
    args = ["--engine", "grid", "--map", "tee1", "--robots", "2", "--quiet"]
    p = subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "rerun loaded: False" in p.stdout, p.stdout
    rrd = tmp_path / "run.rrd"
    p = subprocess.run([sys.executable, "-c", code, *args, "--rrd", str(rrd)], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "rerun loaded: True" in p.stdout and rrd.stat().st_size > 0, p.stdout


def test_sim_incomplete_exit_1(tmp_path):
    out = tmp_path / "r.json"
    p = _sim(["--map", "paper", "--robots", "3", "--max-ticks", "5", "--report", str(out)], tmp_path)
    assert p.returncode == 1, p.stdout + p.stderr
    rep = json.loads(out.read_text())
    check_schema(rep)
    assert not rep["complete"] and rep["uncovered"] and rep["makespan_ticks"] is None
    assert all(r["status"] == "running" for r in rep["robots"].values())
    # one line says the run stopped on its tick limit
    lines = [ln for ln in p.stderr.splitlines() if "tick limit" in ln]
    assert len(lines) == 1 and "tick limit 5 (--max-ticks)" in lines[0], p.stderr
    assert rep["max_ticks"] == 5 and rep["stopped_at_max_ticks"] is True


def test_default_max_ticks_follows_the_map_and_the_robots():
    from misc_world.core.metrics import default_max_ticks

    # the 1000 x 1000 open map with 16 robots needs about 63,000 ticks: the default leaves room
    assert default_max_ticks(1_000_000, 16, 1000, 1000) == 10 * 62_499 + 8000
    assert default_max_ticks(1117, 3, 35, 45) == 20_000  # never below the old fixed limit
    assert default_max_ticks(1_000_000, 1, 1000, 1000) > default_max_ticks(1_000_000, 16, 1000, 1000)
    plan = load("tee1")
    res = run(RunConfig(plan=plan, starts=resolve_starts(plan, 2), max_ticks=None))
    assert res.report["complete"] and res.report["max_ticks"] == 20_000
    assert res.report["stopped_at_max_ticks"] is False


def _a_wall_cell(name: str) -> tuple[int, int]:
    plan = load(name)
    r, c = np.argwhere(plan.blocked)[len(np.argwhere(plan.blocked)) // 2]
    return int(r), int(c)


@pytest.mark.parametrize("case", ["missing-map", "start-on-wall", "start-outside", "kill-unknown-robot",
                                  "add-on-wall", "bad-start-syntax", "bad-map-text"])
def test_sim_bad_input_exit_2(tmp_path, case):
    r, c = _a_wall_cell("paper")
    bad = tmp_path / "bad.txt"
    bad.write_text("#####\n#.x.#\n#####\n")
    args = {
        "missing-map": ["--map", str(tmp_path / "no-such-map.txt")],
        "start-on-wall": ["--map", "paper", "--start", f"1={r},{c}"],
        "start-outside": ["--map", "paper", "--start", "1=500,3"],
        "kill-unknown-robot": ["--map", "paper", "--kill", "9@10"],
        "add-on-wall": ["--map", "paper", "--add", f"4@10={r},{c}"],
        "bad-start-syntax": ["--map", "paper", "--start", "1:3"],
        "bad-map-text": ["--map", str(bad)],
    }[case]
    p = _sim([*args, "--robots", "3", "--report", str(tmp_path / "r.json")], tmp_path)
    assert p.returncode == 2, p.stdout + p.stderr
    assert p.stderr.strip(), "bad input must say what is wrong"
    assert len(p.stderr.strip().splitlines()) <= 3, p.stderr


@pytest.mark.skipif(shutil.which("uv") is None, reason="uv not on PATH")
def test_uv_run_misc_sim_console_script(tmp_path):
    ok = _sim(["--map", "tee1", "--robots", "2", "--quiet"], tmp_path, ["uv", "run", "--offline", "misc-sim"])
    assert ok.returncode == 0, ok.stdout + ok.stderr
    inc = _sim(["--map", "tee1", "--robots", "2", "--quiet", "--max-ticks", "5"], tmp_path,
               ["uv", "run", "--offline", "misc-sim"])
    assert inc.returncode == 1, inc.stdout + inc.stderr
    bad = _sim(["--map", "no-such-map.txt"], tmp_path, ["uv", "run", "--offline", "misc-sim"])
    assert bad.returncode == 2, bad.stdout + bad.stderr


def test_summary_says_when_robots_were_still_working_at_the_end_of_a_complete_run():
    """A geometric plan where robots are still trying planned cells beyond bumped walls when coverage
    completes: the world ends the run after its grace, the report says ``running``, and the summary says
    why in one line (a complete run, not robots stuck)."""
    import io

    from misc_world.floorplan.mapgen import random_geometric
    from misc_world.launch.inprocess import print_summary, still_working_note

    # it has become rare: of seeds 0-299 with 2, 3 and 4 robots, only seed 126 with 4 robots did it, and
    # with ``free_work`` (the default since session 11) none does: the rules before it give the case (and
    # ``trip_eta_by="manhattan"``, the rule before session 13's, with which that run was found)
    plan = random_geometric(126)
    report = run(RunConfig(plan=plan, starts=resolve_starts(plan, 4, {}), max_ticks=None,
                           planner_options={"free_work": False, "trip_eta_by": "manhattan"})).report
    assert report["complete"]
    working = [rid for rid, r in report["robots"].items() if r["status"] == "running"]
    assert working
    out = io.StringIO()
    print_summary(report, file=out)
    text = out.getvalue()
    who = f"robot {working[0]} was" if len(working) == 1 else f"robots {', '.join(working)} were"
    assert f"{who} still trying planned cells" in text
    assert f"{report['ticks'] - report['makespan_ticks']} ticks after coverage completed" in text
    done = run(RunConfig(plan=load("gates"), starts=resolve_starts(load("gates"), 2, {}))).report
    assert still_working_note(done) == ""  # every robot ended on its own
    # one robot: "robot 7 was", not "robots 7 were" (found by QA in a misc-sim summary)
    one = {**report, "robots": {**{k: {**r, "status": "done"} for k, r in report["robots"].items()},
                                "7": {"status": "running"}}}
    assert still_working_note(one).startswith("robot 7 was still trying planned cells when the world ended")


def test_an_add_past_the_end_of_the_run_is_named_in_the_report_and_the_summary():
    # before: misc-sim --engine grid --add 2@500 on a run that ended at tick 9 left robot 2 out without a
    # word (the distributed world named it, 'add-never-joined', with the reason of a misc-ctl add)
    from misc_world.launch.inprocess import summary_table

    plan = load("tee1")
    rep = run(RunConfig(plan=plan, starts=resolve_starts(plan, 1), map_name="tee1",
                        adds=[Add("2", 100_000)])).report
    assert rep["complete"] and list(rep["robots"]) == ["1"]
    end = rep["ticks"]
    assert rep["events"][-1] == {"tick": end, "event": "add-never-joined", "robot": "2",
                                 "reason": f"scheduled for tick 100000; the run ended at tick {end}"}
    assert summary_table(rep).splitlines()[-1] == f"robot 2 never joined: scheduled for tick 100000; " \
                                                  f"the run ended at tick {end}"


def test_a_run_whose_robots_all_failed_goes_on_to_a_scheduled_add():
    # before: --robots 1 --kill 1@20 --add 2@50 ended at tick 20 (no robot live), 19 of 454 cells,
    # incomplete, robot 2 never added; the added robot now does the work
    plan = load("gates")
    rep = run(RunConfig(plan=plan, starts=resolve_starts(plan, 1), map_name="gates",
                        kills=[Kill("1", 20)], adds=[Add("2", 50)])).report
    assert rep["complete"] and rep["robots"]["1"]["status"] == "failed"
    assert [e["tick"] for e in rep["events"] if e["event"] == "add"] == [50] and rep["robots"]["2"]["moves"] > 0
    assert not [e for e in rep["events"] if e["event"] == "add-never-joined"]


def test_the_lower_bound_counts_added_robots_so_no_run_beats_it():
    # before: k was the starting robots only, so --robots 1 --add 2@1 on gates showed a makespan of
    # 0.67 x its "lower bound" (303 ticks against ceil((454 - 1) / 1) = 453 moves)
    plan = load("gates")
    rep = run(RunConfig(plan=plan, starts=resolve_starts(plan, 1), map_name="gates", adds=[Add("2", 1)])).report
    assert rep["complete"] and set(rep["robots"]) == {"1", "2"}
    assert rep["lower_bound_moves"] == -(-(rep["coverable_cells"] - 2) // 2)
    assert rep["makespan_ticks"] >= rep["lower_bound_moves"]


@pytest.mark.parametrize("kind", ["office", "maze"])
def test_trip_eta_search_bound_changes_no_decision(kind, monkeypatch):
    # ``Planner._eta_most`` skips (or bounds) the search for a priced-out trip when no work cell of the
    # robot's own can pay by Manhattan distance; without it (inf: always a full search) every run is the same
    from misc_agent.planner import Planner

    plan = random_map(1002 if kind == "maze" else 1000, kind, 37, 37)
    starts = resolve_starts(plan, 8, {})

    def report():
        rep = run(RunConfig(plan=plan, starts=starts, map_name=kind, max_ticks=20_000)).report
        assert rep["complete"]
        return strip_wall_time(rep)

    bounded = report()
    monkeypatch.setattr(Planner, "_eta_most", lambda self, ctx: float("inf"))
    assert report() == bounded


@pytest.mark.parametrize("kind", ["builtin", "random", "geometric"])
def test_clear_ahead_counts_the_forwards_alone_step_makes_feeling_nothing(kind):
    """``GridWorld.clear_ahead`` (``FastForward``'s runs straight on): from every free cell and heading,
    at most the FORWARDs in a row that ``alone_step`` moves with no contact after them, and exactly
    that many where the plan's felt bits show its blocked edges (all but geometric plans)."""
    from misc_world.engines.grid import GridWorld
    from misc_world.floorplan.mapgen import random_geometric

    plans = {"builtin": [load("gates"), load("pillars")], "random": [random_map(3), random_map(8)],
             "geometric": [random_geometric(1), random_geometric(4)]}[kind]
    for plan in plans:
        eng = GridWorld(plan)
        exact = plan.felt is None
        for r in range(plan.rows):
            for c in range(plan.cols):
                if plan.blocked[r, c]:
                    continue
                for h in range(4):
                    n, cell = 0, (r, c)
                    while n < 255:
                        cell, _, moved, contacts = eng.alone_step(cell, h, Action.FORWARD)
                        if not moved or contacts:
                            break
                        n += 1
                    got = eng.clear_ahead((r, c), h)
                    assert got == n if exact else got <= n, (plan.name, r, c, h, got, n)
