"""The cost-to-go field the driver's detour scores its motions with (planning/costmap.py):
every cell of the grid against a hand-derived field (free ground) or a plain Dijkstra
written here over costs built from the module's rules with scipy (obstacles, flat
non-road)."""

import heapq
import math

import numpy as np
import pytest
from scipy import ndimage

from smallobstacle.planning.costmap import FLAT_COST, NEAR_COST, cost_to_go
from smallobstacle.planning.route import CLEARANCE_PX, CLEARANCE_WEIGHT

CELL = 0.05
X0, Y0, NY, NX = -1.0, -2.0, 80, 60  # the default 2 m extent: x in [-1, 2], y in [-2, 2]


def cell_of(xy) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of robot-frame points (N, 2) on the default grid."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    return (np.floor(np.round((xy[:, 1] - Y0) / CELL, 6)).astype(int),
            np.floor(np.round((xy[:, 0] - X0) / CELL, 6)).astype(int))


def expected_costs(points, radius_cells: int, flat=None) -> np.ndarray:
    """The per-cell costs the module docstring describes, built with scipy's exact
    Euclidean distance transform: inf on an obstacle cell, NEAR_COST within the radius
    (whole cells, so that "within" is exact: a cell 6 cells from one is within 0.3 m)
    of one, else 1 + CLEARANCE_WEIGHT exp(-d / CLEARANCE_PX) (d: cells to the nearest
    cell within the radius), at least FLAT_COST on a flat cell."""
    occupied = np.zeros((NY, NX), bool)
    rows, cols = cell_of(points)
    occupied[rows, cols] = True
    # (scipy's transform needs a zero somewhere: no obstacle, nothing inflated, cost 1)
    clear = ~occupied.any() | (ndimage.distance_transform_edt(~occupied) > radius_cells)
    costs = np.ones((NY, NX))
    if not clear.all():
        costs += CLEARANCE_WEIGHT * np.exp(-ndimage.distance_transform_edt(clear)
                                           / CLEARANCE_PX)
    costs[~clear] = NEAR_COST
    if flat is not None:
        f_rows, f_cols = cell_of(flat)
        costs[f_rows, f_cols] = np.maximum(costs[f_rows, f_cols], FLAT_COST)
    costs[occupied] = np.inf
    return costs


def dijkstra_m(costs: np.ndarray, goal: tuple[int, int]) -> np.ndarray:
    """Least cost (metres) from every cell to ``goal`` over 8-connected moves, a move
    between cells a and b costing (cost_a + cost_b) / 2 times its length in cells
    (MCP_Geometric's rule); inf cells are never entered."""
    best = np.full(costs.shape, np.inf)
    best[goal] = 0.0
    heap = [(0.0, goal)]
    while heap:
        d, (r, c) = heapq.heappop(heap)
        if d > best[r, c]:
            continue
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                rr, cc = r + dr, c + dc
                if (dr, dc) == (0, 0) or not (0 <= rr < NY and 0 <= cc < NX) \
                        or not np.isfinite(costs[rr, cc]):
                    continue
                nd = d + (costs[r, c] + costs[rr, cc]) / 2 * math.hypot(dr, dc)
                if nd < best[rr, cc]:
                    best[rr, cc] = nd
                    heapq.heappush(heap, (nd, (rr, cc)))
    return best * CELL


def assert_field(field, expected: np.ndarray) -> None:
    assert (field.x0, field.y0, field.cell_m, field.field.shape) == (X0, Y0, CELL, (NY, NX))
    np.testing.assert_array_equal(np.isinf(field.field), np.isinf(expected))
    finite = np.isfinite(expected)
    # cv2's distance transform is float32: the clearance costs agree to ~1e-7
    np.testing.assert_allclose(field.field[finite], expected[finite], rtol=1e-6, atol=1e-9)


def test_free_ground_costs_the_octile_distance_to_the_goal_in_every_cell():
    field = cost_to_go(np.zeros((0, 2)), (1.5, 0.0), radius_m=0.3)
    assert field.field.shape == (NY, NX)  # y in [-2, 2], x in [-1, 2] at 5 cm
    # The goal (1.5, 0) is cell (row 40, col 50). With nothing inflated every cell costs 1,
    # so the least cost over 8-connected moves is the octile distance: max - min straight
    # steps plus min diagonal ones, in 5 cm cells.
    rows, cols = np.mgrid[0:NY, 0:NX]
    dr, dc = np.abs(rows - 40), np.abs(cols - 50)
    octile = CELL * (np.maximum(dr, dc) - np.minimum(dr, dc) + math.sqrt(2) * np.minimum(dr, dc))
    np.testing.assert_allclose(field.field, octile, rtol=1e-12, atol=1e-12)
    at = field.at(np.array([[1.5, 0.0], [0.5, 0.0], [0.0, 0.0], [1.5, 1.0]]))
    np.testing.assert_allclose(at, [0.0, 1.0, 1.5, 1.0], rtol=1e-12)  # whole cells away
    assert np.isinf(field.at(np.array([[5.0, 0.0], [0.0, -2.5]]))).all()  # off the grid


