import dataclasses
import json
import math

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from smallobstacle.config import PlanningConfig
from smallobstacle.frame import CameraIntrinsics
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.planning.apf import (
    Plan,
    attractive_force,
    blocked_plan,
    footprint_half_sides,
    inflate_obstacles,
    obstacle_boundaries,
    plan_path,
    repulsive_force,
)
from smallobstacle.planning.destination import local_destination
from smallobstacle.planning.morphology import refine_road
from smallobstacle.planning.reference import plan_path_reference
from smallobstacle.planning.samples import road_mask

CFG = PlanningConfig()


def test_forces_follow_eqs_13_to_15_on_a_hand_built_map():
    road = np.ones((21, 21), np.uint8)
    road[11, 13] = 0          # o_1: lateral +3, forward +4 from the robot: d = 5
    road[14:17, 2:5] = 0      # o_2: nearest pixel (15, 4), lateral -6, forward 0: d = 6
    points, starts = obstacle_boundaries(road)
    assert len(starts) == 2
    robot, goal = (15, 10), (7, 4)  # goal: lateral -6, forward +8, d_g = 10
    f_r = repulsive_force(robot, points, starts, mu_r=2.0)
    f_a = attractive_force(robot, goal, mu_a=100.0)
    # Image vectors (row, col) = (-cos theta, sin theta). Eq. 13:
    # 2 * (1/25 * (sin, cos) = (0.6, 0.8) + 1/36 * (-1, 0)); Eq. 14: 100/100 * (-0.6, 0.8).
    assert f_r[1] == pytest.approx(2 * (0.6 / 25 - 1 / 36), abs=1e-12)
    assert f_r[0] == pytest.approx(-2 * 0.8 / 25, abs=1e-12)
    assert f_a == pytest.approx((-0.8, -0.6), abs=1e-12)
    # Eq. 15 steers the first step: (row, col) moves by step * F / |F|.
    cfg = dataclasses.replace(CFG, mu_r=2.0, mu_a=100.0, step_px=2.0,
                              robot_width_fraction=2 / 21)  # 1 px half-width
    plan = plan_path(road[:16], goal, cfg)  # robot at the bottom centre (15, 10)
    force = np.subtract(f_a, f_r)
    np.testing.assert_allclose(plan.path_px[0], [15, 10])
    np.testing.assert_allclose(plan.path_px[1], [15, 10] + 2 * force / np.hypot(*force),
                               atol=1e-12)


def test_nearest_pixel_ties_go_to_the_first_in_row_major_order():
    road = np.ones((20, 21), np.uint8)
    road[5, 9] = road[5, 11] = 0  # equally near the robot at (15, 10): d^2 = 101
    points, starts = obstacle_boundaries(road)
    assert len(starts) == 2  # two obstacles: their lateral pushes cancel
    assert repulsive_force((15, 10), points, starts, 1.0) == \
        pytest.approx((-20 / 101 ** 1.5, 0.0), abs=1e-15)
    road[4, 10] = 0  # joins them (8-connected) into one obstacle, (4, 10) farther: d^2 = 121
    points, starts = obstacle_boundaries(road)
    assert len(starts) == 1 and points.tolist() == [[4, 10], [5, 9], [5, 11]]
    # The tie between (5, 9) and (5, 11) goes to (5, 9): a push to the right (+col).
    assert repulsive_force((15, 10), points, starts, 1.0) == \
        pytest.approx((-10 / 101 ** 1.5, -1 / 101 ** 1.5), abs=1e-15)


