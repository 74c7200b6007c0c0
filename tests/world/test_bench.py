"""misc-bench and the random-bounce baseline: small, fast, real runs (no mocks)."""

from __future__ import annotations

import json
import random

import pytest

from misc_world.bench.baseline import BounceController, bounce_run
from misc_world.bench.main import main
from misc_world.floorplan import parse_ascii
from misc_world.floorplan.mapgen import open_map
from misc_world.floorplan.plan import FloorPlan

TINY = """\
#########
#.......#
#.##....#
#.......#
#####...#
#########
"""


def _tiny() -> FloorPlan:
    return parse_ascii(TINY, name="tiny")


@pytest.mark.timeout(30)
@pytest.mark.parametrize("mode", ["angle", "axis"])
def test_bounce_reaches_full_coverage_within_cap(mode):
    plan = _tiny()
    free = int((~plan.blocked).sum())
    r = bounce_run(plan, {"1": (1, 1), "2": (4, 7)}, seed=3, mode=mode)
    assert r.coverable == free
    assert r.complete and r.covered == free
    assert r.total_moves <= r.cap_moves == 200 * free
    m90, m99, m100 = r.moves_to[0.9], r.moves_to[0.99], r.moves_to[1.0]
    assert m90 is not None and m99 is not None and m100 is not None
    assert 0 < m90 <= m99 <= m100 == r.total_moves
    assert not r.tick_capped


@pytest.mark.timeout(30)
def test_bounce_is_deterministic_for_a_seed():
    plan = open_map(8, 11)
    starts = {"1": (7, 0), "2": (0, 10), "3": (4, 5)}
    a = bounce_run(plan, starts, seed=7)
    b = bounce_run(plan, starts, seed=7)
    assert a == b
    runs = {bounce_run(plan, starts, seed=s).total_moves for s in range(6)}
    assert len(runs) > 1  # the seed matters


@pytest.mark.timeout(30)
def test_bounce_cap_stops_the_run_and_reports_not_reached():
    plan = open_map(10, 10)
    r = bounce_run(plan, {"1": (0, 0)}, seed=0, cap_moves=15)
    assert not r.complete
    assert r.total_moves == 15
    assert r.moves_to[1.0] is None


def test_bounce_controller_turns_away_from_a_bump():
    """After a front bump the new line never points into the bumped side."""
    from misc_mapstore.protocol.messages import Action
    from misc_world.engines.engine import BodyState

    ctl = BounceController(random.Random(1))
    for _ in range(50):
        ctl.lines.clear()
        st = BodyState((2, 2), 1, frozenset({"front"}), bumped=True)  # facing east, bumped
        act = ctl.decide({"r": st})["r"]
        line = ctl.lines["r"]
        assert line.dc < 0  # away from the east wall
        assert act in (Action.LEFT, Action.RIGHT)


@pytest.mark.timeout(30)
def test_algorithm_table(capsys, tmp_path):
    out_json = tmp_path / "alg.json"
    rc = main(["algorithm", "--maps", "open", "--robots", "1,2", "--policies", "rejoin", "--json", str(out_json)])
    out = capsys.readouterr().out
    assert rc == 0
    assert "$ misc-bench algorithm --maps open --robots 1,2 --policies rejoin" in out
    assert "MISC on the in-process grid engine" in out
    assert "Random-bounce baseline" in out
    assert "repetition" in out and "mk / lb" in out and "to 100%" in out
    data = json.loads(out_json.read_text())
    assert [(r["map"], r["k"], r["policy"]) for r in data["misc"]] == [("open", 1, "rejoin"), ("open", 2, "rejoin")]
    for r in data["misc"]:
        assert r["coverable"] == 240 and "error" not in r
    assert [(b["map"], b["k"]) for b in data["bounce"]] == [("open", 1), ("open", 2)]


