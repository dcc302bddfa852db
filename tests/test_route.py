"""The minimum-cost route the planner falls back on when the APF fails (planning/route.py)."""

import cv2
import numpy as np
import pytest

from smallobstacle.config import InputError, PlanningConfig, load_config, planning_config
from smallobstacle.frame import CameraIntrinsics
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.planning.apf import footprint_half_sides, inflate_obstacles, plan_path
from smallobstacle.planning.backhalf import BackHalf
from smallobstacle.planning.route import resample, route_costs, route_plan
from smallobstacle.sim.camera import CameraModel

CFG = PlanningConfig()


def bar_ahead() -> np.ndarray:
    """A wide bar on the robot's centre line: the APF's forces balance in front of it."""
    road = np.ones((200, 200), np.uint8)
    road[100:110, 40:160] = 0
    return road


def test_the_route_goes_round_an_obstacle_the_apf_stalls_at():
    road = bar_ahead()
    apf = plan_path(road, (20, 100), CFG)
    assert apf.status == "oscillating"
    plan = route_plan(road, (20, 100), CFG, apf=apf)
    assert plan.status == "reached" and plan.rotate_deg == 0.0
    np.testing.assert_array_equal(plan.path_px[0], [199, 100])  # from the robot's pixel
    assert np.hypot(*(plan.path_px[-1] - [20, 100])) <= CFG.step_px
    # One step_px apart along the route (chords: shorter round corners), and every
    # point off the inflated map.
    steps = np.hypot(*np.diff(plan.path_px, axis=0).T)
    assert (steps <= CFG.step_px + 1e-6).all() and (steps[:-1] > 0.9 * CFG.step_px).all()
    assert np.median(steps) == pytest.approx(CFG.step_px)
    free = ~inflate_obstacles(road, *footprint_half_sides(road.shape, CFG))
    pixels = np.rint(plan.path_px).astype(int)
    assert free[pixels[:, 0], pixels[:, 1]].all()
    # It passes the bar at one of its ends (columns 40 and 159), beyond the footprint.
    k = int(footprint_half_sides(road.shape, CFG)[1][0])  # 4 px at 200 wide
    at_bar = plan.path_px[(plan.path_px[:, 0] >= 100) & (plan.path_px[:, 0] < 110), 1]
    assert len(at_bar) and ((at_bar < 40 - k).all() or (at_bar > 159 + k).all())


def test_no_way_through_leaves_the_apf_plan_and_its_recovery():
    road = np.ones((240, 320), np.uint8)
    road[100:130, :] = 0  # a wall across the whole image
    apf = plan_path(road, (40, 160), CFG)
    assert apf.status in ("blocked", "oscillating")
    plan = route_plan(road, (40, 160), CFG, apf=apf)
    # Nothing beyond the wall is reachable: the route does not reach, and it is given
    # only if it gets nearer the destination than the APF's own path, with its status.
    assert plan is None or (plan.status == apf.status and plan.rotate_deg == apf.rotate_deg
                            and plan.path_px[:, 0].min() >= 130)


def test_a_robot_whose_footprint_already_collides_gets_no_route():
    road = np.ones((200, 200), np.uint8)
    road[190:, 95:105] = 0  # non-road right under the robot
    assert route_plan(road, (20, 100), CFG) is None


def test_the_back_half_falls_back_on_the_route_unless_the_config_says_none():
    road = bar_ahead()
    routed, _, timings = BackHalf(plan_cfg=PlanningConfig(fallback="route")).run(road)
    paper, _, _ = BackHalf(plan_cfg=PlanningConfig(fallback="none")).run(road)
    assert routed.status == "reached" and paper.status == "oscillating"
    assert routed.destination == paper.destination
    assert set(timings) == {"morphology", "destination", "apf", "total"}
    assert planning_config(load_config("compact")).fallback == "route"
    assert planning_config(load_config("paper")).fallback == "none"
    with pytest.raises(InputError, match="planning.fallback"):
        PlanningConfig(fallback="astar")


def test_a_metric_route_has_ground_coordinates_of_its_pixels():
    cam = CameraModel(width=320, height=240)
    ground = GroundModel(cam.intrinsics, cam.height_m, cam.pitch_deg)
    road = np.ones((240, 320), np.uint8)
    cv2.circle(road, (160, 150), 12, 0, -1)  # a small obstacle on the centre line
    apf = plan_path(road, (90, 160), CFG, ground)
    plan = route_plan(road, (90, 160), CFG, ground, apf)
    assert plan is not None and plan.status == "reached"
    x, y = ground.pixel_to_ground(plan.path_px[:, 0], plan.path_px[:, 1])
    np.testing.assert_allclose(plan.path_m, np.stack([x, y], axis=1))
    assert (np.diff(plan.path_m[:, 0]) > -0.05).all()  # it heads away from the robot


def test_route_costs_grow_towards_obstacles_and_resample_keeps_the_ends():
    free = np.ones((9, 9), bool)
    free[4, 4] = False
    costs = route_costs(free)
    assert np.isinf(costs[4, 4]) and costs[4, 5] > costs[4, 7] > costs[4, 8] > 1.0
    np.testing.assert_allclose(costs[4, 5], 1 + 4 * np.exp(-1 / 4))
    line = np.array([[0.0, 0.0], [0.0, 10.0], [5.0, 10.0]])
    points = resample(line, 4.0)
    np.testing.assert_allclose(points, [[0, 0], [0, 4], [0, 8], [2, 10], [5, 10]])
    np.testing.assert_array_equal(resample(line[:1], 4.0), line[:1])


