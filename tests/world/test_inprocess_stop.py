"""The in-process engine stops on request (misc-sim --engine grid on Ctrl-C / SIGTERM): the run ends
after the tick under way and its report says interrupted, never complete."""

import threading

import pytest

from misc_world.floorplan import load
from misc_world.floorplan.starts import resolve_starts
from misc_world.launch.inprocess import RunConfig, run


def test_a_stopped_run_ends_after_the_tick_under_way_with_an_interrupted_report():
    plan = load("pillars")
    stop = threading.Event()

    def at_tick(tick, core, grid, planners):
        if tick == 20:
            stop.set()

    rep = run(RunConfig(plan=plan, starts=resolve_starts(plan, 2, {})), on_tick=at_tick, stop=stop).report
    assert rep["interrupted"] is True and rep["complete"] is False and rep["ticks"] == 20
    assert 0 < rep["covered_cells"] < rep["coverable_cells"]
    assert rep["paper_repetition_rate"] is None  # the paper's figure is for a complete run only


def test_without_a_stop_the_run_is_unchanged():
    plan = load("pillars")
    cfg = RunConfig(plan=plan, starts=resolve_starts(plan, 2, {}))
    a, b = run(cfg).report, run(cfg, stop=threading.Event()).report
    assert not a.get("interrupted") and not b.get("interrupted")
    assert a["complete"] and [r["path"] for r in a["robots"].values()] == [r["path"] for r in b["robots"].values()]


def test_the_collector_runs_less_often_during_a_run_and_as_before_after_it():
    """``run`` raises the collector's first threshold while it runs (GC_THRESHOLD) and gives the
    thresholds back afterwards, also when the run raises."""
    import gc

    from misc_world.launch.inprocess import GC_THRESHOLD

    plan = load("pillars")
    before = gc.get_threshold()
    seen = []

    def at_tick(tick, core, grid, planners):
        seen.append(gc.get_threshold())
        if tick == 5:
            raise RuntimeError("stop here")

    with pytest.raises(RuntimeError):
        run(RunConfig(plan=plan, starts=resolve_starts(plan, 2, {})), on_tick=at_tick)
    assert seen and all(t[0] >= GC_THRESHOLD and t[1:] == before[1:] for t in seen)
    assert gc.get_threshold() == before