@pytest.mark.timeout(30)
def test_engine_small_big_run(capsys, tmp_path):
    out_json = tmp_path / "engine.json"
    rc = main(["engine", "--maps", "open", "--big-size", "60", "--big-robots", "4", "--office-size", "40",
               "--office-robots", "3", "--json", str(out_json)])
    out = capsys.readouterr().out
    assert rc == 0
    assert "$ misc-bench engine --maps open --big-size 60 --big-robots 4" in out
    assert "Covering an open 60 x 60 map with 4 robots" in out
    assert "Covering an office-like 40 x 40 map" in out
    assert "moves/s" in out
    fig = json.loads(out_json.read_text())["figures"]  # every printed figure under a stable name
    assert fig["schema"] == "misc-bench-engine-figures/1"
    for name in ("small.open.k3.moves_per_s", "small.open.k3.wall_s", "small.moves_per_s", "big.to100_s",
                 "big.moves_per_s", "big.makespan", "big.run_end_s", "big.cpu_s", "office.to100_s", "office.makespan"):
        assert isinstance(fig[name], (int, float)) and fig[name] > 0, name
    assert fig["big.complete"] is True and fig["office.complete"] is True and fig["big.cells"] == 3600


@pytest.mark.timeout(30)
def test_bad_options_exit_2(capsys):
    assert main(["algorithm", "--maps", "nosuchmap"]) == 2
    assert main(["algorithm", "--robots", "0"]) == 2
    assert main(["algorithm", "--policies", "greedy"]) == 2
    assert main(["nosuchcommand"]) == 2
    assert main([]) == 2
    assert "unknown built-in map" in capsys.readouterr().err


