"""``report_of``: what misc-sim and misc-ros2 take for a run's report from a payload (a file, a put, an
answer on ``misc/R/report``).  One rule for both: before, each had its own, and they differed on a
report "so far"."""

from __future__ import annotations

import json

from misc_world.core.metrics import REPORT_SCHEMA, is_final, report_of


def _b(obj) -> bytes:
    return json.dumps(obj).encode()


def test_a_report_is_a_json_dict_of_its_schema_and_nothing_else_is():
    assert report_of(_b({"schema": REPORT_SCHEMA, "covered_cells": 3})) == {"schema": REPORT_SCHEMA, "covered_cells": 3}
    for bad in (b"", b"\xff\xfe", b"not json", _b([REPORT_SCHEMA]), _b({"schema": "misc-report/2"}), _b({"covered": 1}), _b(None)):
        assert report_of(bad) is None, bad


def test_only_a_final_report_is_a_runs_result():
    so_far = {"schema": REPORT_SCHEMA, "final": False}
    final = {"schema": REPORT_SCHEMA, "final": True}
    older = {"schema": REPORT_SCHEMA}  # written before reports said "final": the run's result
    assert report_of(_b(so_far)) == so_far and report_of(_b(so_far), final_only=True) is None
    assert report_of(_b(final), final_only=True) == final
    assert report_of(_b(older), final_only=True) == older
    assert not is_final(so_far) and is_final(final) and is_final(older)
    assert not is_final({"schema": REPORT_SCHEMA, "final": "yes"})  # only true is true


def _report(robots: dict, uncovered: list, **kw) -> dict:
    rep = {"schema": REPORT_SCHEMA, "complete": False, "uncovered": uncovered, "robots": robots}
    rep.update(kw)
    return rep


def test_a_run_that_ends_short_with_the_cells_in_reach_of_an_ended_robot_says_it_is_a_defect():
    """An incomplete run whose uncovered cells a robot that ended "done" can drive to said only "complete: NO"
    (QA session 14 found two planner defects so): now one line says the robots ended short."""
    from misc_world.core.metrics import ended_short_note
    from misc_world.floorplan import parse_ascii

    plan = parse_ascii("######\n#1..2#\n######\n##..##\n######\n")  # a second room no robot can reach
    done = {"path": [[1, 1]], "status": "done"}
    failed = {"path": [[1, 4]], "status": "failed"}
    note = ended_short_note(_report({"1": done, "2": failed}, [[1, 3]]), plan)
    assert note == ("1 uncovered cell can be reached by robots that ended (1 (done)): they ended short of complete "
                    "coverage, a planner defect: please report it with the map and the command")
    stopped = {"path": [[1, 2]], "status": "stopped"}
    assert "2 uncovered cells can be reached by robots that ended (1 (done), 2 (stopped))" in \
        ended_short_note(_report({"1": done, "2": stopped}, [[1, 3], [1, 4]]), plan)
    # nothing to say: the cells lie where no robot that ended can drive, a robot is still at work (a tick
    # limit), the run was interrupted, or it is complete
    assert ended_short_note(_report({"1": done}, [[3, 2], [3, 3]]), plan) == ""
    assert ended_short_note(_report({"1": done, "2": {"path": [[1, 4]], "status": "running"}}, [[1, 3]]), plan) == ""
    assert ended_short_note(_report({"1": done}, [[1, 3]], interrupted=True), plan) == ""
    assert ended_short_note(_report({"1": done}, [], complete=True), plan) == ""
