"""misc-bench team: a small real run, its JSON, its figures' definitions, bad options."""

from __future__ import annotations

import json

import pytest

from misc_world.bench.main import main
from misc_world.bench.team import map_specs, parse_variant


@pytest.mark.timeout(600)
def test_team_small_run_and_json(capsys, tmp_path):
    out = tmp_path / "team.json"
    rc = main(["team", "--quick", "--random", "2", "--maps", "open", "--robots", "2,3", "--jobs", "1",
               "--variant", "misc:", "--variant", "wait:trip_factor=0.25", "--per-map", "--json", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    assert "$ misc-bench team --quick" in text and "Team speed" in text
    data = json.loads(out.read_text())
    assert data["robots"] == [1, 2, 3]  # K = 1 added for the speed-up
    runs = data["runs"]
    assert {r["solver"] for r in runs} == {"misc", "wait", "offline"}
    assert {r["map"] for r in runs} == {"open", "office-1000", "cave-1001"}
    for r in runs:
        assert "error" not in r and r["complete"], r
        assert r["repetition"] == pytest.approx((r["total_moves"] - r["cells"]) / r["cells"], abs=1e-6)
        assert r["lower_bound"] == -(-(r["cells"] - r["k"]) // r["k"])
        assert r["mk_lb"] == pytest.approx(r["makespan"] / r["lower_bound"])
        base = next(b for b in runs if b["map"] == r["map"] and b["solver"] == r["solver"] and b["k"] == 1)
        assert r["speedup"] == pytest.approx(base["makespan"] / r["makespan"])
        assert r["efficiency"] == pytest.approx(r["speedup"] / r["k"])
        assert 0 <= r["idle"] + r["waiting"] <= r["k"] * r["makespan"]
        if r["k"] == 1:
            assert r["idle"] == 0
    summary = {(s["source"], s["solver"], s["k"]) for s in data["summary"]}
    assert ("random", "misc", 3) in summary and ("builtin", "offline", 2) in summary


def test_random_maps_are_the_team_kinds_and_deterministic():
    specs = map_specs(8, False, [])
    assert [s[1] for s in specs] == ["office", "cave", "maze", "warehouse"] * 2
    assert specs == map_specs(8, False, [])
    assert map_specs(2, True, ["paper"])[0] == ("builtin", "paper")


def test_bad_options_exit_2(capsys):
    assert main(["team", "--robots", "0"]) == 2
    assert main(["team", "--jobs", "3"]) == 2
    assert main(["team", "--variant", "x:nonsense=1"]) == 2
    assert main(["team", "--variant", "x:trip_factor"]) == 2
    assert main(["team", "--maps", "nowhere"]) == 2
    assert parse_variant("a:trip_factor=0.5,yield_work=false") == ("a", {"trip_factor": 0.5, "yield_work": False})