def test_obstacles_are_the_8_connected_components_of_non_road():
    rng = np.random.default_rng(3)
    for _ in range(30):
        road = (rng.random((40, 50)) > 0.25).astype(np.uint8)
        road = cv2.morphologyEx(road, cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))
        n, labels = cv2.connectedComponents((road == 0).view(np.uint8), connectivity=8)
        points, starts = obstacle_boundaries(road)
        rows, cols = points.astype(int).T
        groups = np.split(labels[rows, cols], starts[1:])
        assert len(groups) == n - 1
        assert all(len(set(g.tolist())) == 1 for g in groups)  # one component per group
        assert sorted(g[0] for g in groups) == list(range(1, n))  # each component once
        # Exactly the non-road pixels with a road 4-neighbour in the image, row-major.
        padded = np.pad(road, 1)
        touches = (padded[:-2, 1:-1] | padded[2:, 1:-1] | padded[1:-1, :-2] | padded[1:-1, 2:])
        expected = np.argwhere((road == 0) & (touches == 1))
        np.testing.assert_array_equal(np.sort(rows * 50 + cols), expected @ [50, 1])
        for group in np.split(rows * 50 + cols, starts[1:]):
            assert (np.diff(group) > 0).all()


def test_inflated_map_is_a_rectangle_dilation_of_non_road():
    rng = np.random.default_rng(5)
    road = (rng.random((60, 80)) > 0.05).astype(np.uint8)
    for k_rows, k_cols in [(0, 3), (2, 5), (4, 1)]:
        kernel = np.ones((2 * k_rows + 1, 2 * k_cols + 1), np.uint8)
        expected = cv2.dilate((road == 0).view(np.uint8), kernel,
                              borderType=cv2.BORDER_CONSTANT, borderValue=0)
        np.testing.assert_array_equal(inflate_obstacles(road, k_rows, k_cols), expected == 1)


@pytest.mark.parametrize("k_rows, k_cols", [(0, 3), (2, 5), (0, 40), (5, 40), ("varying", None)])
def test_collision_test_is_a_lookup_in_the_inflated_map_of_the_grown_footprint(k_rows, k_cols):
    from smallobstacle.planning.apf import _collision_test, grown_half_sides

    rng = np.random.default_rng(8)
    if k_rows == "varying":  # per row, as with a ground model (integral image; so is (5, 40))
        k_rows, k_cols = np.arange(60) // 20, np.arange(60) // 6
    k_rows, k_cols = (np.broadcast_to(k, (60,)).astype(np.int64) for k in (k_rows, k_cols))
    g_rows, g_cols = grown_half_sides(k_rows), grown_half_sides(k_cols)
    area = (2 * g_rows.mean() + 1) * (2 * g_cols.mean() + 1)
    road = (rng.random((60, 80)) > 0.7 / area).astype(np.uint8)
    collides = _collision_test((road == 0).view(np.uint8), g_rows, g_cols)
    samples = rng.uniform(0, 79, 500) + 1j * rng.uniform(0, 59, 500)
    rows, cols = np.rint(samples.imag).astype(int), np.rint(samples.real).astype(int)
    expected = inflate_obstacles(road, g_rows, g_cols)[rows, cols]
    assert 0.1 < expected.mean() < 1
    np.testing.assert_array_equal(collides(samples), expected)


def test_footprint_on_the_ground_is_the_robot_square_in_pixels():
    ground = GroundModel(CameraIntrinsics(525.0, 525.0, 319.5, 239.5), 1.2, 15.0)
    k_rows, k_cols = footprint_half_sides((480, 640), CFG, ground)
    den = (479 - 239.5) / 525 * math.cos(math.radians(15)) + math.sin(math.radians(15))
    assert k_cols[479] == math.ceil(0.25 * 525 * den / 1.2)       # 77 px half-width
    assert k_rows[479] == math.ceil(0.25 * 525 * den**2 / 1.2)    # 54 rows half-length
    assert k_cols[479] == 77 and k_rows[479] == 54
    assert k_cols[50] == 0 and k_rows[50] == 0                    # above the horizon
    assert (np.diff(k_cols[100:]) >= 0).all()                     # nearer is wider


def test_footprint_on_the_image_plane_scales_with_the_image_width():
    k_rows, k_cols = footprint_half_sides((480, 640), CFG)
    assert (k_rows == 0).all() and (k_cols == 10).all()   # 1/32 of 640 = 20 px wide
    k_rows, k_cols = footprint_half_sides((240, 320), CFG)
    assert (k_rows == 0).all() and (k_cols == 5).all()    # 10 px at 320
    assert footprint_half_sides((48, 100), CFG)[1][0] == 2  # 3.125 px: half 1.56 -> 2


