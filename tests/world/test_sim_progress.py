"""misc-sim's progress line: before the lockstep clock starts it says the run waits for robots."""

from misc_mapstore.protocol.messages import Progress
from misc_world.core.metrics import progress_text


def test_before_the_start_the_line_says_robots_are_joining_not_that_one_is_missing():
    # seen: "misc-sim: tick 0  covered 2/1119  live 1,3" while robot 2's process was still starting
    pr = Progress(0, 0.0, 2, 1119, ("1", "3"), (), 0)
    assert progress_text(pr, 3) == "waiting for robots to join: 2 of 3 in (live 1,3)"


def test_once_running_the_line_gives_tick_coverage_and_live_robots():
    pr = Progress(120, 12.0, 400, 1119, ("1", "3"), ("2",), 420)
    assert progress_text(pr, 3) == "tick 120  covered 400/1119  live 1,3"
    # every robot in at tick 0: the run has started
    assert progress_text(Progress(0, 0.0, 3, 1119, ("1", "2", "3"), (), 0), 3).startswith("tick 0")


def test_a_child_killed_by_a_signal_is_named_so():
    from misc_world.launch.sim import _ended_without_report

    # before: "the world exited (-9) without a report: <its last log line, unrelated>"
    assert _ended_without_report("world", -9, 7) == "the world was killed by SIGKILL at tick 7, without a report"
    assert _ended_without_report("world", 1, -1) == "the world exited (1), without a report"


def test_a_realtime_run_slower_than_asked_is_said_once_it_can_be_judged():
    """misc-sim --clock realtime --rtf 200 asks 400 ticks/s; a machine that steps 285 a second said nothing
    (QA session 14): the user saw only a slower run."""
    from misc_world.core.metrics import PACE_WINDOW_S, pace_line

    assert pace_line("misc-sim", 2850, PACE_WINDOW_S, 200, 0.5) == (
        "misc-sim: the realtime clock runs at 285 ticks/s, below the 400 asked (--rtf 200): this machine cannot "
        "keep up (or the run paused); the run goes on at that pace")
    assert pace_line("misc-sim", 3300, PACE_WINDOW_S, 200, 0.5) is None  # 330 of 400: keeping up, near enough
    assert pace_line("misc-sim", 100, PACE_WINDOW_S / 2, 200, 0.5) is None  # too soon to judge
    assert pace_line("misc-sim", 0, 60.0, 200, 0.5) is None  # not started (a pause says nothing yet)
    assert pace_line("misc-sim", 20, PACE_WINDOW_S, 1, 0.5) is None  # --rtf 1: two a second, kept