def test_free_cells_of_one_pixel_are_the_inflated_map_and_coarser_cells_sample_it():
    from smallobstacle.planning.route import free_cells

    rng = np.random.default_rng(4)
    road = (rng.random((60, 80)) > 0.02).astype(np.uint8)
    k_rows, k_cols = rng.integers(0, 4, 60), rng.integers(0, 6, 60)
    table = cv2.integral((road == 0).view(np.uint8))
    fine = ~inflate_obstacles(road, k_rows, k_cols)
    np.testing.assert_array_equal(free_cells(table, k_rows, k_cols, 1), fine)
    coarse = free_cells(table, k_rows, k_cols, 4)
    assert coarse.shape == (15, 20)
    np.testing.assert_array_equal(coarse, fine[2::4, 2::4])  # each cell's centre pixel


def test_the_route_s_cached_cell_boxes_give_the_free_cells_on_every_road():
    import dataclasses

    from smallobstacle.planning.route import _cells, box_free, free_cells

    rng = np.random.default_rng(5)
    ground = GroundModel(CameraIntrinsics.default().scaled(0.5, 0.5), 1.2, 15.0)
    for g in (None, ground):
        for cell in (1, 3, 4):
            cfg = dataclasses.replace(CFG, route_cell_px=cell)
            cells = _cells((240, 320), cfg, g, cell)
            assert _cells((240, 320), cfg, dataclasses.replace(g) if g else None, cell) is cells
            k_rows, k_cols = footprint_half_sides((240, 320), cfg, g)
            np.testing.assert_array_equal(cells.k_rows, k_rows)
            for _ in range(3):
                road = (rng.random((240, 320)) > 0.003).astype(np.uint8)
                table = cv2.integral((road == 0).view(np.uint8))
                np.testing.assert_array_equal(box_free(table, cells.corners),
                                              free_cells(table, k_rows, k_cols, cell))


def test_the_route_on_cells_agrees_in_status_with_the_route_on_every_pixel():
    import dataclasses

    from smallobstacle.planning.destination import local_destination
    from smallobstacle.planning.morphology import refine_road
    from smallobstacle.planning.samples import KINDS, road_mask

    ground = GroundModel(CameraIntrinsics.default(), 1.2, 15.0)
    fine_cfg = dataclasses.replace(CFG, route_cell_px=1)
    compared = []
    for kind in KINDS:
        for seed in range(10):
            road = refine_road(road_mask(kind, 640, 480, seed))
            destination = local_destination(road, CFG.alpha, CFG.destination)
            if destination is None:
                continue
            for g in (None, ground):
                apf = plan_path(road, destination, CFG, g)
                if apf.status == "reached":
                    continue
                coarse = route_plan(road, destination, CFG, g, apf) or apf
                fine = route_plan(road, destination, fine_cfg, g, apf) or apf
                compared.append((coarse.status, fine.status))
                if coarse.status == "reached":  # a route on cells keeps to free pixels
                    path = np.round(coarse.path_px).astype(int)
                    k = footprint_half_sides(road.shape, CFG, g)
                    assert (~inflate_obstacles(road, *k))[path[:, 0], path[:, 1]].mean() > 0.95
    assert len(compared) >= 30
    assert sum(a == b for a, b in compared) / len(compared) >= 0.95
    assert CFG.route_cell_px == 4


def test_the_search_ends_at_the_reached_cell_nearest_the_destination_first_in_row_order():
    from smallobstacle.planning.route import _search

    rng = np.random.default_rng(8)
    for _ in range(12):
        grid = rng.random((30, 40)) > 0.25
        grid[29, 20] = True  # the start's cell, robot at (119, 81) with cells of 4
        destination = (int(rng.integers(0, 120)), int(rng.integers(0, 160)))
        points, miss = _search(grid, (119, 81), destination, 4, (120, 160))
        # The reached cells: the start's 8-connected free component.
        _, labels = cv2.connectedComponents(grid.view(np.uint8), connectivity=8)
        rows, cols = np.nonzero(labels == labels[29, 20])
        gap = np.hypot(rows * 4 + 2 - destination[0], cols * 4 + 2 - destination[1])
        best = int(np.argmin(gap))  # row-major first on a tie
        assert miss == float(gap[best])
        np.testing.assert_array_equal(points[-1], [rows[best] * 4 + 2, cols[best] * 4 + 2])
        np.testing.assert_array_equal(points[0], [119, 81])
        assert grid[tuple((points[1:] // 4).astype(int).T)].all()  # through free cells


def test_route_points_stay_inside_a_plan_whose_size_is_no_multiple_of_the_cells():
    # A RealSense at 848x480 plans at 320x181: the last row of cells (rows 180-183)
    # holds one image row, so its unclipped centre, row 182, lies outside the image.
    cfg = PlanningConfig(route_cell_px=4)
    for shape, destination in (((181, 320), (180, 20)), ((181, 318), (178, 316))):
        road = np.ones(shape, np.uint8)
        road[:150, :] = 0  # only the bottom rows are road: the route runs along them
        plan = route_plan(road, destination, cfg)
        assert plan is not None and plan.status == "reached"
        rows, cols = plan.path_px.T
        assert rows.max() <= shape[0] - 1 and cols.max() <= shape[1] - 1
        assert rows.min() >= 0 and cols.min() >= 0
        assert np.hypot(*(plan.path_px[-1] - destination)) <= cfg.step_px
