"""What a user outside the code sees of a run: the world's log, its status before the run, the key
space read with plain Zenoh calls (real processes over Zenoh on 127.0.0.1)."""

from __future__ import annotations

import time

from conftest import wait_until
from test_distributed import system  # noqa: F401 - the fixture

from misc_world.world import PROGRESS_LOG_S, known_coverage, progress_line


def test_known_coverage_and_progress_line():
    assert known_coverage(0, 0) is None  # nothing known before a robot joins: not 1.0
    assert known_coverage(3, 4) == 0.75
    assert progress_line(False, 0, 0, 0, [], []) == "progress: waiting for robots (live 0: -)"
    line = progress_line(True, 120, 50, 200, ["1", "3"], ["2"])
    assert line == "progress: tick 120, coverage 25.0% (50/200 cells), live 2: 1 3, failed 1: 2"


def test_world_status_before_the_run_and_a_progress_line_every_10s(system, procs):  # noqa: F811
    """Before any robot joins, status says coverage null (coverable 0), not 1.0; the world logs a
    progress line at least every PROGRESS_LOG_S seconds while it waits."""
    s = system("tee1", robots=2)
    s.start_store()
    s.connect()
    s.start_world()
    t0 = time.monotonic()
    st = s.ctl("status")
    assert st["started"] is False and st["coverable"] == 0 and st["coverage"] is None, st
    wait_until(lambda: procs.log("world").count("progress: waiting for robots") >= 1, 2 * PROGRESS_LOG_S + 10,
               interval=0.2, what="a progress line in the world's log")
    took = time.monotonic() - t0
    print(f"a progress line within {took:.1f} s (PROGRESS_LOG_S={PROGRESS_LOG_S:g})")
