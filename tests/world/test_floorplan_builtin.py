"""Built-in scenarios: each loads, is one connected region holding its starts; the paper's counts."""

from __future__ import annotations

import numpy as np
import pytest

from misc_world.floorplan import builtin_names, load
from misc_world.floorplan.groundtruth import components, coverable
from misc_world.floorplan.starts import resolve_starts


def test_names():
    names = builtin_names()
    for required in ("paper", "gates", "tee1", "tee2", "tee3", "pillars", "maze", "cave", "spiral", "open"):
        assert required in names


@pytest.mark.parametrize("name", builtin_names())
def test_builtin_is_one_connected_region_with_its_starts(name):
    plan = load(name)
    labels, n = components(plan)
    assert n == 1, f"{name} has {n} free regions"
    starts = resolve_starts(plan, max(3, len(plan.starts)))
    cover = coverable(plan, starts)
    assert cover.sum() == (~plan.blocked).sum()
    for cell in plan.starts.values():
        assert cover[cell]


def test_paper_matches_section_5():
    plan = load("paper")
    assert (plan.rows, plan.cols) == (35, 45)
    assert plan.cell_size == 20.0
    n = int(coverable(plan, plan.starts).sum())
    assert 1061 <= n <= 1173, n
    assert set(plan.starts) == {"1", "2", "3"}
    corners = {(33, 1), (33, 43), (1, 43), (1, 1)}
    assert set(plan.starts.values()) <= corners
    g = plan.geometry
    assert g is not None and (g.width, g.height) == (900.0, 700.0)
    assert any(len(p) == 3 for p in g.polygons)  # the triangle


@pytest.mark.parametrize("diameter", [13.0, 16.3, 19.0, 25.0, 31.0])
def test_paper_at_any_robot_diameter_has_its_robots_in_three_corners(diameter):
    """The built-in's starts are corners: at a diameter whose cells do not fit the corner point's cell
    (13 put robot 2 in a cell the body overlaps the wall in), each start is the free cell nearest to it."""
    plan = load("paper", diameter)
    cells = plan.starts
    assert set(cells) == {"1", "2", "3"} and len(set(cells.values())) == 3
    assert not any(plan.blocked[c] for c in cells.values())
    free_r, free_c = np.nonzero(~plan.blocked)
    assert cells["1"] == (free_r.max(), free_c.min())  # bottom-left
    assert cells["2"] == (free_r.max(), free_c.max())  # bottom-right
    assert cells["3"] == (free_r.min(), free_c.max())  # top-right


def test_paper_at_a_diameter_its_corner_points_fall_off_the_grid_still_loads():
    """At 100 the cells are 111 and the floor's last partial row (y > 666) is not in the grid: the
    bottom corners' points (y = 670) are outside it, and snap to the nearest free cells too."""
    plan = load("paper", 100.0)
    assert len(set(plan.starts.values())) == 3 and not any(plan.blocked[c] for c in plan.starts.values())


def test_paper_has_three_rooms_joined_by_narrow_doors():
    plan = load("paper")
    # Cut the doors (rows 15-16) and the plan falls apart into three rooms.
    cut = plan.blocked.copy()
    cut[15:17, :] = True
    from misc_world.floorplan.plan import FloorPlan

    labels, n = components(FloorPlan("cut", cut, 20.0))
    assert n == 3
    door_cells = (~plan.blocked[15]).sum()
    assert 0 < door_cells < 10


def test_tees_have_dead_ends_of_width_1_2_3():
    for w in (1, 2, 3):
        plan = load(f"tee{w}")
        assert int((~plan.blocked[1]).sum()) == w


def test_builtin_cell_size_follows_robot_diameter():
    assert load("gates", robot_diameter=0.27).cell_size == pytest.approx(0.3)
    plan = load("paper", robot_diameter=22.5)  # cells of 25
    assert (plan.rows, plan.cols) == (28, 36)
    assert np.count_nonzero(coverable(plan, plan.starts)) > 500
