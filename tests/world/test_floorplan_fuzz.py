"""Fuzzing the parsers: whatever the input, a plan comes back or MapError is raised, nothing else."""

from __future__ import annotations

import json

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from misc_world.floorplan import MapError, parse_ascii, parse_json_text
from misc_world.floorplan.ros import parse_yaml, read_pgm

FAST = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _only_map_error(fn, *args):
    try:
        return fn(*args)
    except MapError as exc:
        assert "\n" not in str(exc)
        return None


@FAST
@given(st.text(alphabet="#.123456789x \n\r0", max_size=80))
def test_ascii_text(text):
    plan = _only_map_error(parse_ascii, text, "f.txt")
    if plan is not None:
        assert (~plan.blocked).any()
        assert all(not plan.blocked[c] for c in plan.starts.values())


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-5, 2000) | st.floats(allow_nan=True) | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=20,
)


@FAST
@given(st.one_of(
    json_values,
    st.fixed_dictionaries({"size": st.lists(st.integers(-10, 300), min_size=0, max_size=3)},
                          optional={"walls": json_values, "obstacles": json_values, "starts": json_values}),
))
def test_geometric_documents(doc):
    _only_map_error(parse_json_text, json.dumps(doc), "f.json", 20.0)


@FAST
@given(st.text(max_size=60))
def test_geometric_text(text):
    _only_map_error(parse_json_text, text, "f.json", 20.0)


@FAST
@given(st.binary(max_size=60), st.sampled_from([b"", b"P5\n", b"P2\n", b"P5\n3 2\n255\n", b"P2\n2 2\n9\n"]))
def test_pgm_bytes(data, head):
    _only_map_error(read_pgm, head + data, "f.pgm")


@FAST
@given(st.text(max_size=120))
def test_yaml_text(text):
    _only_map_error(parse_yaml, text, "f.yaml")