def test_the_field_leads_round_a_wall_through_its_gap():
    ys = np.arange(-2.0, 2.0, 0.02)
    wall = np.column_stack([np.full(ys.size, 1.0), ys])
    wall = wall[np.abs(wall[:, 1] - 1.0) > 0.5]  # a 1 m gap centred at y = 1
    field = cost_to_go(wall, (1.8, 0.0), radius_m=0.3)
    # Every cell: the Dijkstra over the rule's costs from the goal's cell (1.8, 0).
    assert_field(field, dijkstra_m(expected_costs(wall, 6), (40, 56)))
    start = float(field.at(np.array([[0.0, 0.0]]))[0])
    via_gap = math.hypot(1.0, 1.0) + math.hypot(0.8, 1.0)  # straight to the gap and back
    # Round, not through: at least the way by the gap, dearer near its edges (the
    # clearance costs) but not by more than 2.5 times.
    assert via_gap - 0.1 < start < 2.5 * via_gap
    # In front of the gap is nearer the goal, by the field, than in front of the wall.
    before_gap, before_wall = field.at(np.array([[0.5, 1.0], [0.5, 0.0]]))
    assert before_gap < before_wall
    # Beside the wall, nearer it than the robot's radius (columns 34-46), a cell costs
    # NEAR_COST: from x = 0.8 (column 36) the way out of that band alone crosses two
    # whole NEAR_COST cells (2 m); 3.03 m more than from x = 0.5 (column 30) in all.
    near, far = field.at(np.array([[0.8, 0.0], [0.5, 0.0]]))
    assert near - far == pytest.approx(3.0334, abs=1e-4)
    assert near - far > 2 * NEAR_COST * CELL
    assert np.isinf(field.at(np.array([[1.0, 0.0]]))[0])  # on the wall itself


def test_a_goal_inside_an_obstacle_moves_to_the_nearest_clear_cell():
    box = np.array([[x, y] for x in np.arange(1.2, 1.61, 0.02)
                    for y in np.arange(-0.2, 0.21, 0.02)])
    field = cost_to_go(box, (1.4, 0.0), radius_m=0.25)
    assert np.isfinite(field.at(np.array([[0.0, 0.0]]))[0])
    zero = np.argwhere(field.field == 0.0)
    assert len(zero) == 1
    row, col = zero[0]
    # The goal's cell (row 40, col 48) is in the box; the new goal is one of the clear
    # cells nearest to it, and the field is the Dijkstra from there, in every cell.
    costs = expected_costs(box, 5)
    clear_r, clear_c = np.nonzero(costs < NEAR_COST)
    gaps = np.hypot(clear_r - 40, clear_c - 48)
    assert math.hypot(row - 40, col - 48) == pytest.approx(gaps.min())
    assert_field(field, dijkstra_m(costs, (int(row), int(col))))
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
    assert_field(across, dijkstra_m(expected_costs(np.zeros((0, 2)), 6, flat=band), (40, 56)))
    start, start_free = across.at(np.zeros((1, 2)))[0], free.at(np.zeros((1, 2)))[0]
    # 8 cells of the band at FLAT_COST instead of 1 (5 cm each): 8 x 4 x 0.05 = 1.6 m more
    assert start - start_free == pytest.approx(8 * (FLAT_COST - 1) * 0.05, abs=0.06)
    gap = band[np.abs(band[:, 1] - 0.5) > 0.3]  # a 0.6 m gap centred at y = 0.5
    round_ = cost_to_go(np.zeros((0, 2)), (1.8, 0.0), 0.3, flat=gap)
    assert_field(round_, dijkstra_m(expected_costs(np.zeros((0, 2)), 6, flat=gap), (40, 56)))
    start_gap = round_.at(np.zeros((1, 2)))[0]
    assert start_free < start_gap < start  # the way through the gap: longer, cheaper
    wall = cost_to_go(band, (1.8, 0.0), 0.3)
    assert np.isinf(wall.at(np.zeros((1, 2)))[0])  # the same cells as obstacles: no way