@pytest.mark.timeout(30)
def test_physics_table(capsys):
    rc = main(["physics", "--robots", "3", "--ticks", "10"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "$ misc-bench physics --robots 3 --ticks 10" in out
    assert "Space.step" in out and "ticks/s" in out


def test_physics_split_shares_add_up():
    from misc_world.bench.main import physics_split

    s = physics_split(3, 10)
    assert s["ticks"] == 10 and s["ticks_per_s"] > 0
    assert 0 < s["solver_share"] <= s["world_share"] <= 1
    assert s["world_share"] + s["rest_share"] == pytest.approx(1)


def test_repeats_table(capsys):
    from misc_world.bench.main import repeat_causes
    from misc_world.floorplan import load

    counts, moves, cells = repeat_causes(load("tees"), 2)
    assert sum(counts.values()) == moves - (cells - 2)  # every move into a covered cell (2 starts cover 2)
    assert main(["repeats", "--robots", "2", "--random", "2"]) == 0
    out = capsys.readouterr().out
    assert "$ misc-bench repeats --robots 2 --random 2" in out and "repeated moves" in out


def test_repeats_by_trip_on_the_paper_family(capsys):
    # the repeated moves by trip add up to those by phase; on the paper plan some trips end at a cell
    # a bump found blocked (the cells planned under the triangle's base), with every move felt none do
    from misc_world.bench.family import felt_everywhere, variant_plans
    from misc_world.bench.main import repeat_causes

    plan = variant_plans(1)[0]
    trips: dict = {}
    counts, moves, cells = repeat_causes(plan, 3, trips=trips)
    assert sum(trips.values()) == sum(counts.values()) == moves - (cells - 3)
    assert trips.get(("planned", True), 0) > 0
    felt: dict = {}
    repeat_causes(felt_everywhere(plan), 3, trips=felt)
    assert not any(blocked for _, blocked in felt)
    assert main(["repeats", "--family", "1", "--felt", "--robots", "2"]) == 0
    out = capsys.readouterr().out
    assert "Repeated moves by trip" in out and "every blocked move felt" in out
    assert main(["repeats", "--felt"]) == 2  # --felt needs --family


def test_paper_family_table(capsys, tmp_path):
    from misc_world.bench.family import felt_everywhere, variant_plans
    from misc_world.floorplan import load

    plans = variant_plans(2)
    builtin = load("paper")
    assert (plans[0].blocked == builtin.blocked).all() and plans[0].felt is not None
    assert not (plans[1].blocked == builtin.blocked).all()  # the triangle moved
    felt = felt_everywhere(plans[0])
    assert felt.felt is None and felt.bump_travel == {} and plans[0].bump_travel  # the original is untouched
    out_json = tmp_path / "fam.json"
    assert main(["paper-family", "--variants", "2", "--json", str(out_json)]) == 0
    out = capsys.readouterr().out
    assert "$ misc-bench paper-family --variants 2" in out and "Over the 2 plans" in out
    data = json.loads(out_json.read_text())
    assert len(data["rows"]) == 2
    for row in data["rows"]:
        for key in ("bump", "felt", "offline"):
            assert row[key]["complete"] and row[key]["cells"] == row["bump"]["cells"]
        assert row["felt"]["bumps"] < row["bump"]["bumps"]  # felt: only bumps into robots
    assert data["rows"][0]["bump"]["cells"] == 1119
    assert main(["paper-family", "--variants", "0"]) == 2
    assert main(["paper-family", "--variants", "1", "--options", "no_such_option=1"]) == 2


@pytest.mark.timeout(60)
def test_micro_prints_every_figure(capsys, tmp_path):
    """misc-bench micro: the timed figures tests used to assert (small here), each printed and in --json."""
    out_json = tmp_path / "micro.json"
    rc = main(["micro", "--seeds", "3", "--size", "50", "--decodes", "20", "--repeat", "1", "--json", str(out_json)])
    out = capsys.readouterr().out
    assert rc == 0
    assert "$ misc-bench micro --seeds 3" in out
    assert "random maps generated" in out and "50 x 50 open map" in out and "small delta" in out
    assert "lease 1000 ms" in out
    d = json.loads(out_json.read_text())
    assert d["mapgen"]["seeds"] == 3 and d["mapgen"]["wall_s"] > 0
    assert d["groundtruth"]["cells"] == 2500 and d["groundtruth"]["reachable"] == 2499
    assert 0 < d["decode"]["best_us"] <= d["decode"]["median_us"]
    lease = d["lease"]
    assert lease["missed"] == 0 and len(lease["noticed_s"]) == 1 and lease["noticed_s"][0] > 0
    assert main(["micro", "--only", "mapgen,warp"]) == 2 and main(["micro", "--seeds", "0"]) == 2


def test_the_profile_total_of_a_process_run_with_python_c_is_its_whole_time():
    """``misc-bench distributed --profile``: the world runs with ``python -c``, so its ``<module>`` frame
    has ``exec`` as caller, and ``exec`` is called by the imports too; no frame was left without a caller
    but the shutdown's, and the world's "main thread total" read 0.00 s (its shares 80,000%)."""
    import cProfile
    import pstats

    from misc_world.bench.distributed import main_total

    prof = cProfile.Profile()
    code = "import json\nfor _ in range(3):\n    sum(range(300000))\n    exec('json.dumps([1])')\n"
    prof.enable()
    exec(compile(code, "<string>", "exec"), {})
    prof.disable()
    st = pstats.Stats(prof)
    work = max(v[3] for k, v in st.stats.items() if k[2] == "<module>")
    assert work > 0
    assert main_total(st) >= work


def test_the_cpu_sampler_names_a_child_by_what_it_execs_not_by_its_parent(tmp_path):
    """A child the sampler sees between its fork and its exec still has misc-sim's command line; it was
    counted as "sim" for the whole run (a benchmark run without a mapstore figure)."""
    import subprocess
    import sys
    import time

    from misc_world.bench.distributed import CpuSampler

    parent = ("import os, sys, time  # misc_world.launch.sim\npid = os.fork()\nif pid == 0:\n    time.sleep(0.6)\n"
              "    os.execv(sys.executable, [sys.executable, '-c', 'import time; time.sleep(1.0)', 'misc' + '_agent'])\n"
              "os.waitpid(pid, 0)\n")  # the child's command line names misc_agent, the parent's does not
    root = subprocess.Popen([sys.executable, "-c", parent])
    try:
        sampler = CpuSampler(root.pid, interval=0.05).start()
        time.sleep(0.3)  # the child forked, not yet exec'd: it looks like misc-sim
        assert "sim" in [k for p, k in sampler.kinds.items() if p != root.pid]
        root.wait(timeout=20)
        sampler.stop()
    finally:
        root.kill()
        root.wait(timeout=5)
    assert [k for p, k in sampler.kinds.items() if p != root.pid] == ["agent"]