def test_open_road_is_reached_in_a_straight_line():
    road = np.ones((480, 640), np.uint8)
    plan = plan_path(road, (0, 320), CFG)
    assert plan.status == "reached" and plan.rotate_deg == 0.0
    # No obstacles: F = F_a points straight at the goal; 59 steps of 8 px, then the goal.
    assert plan.iterations == 59
    np.testing.assert_allclose(plan.path_px[:, 1], 320.0)
    np.testing.assert_allclose(plan.path_px[:-1, 0], 479.0 - 8.0 * np.arange(60))
    assert np.hypot(*(plan.path_px[-2] - (0, 320))) <= CFG.step_px
    np.testing.assert_array_equal(plan.path_px[-1], [0.0, 320.0])


def test_path_bends_around_an_obstacle_on_the_way():
    road = np.ones((240, 320), np.uint8)
    cv2.circle(road, (163, 140), 20, 0, -1)  # on the straight line, 3 px right of centre
    plan = plan_path(road, (10, 160), CFG)
    assert plan.status == "reached"
    inflated = inflate_obstacles(road, *footprint_half_sides(road.shape, CFG))
    assert not inflated[tuple(np.rint(plan.path_px).astype(int).T)].any()
    assert plan.path_px[:, 1].min() < 160 - 35  # it went round on the left, not through


def test_all_obstacle_map_is_blocked_and_rotates():
    road = np.zeros((480, 640), np.uint8)
    for plan in (plan_path(road, (0, 320), CFG), plan_path(road, None, CFG),
                 blocked_plan(road, CFG)):
        assert plan.status == "blocked"
        assert plan.rotate_deg == 15.0  # no road on either side: ties turn left
        assert plan.path_px.shape == (0, 2)


def test_wall_across_rotates_towards_the_side_with_more_road():
    road = np.ones((240, 320), np.uint8)
    road[100:130, :] = 0      # a wall across the whole image
    road[150:, 260:] = 0      # less road on the right
    plan = plan_path(road, (40, 160), CFG)
    assert plan.status in ("blocked", "oscillating")
    assert plan.rotate_deg == 15.0
    mirrored = plan_path(road[:, ::-1].copy(), (40, 159), CFG)
    assert mirrored.status in ("blocked", "oscillating")
    assert mirrored.rotate_deg == -15.0
    assert blocked_plan(road[:, ::-1], CFG).rotate_deg == -15.0


def test_a_symmetric_obstacle_on_the_centre_line_is_a_local_minimum():
    road = np.ones((240, 320), np.uint8)
    cv2.circle(road, (160, 140), 20, 0, -1)  # symmetric about the robot's column
    plan = plan_path(road, (10, 160), CFG)
    # No lateral force anywhere on the centre line: the robot goes back and forth there.
    assert plan.status == "oscillating" and plan.iterations == 13
    np.testing.assert_array_equal(plan.path_px[:, 1], 160.0)
    np.testing.assert_array_equal(plan.path_px[-4:, 0], [175.0, 183.0, 175.0, 183.0])


def test_obstacle_straight_ahead_is_a_local_minimum():
    road = np.ones((200, 200), np.uint8)
    road[100:110, 40:160] = 0  # wide bar on the centre line: the forces balance
    plan = plan_path(road, (20, 100), CFG)
    assert plan.status == "oscillating"
    assert plan.rotate_deg == 15.0
    assert plan.iterations < 40  # detected, not run to max_iters


