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
