"""The cost-to-go field the driver's detour scores its motions with (planning/costmap.py)."""

import math

import numpy as np
import pytest

from smallobstacle.planning.costmap import FLAT_COST, NEAR_COST, cost_to_go


def test_free_ground_costs_the_distance_to_the_goal():
    field = cost_to_go(np.zeros((0, 2)), (1.5, 0.0), radius_m=0.3)
    assert field.field.shape == (80, 60)  # y in [-2, 2], x in [-1, 2] at 5 cm
    at = field.at(np.array([[1.5, 0.0], [0.5, 0.0], [0.0, 0.0], [1.5, 1.0]]))
    assert at[0] == 0.0
    # 8-connected moves through cells costing 1 + 4 exp(-d / 4) (d in cells from the
    # nearest inflated cell; none here, so 1): the straight distances, to a cell.
    np.testing.assert_allclose(at[1:], [1.0, 1.5, 1.0], atol=0.051)
    assert np.isinf(field.at(np.array([[5.0, 0.0], [0.0, -2.5]]))).all()  # off the grid


def test_the_field_leads_round_a_wall_through_its_gap():
    ys = np.arange(-2.0, 2.0, 0.02)
    wall = np.column_stack([np.full(ys.size, 1.0), ys])
    wall = wall[np.abs(wall[:, 1] - 1.0) > 0.5]  # a 1 m gap centred at y = 1
    field = cost_to_go(wall, (1.8, 0.0), radius_m=0.3)
    start = float(field.at(np.array([[0.0, 0.0]]))[0])
    via_gap = math.hypot(1.0, 1.0) + math.hypot(0.8, 1.0)  # straight to the gap and back
    # Round, not through: at least the way by the gap, dearer near its edges (the
    # clearance costs) but not by more than 2.5 times.
    assert via_gap - 0.1 < start < 2.5 * via_gap
    # In front of the gap is nearer the goal, by the field, than in front of the wall.
    before_gap, before_wall = field.at(np.array([[0.5, 1.0], [0.5, 0.0]]))
    assert before_gap < before_wall
    # Beside the wall, nearer it than the robot's radius, a cell costs NEAR_COST a cell.
    near, far = field.at(np.array([[0.8, 0.0], [0.5, 0.0]]))
    assert near - far > 0.1 * NEAR_COST * 0.05
    assert np.isinf(field.at(np.array([[1.0, 0.0]]))[0])  # on the wall itself


def test_a_goal_inside_an_obstacle_moves_to_the_nearest_clear_cell():
    box = np.array([[x, y] for x in np.arange(1.2, 1.61, 0.02)
                    for y in np.arange(-0.2, 0.21, 0.02)])
    field = cost_to_go(box, (1.4, 0.0), radius_m=0.25)
    assert np.isfinite(field.at(np.array([[0.0, 0.0]]))[0])
    zero = np.argwhere(field.field == 0.0)
    assert len(zero) == 1
    row, col = zero[0]
    x, y = field.x0 + (col + 0.5) * 0.05, field.y0 + (row + 0.5) * 0.05
    gap = np.hypot(box[:, 0] - x, box[:, 1] - y).min()
    assert gap == pytest.approx(0.25, abs=0.06)  # just clear of the box by the radius


def test_flat_non_road_is_crossed_only_where_the_way_round_is_dearer():
    """A 0.4 m band of flat non-road (a painted patch, a grass verge) across the way is
    crossed, at FLAT_COST a cell, when it spans the grid, and gone round through a gap
    when it leaves one; the same cells as obstacles close the way."""
    ys = np.arange(-2.0, 2.0, 0.02)
    band = np.array([[x, y] for x in np.arange(0.8, 1.2, 0.02) for y in ys])
    across = cost_to_go(np.zeros((0, 2)), (1.8, 0.0), 0.3, flat=band)
    free = cost_to_go(np.zeros((0, 2)), (1.8, 0.0), 0.3)
    start, start_free = across.at(np.zeros((1, 2)))[0], free.at(np.zeros((1, 2)))[0]
    # 8 cells of the band at FLAT_COST instead of 1 (5 cm each): 8 x 4 x 0.05 = 1.6 m more
    assert start - start_free == pytest.approx(8 * (FLAT_COST - 1) * 0.05, abs=0.06)
    gap = band[np.abs(band[:, 1] - 0.5) > 0.3]  # a 0.6 m gap centred at y = 0.5
    round_ = cost_to_go(np.zeros((0, 2)), (1.8, 0.0), 0.3, flat=gap)
    start_gap = round_.at(np.zeros((1, 2)))[0]
    assert start_free < start_gap < start  # the way through the gap: longer, cheaper
    wall = cost_to_go(band, (1.8, 0.0), 0.3)
    assert np.isinf(wall.at(np.zeros((1, 2)))[0])  # the same cells as obstacles: no way