def test_metric_path_comes_from_the_ground_model():
    meta = {"intrinsics": {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5},
            "camera_height_m": 1.2, "camera_pitch_deg": 15.0}
    ground = GroundModel.from_meta(meta)
    road = np.ones((480, 640), np.uint8)
    plan = plan_path(road, (200, 320), CFG, ground)
    assert plan.status == "reached"
    x, y = ground.pixel_to_ground(plan.path_px[:, 0], plan.path_px[:, 1])
    np.testing.assert_allclose(plan.path_m, np.stack([x, y], axis=1))
    assert (np.diff(plan.path_m[:, 0]) > 0).all()  # ever further forward
    assert (np.abs(plan.path_m[:, 1]) < 0.01).all()  # half a pixel off the optical axis
    # A 0.5 m robot is 155 px wide on the bottom row: an obstacle 60 px beside it blocks.
    road[470:, 380:] = 0
    assert plan_path(road, (200, 320), CFG, ground).status == "blocked"
    assert plan_path(road, (200, 320), CFG).status == "reached"  # 20 px robot fits


def test_to_json_gives_plain_rounded_numbers():
    path_px = np.array([[479.0, 320.0], [471.123456, 320.5]])
    path_m = np.array([[1.4567891, -0.0001], [np.nan, np.nan]])
    plan = Plan("reached", (np.int64(3), np.int64(4)), path_px, path_m, 0.0, 1)
    out = plan.to_json()
    assert out == {"destination": [3, 4], "status": "reached", "rotate_deg": 0.0,
                   "path_px": [[479.0, 320.0], [471.12, 320.5]],
                   "path_m": [[1.457, -0.0], [None, None]]}
    assert type(out["destination"][0]) is int and type(out["path_px"][1][0]) is float
    json.dumps(out, allow_nan=False)
    assert blocked_plan(np.ones((4, 4), np.uint8), CFG).to_json()["path_m"] is None


@st.composite
def random_maps(draw):
    """A road map with random rectangles and discs of obstacle, a destination on road."""
    h, w = draw(st.integers(24, 72)), draw(st.integers(24, 96))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    road = np.ones((h, w), np.uint8)
    for _ in range(int(rng.integers(0, 12))):
        r, c = int(rng.integers(0, h)), int(rng.integers(0, w))
        if rng.random() < 0.5:
            cv2.circle(road, (c, r), int(rng.integers(1, 8)), 0, -1)
        else:
            road[r:r + int(rng.integers(1, 20)), c:c + int(rng.integers(1, 20))] = 0
    free_rows, free_cols = np.nonzero(road)
    if free_rows.size == 0:
        return road, None
    i = draw(st.integers(0, free_rows.size - 1))
    return road, (int(free_rows[i]), int(free_cols[i]))


def random_setting(shape: tuple[int, int], step: float, width: int, mu_a: float,
                   metric: bool) -> tuple[PlanningConfig, GroundModel | None]:
    """The planner settings a property test draws: step, robot ``width`` px (0: a point
    robot, as a 1e-12 px width whose half-sides round to 0; the config wants > 0), mu_a,
    and with ``metric`` a camera whose horizon lies inside the image (footprints vary
    per row)."""
    h, w = shape
    width = width or 1e-12
    cfg = dataclasses.replace(CFG, step_px=step, robot_width_fraction=width / w, mu_a=mu_a,
                              robot_width_m=0.02 * width, max_iters=150)
    ground = (GroundModel(CameraIntrinsics(w, w, (w - 1) / 2, (h - 1) / 2), 1.0, 20.0)
              if metric else None)
    return cfg, ground


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_maps(), st.floats(1.0, 9.0), st.integers(0, 12), st.floats(1.0, 1000.0),
       st.booleans())
