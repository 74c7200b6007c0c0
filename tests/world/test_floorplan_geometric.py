"""Geometric JSON plans: rasterising discs, thin walls, edge-blocked moves, starts and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import MAPS

from misc_world.floorplan import MapError, build_plan, load, parse_json_text
from misc_world.floorplan.geometric import point_in_polygon, segment_segment_distance
from misc_world.floorplan.plan import Geometry, Wall


def plan_of(doc: dict, cell: float = 20.0):
    return parse_json_text(json.dumps(doc), "g.json", cell)


def test_empty_floor_is_all_free_and_partial_cells_dropped():
    plan = plan_of({"size": [105, 59]})
    assert (plan.rows, plan.cols) == (2, 5)
    assert not plan.blocked.any()
    assert plan.geometry == Geometry(105.0, 59.0)


def test_thin_wall_on_a_cell_border_blocks_the_move_across_it_and_is_felt_from_both_sides():
    plan = plan_of({"size": [100, 60], "walls": [{"from": [40, 0], "to": [40, 60], "thickness": 0}]})
    assert not plan.blocked.any()  # the 18-wide body fits on either side of the wall
    assert plan.edge_blocked == frozenset(((r, 1), (r, 2)) for r in range(3))
    for r in range(3):
        assert plan.feels((r, 1), 1) and plan.feels((r, 2), 3)  # E of column 1, W of column 2
        assert not plan.feels((r, 1), 3) and not plan.feels((r, 0), 1)
    # a thick wall on the border blocks the cells on both sides
    plan = plan_of({"size": [100, 60], "walls": [{"from": [40, 0], "to": [40, 60], "thickness": 4}]})
    assert plan.blocked[:, 1].all() and plan.blocked[:, 2].all()
    assert not plan.blocked[:, [0, 3, 4]].any()


def test_wall_through_cell_centres_blocks_one_column_when_thin():
    plan = plan_of({"size": [100, 60], "walls": [{"from": [50, 0], "to": [50, 60], "thickness": 10}]})
    assert plan.blocked[:, 2].all() and plan.blocked.sum() == 3
    plan = plan_of({"size": [100, 60], "walls": [{"from": [50, 0], "to": [50, 60], "thickness": 22}]})
    assert plan.blocked[:, 1:4].all() and plan.blocked.sum() == 9  # touching the body counts as overlap


def test_polygon_blocks_cells_within_robot_radius():
    plan = plan_of({"size": [100, 100], "obstacles": [[[38, 38], [62, 38], [62, 62], [38, 62]]]})
    # the body is a disc (not a square) round each centre: the diagonal neighbours stay free (11.3 > 9)
    assert plan.blocked[1:4, 2].all() and plan.blocked[2, 1:4].all() and plan.blocked.sum() == 5


def test_thin_wall_stub_edge_blocks_a_move_between_two_free_cells():
    plan = load(str(MAPS / "thin_wall.json"))
    a, b = (1, 1), (1, 2)
    assert plan.is_free(a) and plan.is_free(b)
    assert not plan.can_move(a, b) and not plan.can_move(b, a)
    assert (a, b) in plan.edge_blocked
    assert plan.can_move((1, 0), (1, 1))
    assert all(p < q for p, q in plan.edge_blocked)
    assert plan.starts == {"1": (1, 0)}
    assert plan.geometry is not None and plan.geometry.walls == (Wall((40.0, 33.0), (40.0, 38.0), 0.0),)


def test_robot_diameter_changes_the_grid():
    doc = {"size": [120, 60], "starts": {"1": [5, 5]}}
    assert plan_of(doc, 10.0).blocked.shape == (6, 12)
    assert plan_of(doc, 30.0).blocked.shape == (2, 4)


def test_geometry_helpers():
    d = segment_segment_distance(np.array([0.0]), 0.0, 10.0, 0.0, 5.0, -5.0, 5.0, 5.0)
    assert d.tolist() == [0.0]
    d = segment_segment_distance(np.array([0.0]), 0.0, 10.0, 0.0, 13.0, 4.0, 20.0, 4.0)
    assert d[0] == pytest.approx(5.0)
    tri = ((0.0, 0.0), (10.0, 0.0), (0.0, 10.0))
    assert point_in_polygon(np.array([1.0, 9.0]), np.array([1.0, 9.0]), tri).tolist() == [True, False]


def test_build_plan_starts_in_world_coordinates():
    g = Geometry(100.0, 60.0)
    plan = build_plan(g, 20.0, {"2": (99.0, 59.0), "1": (0.0, 0.0)})
    assert plan.starts == {"1": (0, 0), "2": (2, 4)}
    assert list(plan.starts) == ["1", "2"]


@pytest.mark.parametrize(
    ("text", "words", "prefix"),
    [
        ("{", "bad JSON", "g.json:1:2:"),
        ('{"size": [100, 60],\n "walls": [}', "bad JSON", "g.json:2:"),
        ("[]", "JSON object", "g.json:"),
        ("{}", "missing key 'size'", "g.json:"),
        ('{"size": [100]}', "size must be", "g.json:"),
        ('{"size": [100, -5]}', "size must be", "g.json:"),
        ('{"size": [100, 60], "colour": 1}', "unknown key 'colour'", "g.json:"),
        ('{"size": [100, 60], "walls": [{"from": [0, 0]}]}', "walls[0]", "g.json:"),
        ('{"size": [100, 60], "walls": [{"from": [0, 0], "to": [1, "a"]}]}', "walls[0].to", "g.json:"),
        ('{"size": [100, 60], "walls": [{"from": [0, 0], "to": [1, 1], "thickness": -1}]}', "thickness", "g.json:"),
        ('{"size": [100, 60], "obstacles": [[[0, 0], [1, 1]]]}', "obstacles[0]", "g.json:"),
        ('{"size": [100, 60], "starts": {"a": [1, 1]}}', "start id", "g.json:"),
        ('{"size": [100, 60], "starts": {"1": [500, 1]}}', "outside the 100 x 60 floor", "g.json:"),
        # before: "outside the 3 x 5 grid" for a point on the floor, in the partial column the grid drops
        ('{"size": [110, 60], "starts": {"1": [105, 5]}}',
         "is on the 110 x 60 floor but past its last whole cell: the 3 x 5 grid .* covers x 0..100, y 0..60",
         "g.json:"),
        ('{"size": [10, 10]}', "smaller than one cell", "g.json:"),
        # before: 'floor 10.0 x 30.0 is smaller than one cell of 20.0' and no way out
        ('{"size": [10, 30]}', r"floor 10 x 30 is smaller than one cell of 20 \(robot diameter 18\): use "
         r"--robot-diameter 9 or less$", "g.json:"),
        ('{"size": [100, 60], "obstacles": [[[0, 0], [100, 0], [100, 60], [0, 60]]]}', "no free cell", "g.json:"),
        ('{"size": [100, 60], "obstacles": [[[0, 0], [30, 0], [30, 30], [0, 30]]], "starts": {"1": [5, 5]}}',
         "where a robot of diameter 18 .cells of 20. does not fit", "g.json:"),
        ('{"size": [100, 60], "starts": {"1": [5, 5], "2": [6, 6]}}', "same cell", "g.json:"),
        # before: dropped without a word (it blocked nothing)
        ('{"size": [100, 60], "obstacles": [[[200, 0], [230, 0], [230, 30]]]}',
         "obstacles[0] lies wholly outside the 100 x 60 floor", "g.json:"),
        ('{"size": [100, 60], "walls": [{"from": [0, -20], "to": [100, -20], "thickness": 4}]}',
         "walls[0] lies wholly outside", "g.json:"),
        # before: the last one won without a word (robot 1's first start dropped), at the object's line
        ('{"size": [100, 60],\n "starts": {"1": [5, 5]},\n "starts": {"1": [50, 50]}}',
         "duplicate key 'starts'", "g.json:1:1:"),
        ('{"size": [100, 60],\n "starts": {"1": [5, 5],\n   "1": [50, 50]}}', "duplicate key '1'", "g.json:2:12:"),
        ('{"size": [100, 60], "walls": [{"from": [0, 0], "to": [1, 1], "to": [9, 9]}]}', "duplicate key 'to'",
         "g.json:1:31:"),
        # before: taken silently (a bow-tie, its points not in order around it)
        ('{"size": [100, 60], "obstacles": [[[40, 10], [80, 50], [80, 10], [40, 50]]]}',
         "obstacles.0. crosses or touches itself: its edge from point 0 to 1 meets its edge from point 2 to 3",
         "g.json:"),
        # a figure-eight whose loops touch at one corner
        ('{"size": [100, 60], "obstacles": [[], [[40, 10], [60, 10], [60, 30], [40, 30], [40, 10], [20, 10], '
         '[20, 0]]]}'.replace("[], ", ""), "obstacles.0. crosses or touches itself", "g.json:"),
        ('{"size": [100, 60], "obstacles": [[[40, 10], [80, 10], [40, 10]]]}', "at least 3 distinct points",
         "g.json:"),
        # before: taken, with numpy overflow warnings, and the wall covering the floor blocked nothing
        ('{"size": [100, 60], "walls": [{"from": [0, 0], "to": [1e308, 1e308], "thickness": 1e308}]}',
         "walls.0..to must be a point .x, y. of two numbers .at most 1e.12 in size.", "g.json:"),
        ('{"size": [100, 60], "obstacles": [[[1e308, 0], [-1e308, 0], [0, 1e308]]]}', "obstacles.0..0. must be",
         "g.json:"),
        ('{"size": [100, 60], "walls": [{"from": [0, 0], "to": [9, 9], "thickness": 1e200}]}',
         "walls.0..thickness must be a number >= 0 .at most 1e.12.", "g.json:"),
        ('{"size": [1e300, 1e300]}', "size must be .width, height. of two positive numbers .at most 1e.12.", "g.json:"),
        # QA round 7, before: tracebacks (OverflowError of math.isfinite, RecursionError, ValueError of int())
        ('{"size": [' + "9" * 400 + ', 60]}', "size must be .width, height. of two positive numbers", "g.json:"),
        ('{"size": [100, 60], "starts": {"1": [-' + "9" * 400 + ', 1]}}', "starts.'1'. must be a point", "g.json:"),
        ('{"size": [100, 60], "walls": [{"from": [0, 0], "to": [9, 9], "thickness": ' + "9" * 400 + '}]}',
         "walls.0..thickness must be a number", "g.json:"),
        ('{"size": [' + "9" * 5000 + ', 60]}', "bad JSON: a number of thousands of digits", "g.json:"),
        ('{"size": [100, 60], "x": ' + "[" * 100000 + "]" * 100000 + '}', "bad JSON: nested too deep", "g.json:"),
        ('{"size": [100, 60], "starts": {"\u00b2": [5, 5]}}', "start id '\u00b2' must be a positive integer",
         "g.json:"),
    ],
)
def test_bad_geometric_plans(text, words, prefix):
    with pytest.raises(MapError, match=words.replace("[", r"\[").replace("]", r"\]")) as info:
        parse_json_text(text, "g.json", 20.0)
    assert str(info.value).startswith(prefix), str(info.value)
    assert "\n" not in str(info.value)


def test_polygons_given_closed_or_with_a_repeated_point_or_round_are_simple():
    from misc_world.floorplan.geometric import polygon_self_contact

    square = ((40.0, 10.0), (80.0, 10.0), (80.0, 50.0), (40.0, 50.0))
    assert polygon_self_contact(square) is None
    assert polygon_self_contact((*square, square[0])) is None  # closed as GeoJSON writes it
    assert polygon_self_contact((square[0], square[0], *square[1:])) is None
    assert polygon_self_contact(square[::-1]) is None  # the other winding
    circle = tuple((50 + 20 * np.cos(a), 30 + 20 * np.sin(a)) for a in np.linspace(0, 2 * np.pi, 64, endpoint=False))
    assert polygon_self_contact(circle) is None
    u = ((0.0, 0.0), (30.0, 0.0), (30.0, 30.0), (20.0, 30.0), (20.0, 10.0), (10.0, 10.0), (10.0, 30.0), (0.0, 30.0))
    assert polygon_self_contact(u) is None  # not convex, still simple
    star = tuple((50 + 20 * np.cos(a), 30 + 20 * np.sin(a)) for a in np.arange(5) * 4 * np.pi / 5)
    assert polygon_self_contact(star) is not None  # a pentagram in one stroke
    plan = plan_of({"size": [100, 60], "obstacles": [[list(p) for p in (*square, square[0])]]})
    assert plan.blocked.any()


def test_bad_json_file(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text('{"size": [100, 60],,}')
    with pytest.raises(MapError, match="bad JSON") as info:
        load(str(path))
    assert str(info.value).startswith(f"{path}:1:")


def test_json_with_a_byte_order_mark(tmp_path):
    # before: "m.json:1:1: bad JSON: Unexpected UTF-8 BOM (decode using utf-8-sig)" (ASCII maps took it)
    text = (MAPS / "thin_wall.json").read_text()
    (tmp_path / "m.json").write_bytes("\ufeff".encode() + text.encode())
    plain = load(str(MAPS / "thin_wall.json"))
    plan = load(str(tmp_path / "m.json"))
    assert plan.blocked.tolist() == plain.blocked.tolist() and plan.edge_blocked == plain.edge_blocked


def test_the_near_primitives_give_the_clearance_of_all_of_them_where_it_counts():
    """robot_truth tests swept segments against the few primitives near each (``_Near``): wherever the
    clearance over every primitive is at most ``within`` it is the same number, elsewhere above it."""
    from misc_world.floorplan.geometric import _Near

    rng = np.random.default_rng(7)
    m, n, length, within = 60, 3000, 20.0, 9.2
    prims = np.column_stack([rng.uniform(0, 400, (m, 4)), rng.choice([0.0, 0.0, 2.5, 7.0], m)])
    ox, oy = rng.uniform(0, 400, n), rng.uniform(0, 400, n)
    ang, t = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, length, n)
    p1x, p1y = ox + t * np.cos(ang), oy + t * np.sin(ang)
    every = (segment_segment_distance(ox[:, None], oy[:, None], p1x[:, None], p1y[:, None], *prims[:, :4].T)
             - prims[:, 4]).min(axis=1)
    near = _Near(prims, ox, oy, length, within).clearance(ox, oy, p1x, p1y)
    close = every <= within
    assert 100 < close.sum() < n  # both kinds occur
    assert np.array_equal(near[close], every[close])
    assert (near[~close] > within).all()
    assert _Near(prims, ox[:0], oy[:0], length, within).clearance(ox[:0], oy[:0], p1x[:0], p1y[:0]).size == 0


def test_grid_shape_of_a_geometric_plan_is_the_loaded_plans_and_known_before_it_is_built(tmp_path):
    # misc-sim, misc-world run and misc-mapstore refuse a grid too large for a run from this shape,
    # before computing the ground truth (seconds a million cells)
    import json

    from misc_world.floorplan import grid_shape_of, load

    f = tmp_path / "p.json"
    f.write_text(json.dumps({"size": [333, 121], "walls": [], "obstacles": []}))
    for spec in ("paper", str(f)):
        for d in (None, 7.3, 18, 25, 61.0):
            plan = load(spec, d)
            assert grid_shape_of(spec, d) == (plan.rows, plan.cols), (spec, d)
    assert grid_shape_of("paper", 0.5) == (1260, 1620)
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    assert [grid_shape_of(s) for s in ("tees", str(bad), str(tmp_path / "none.json"), "m.txt")] == [None] * 4