def test_paths_never_enter_the_inflated_map(case, step, width, mu_a, metric):
    road, destination = case
    h, w = road.shape
    cfg, ground = random_setting(road.shape, step, width, mu_a, metric)
    plan = plan_path(road, destination, cfg, ground)
    assert plan.status in ("reached", "blocked", "oscillating")
    assert plan.path_px.ndim == 2 and plan.path_px.shape[1] == 2
    assert (plan.rotate_deg == 0.0) == (plan.status == "reached")
    assert abs(plan.rotate_deg) in (0.0, 15.0)
    if len(plan.path_px) == 0:
        return
    inflated = inflate_obstacles(road, *footprint_half_sides(road.shape, cfg, ground))
    # Every point of every segment, sampled every 0.02 px, rounds to a free pixel.
    a, b = plan.path_px[:-1], plan.path_px[1:]
    t = np.linspace(0.0, 1.0, 1 + int(math.ceil(step / 0.02)))[:, None, None]
    samples = np.concatenate([plan.path_px, (a + (b - a) * t).reshape(-1, 2)])
    rows, cols = np.rint(samples).astype(int).T
    assert ((rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)).all()
    assert not inflated[rows, cols].any()
    steps = np.hypot(*(b - a).T)
    assert (steps <= step + 1e-9).all()
    if plan.status == "reached":
        assert np.hypot(*(plan.path_px[-1] - destination)) <= step + 1e-9


def same_plan(fast: Plan, reference: Plan) -> None:
    assert (fast.status, fast.destination, fast.iterations, fast.rotate_deg) == \
        (reference.status, reference.destination, reference.iterations, reference.rotate_deg)
    assert fast.path_px.shape == reference.path_px.shape
    np.testing.assert_allclose(fast.path_px, reference.path_px, rtol=0, atol=1e-6)
    if fast.path_m is None:
        assert reference.path_m is None
    else:
        np.testing.assert_allclose(fast.path_m, reference.path_m, rtol=0, atol=1e-6)


@pytest.mark.parametrize("kind", ["corridor", "scattered", "sidewalk"])
def test_path_equals_the_literal_reference_on_sample_maps(kind):
    ground = GroundModel(CameraIntrinsics(525.0, 525.0, 319.5, 239.5), 1.2, 15.0)
    statuses = set()
    for seed in range(3):
        road = refine_road(road_mask(kind, seed=seed))
        destination = local_destination(road)
        plan = plan_path(road, destination, CFG)
        same_plan(plan, plan_path_reference(road, destination, CFG))
        statuses.add(plan.status)
        assert len(plan.path_px) > 20  # a real path, not an early stop
    assert "reached" in statuses
    road = refine_road(road_mask(kind, seed=7))
    destination = local_destination(road)
    same_plan(plan_path(road, destination, CFG, ground),
              plan_path_reference(road, destination, CFG, ground))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_maps(), st.floats(1.0, 9.0), st.integers(0, 12), st.floats(1.0, 1000.0),
       st.booleans())
def test_path_equals_the_literal_reference_on_random_maps(case, step, width, mu_a, metric):
    road, destination = case
    cfg, ground = random_setting(road.shape, step, width, mu_a, metric)
    same_plan(plan_path(road, destination, cfg, ground),
              plan_path_reference(road, destination, cfg, ground))


def test_reference_agrees_in_every_status_and_when_sliding(monkeypatch):
    """Equal plans on maps where the planners end in each status and slide."""
    from smallobstacle.planning import apf

    slides = []
    apf_steps = apf._apf_steps  # the compiled loop; its last result counts the slides

    def counted(*args):
        result = apf_steps(*args)
        slides.append(result[-1])
        return result

    monkeypatch.setattr(apf, "_apf_steps", counted)
    rng = np.random.default_rng(11)
    statuses = set()
    for _ in range(60):
        road = np.ones((48, 64), np.uint8)
        for _ in range(int(rng.integers(1, 8))):
            r, c = int(rng.integers(0, 40)), int(rng.integers(0, 64))
            road[r:r + int(rng.integers(1, 12)), c:c + int(rng.integers(1, 24))] = 0
        destination = (int(rng.integers(0, 12)), int(rng.integers(0, 64)))
        cfg = dataclasses.replace(CFG, mu_a=float(rng.choice([10.0, 100.0, 1000.0])))
        plan = plan_path(road, destination, cfg)
        same_plan(plan, plan_path_reference(road, destination, cfg))
        statuses.add(plan.status)
    assert statuses == {"reached", "blocked", "oscillating"}
    assert sum(slides) >= 10
