"""BackHalf: morphology -> destination -> APF on one mask, with timings and the recovery."""

import dataclasses

import numpy as np
import pytest

from smallobstacle.config import PlanningConfig, PostprocessConfig
from smallobstacle.frame import CameraIntrinsics, InputError
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.planning.backhalf import (
    STEPS,
    BackHalf,
    _any_share,
    _enlarged,
    plan_shape,
    validate_road,
)
from smallobstacle.planning.destination import local_destination
from smallobstacle.planning.morphology import refine_road
from smallobstacle.planning.samples import road_mask

FULL = PlanningConfig(plan_width_px=None)  # plan at the mask's own 640x480


def test_run_returns_plan_refined_road_and_step_timings():
    raw = road_mask("scattered", seed=2)
    plan, road, timings = BackHalf(plan_cfg=FULL).run(raw)
    np.testing.assert_array_equal(road, refine_road(raw))
    assert plan.destination == local_destination(road) == (187, 316)
    # a wide floor with small obstacles: the APF gets there in 36 steps, no rotation
    assert (plan.status, plan.iterations, plan.rotate_deg) == ("reached", 36, 0.0)
    np.testing.assert_allclose(plan.path_px[-1], [187, 316])
    assert tuple(timings) == STEPS == ("morphology", "destination", "apf", "total")
    assert all(v > 0 for v in timings.values())
    parts = timings["morphology"] + timings["destination"] + timings["apf"]
    assert timings["total"] == pytest.approx(parts, rel=1e-6)


def test_all_road_reaches_a_destination_at_the_top():
    plan, road, _ = BackHalf(plan_cfg=FULL).run(np.ones((480, 640), np.uint8))
    assert road.all()
    assert plan.destination == (0, 319) and plan.status == "reached" and plan.rotate_deg == 0
    np.testing.assert_allclose(plan.path_px[0], [479, 320])
    np.testing.assert_allclose(plan.path_px[-1], [0, 319])


def test_all_obstacle_is_blocked_with_a_15_degree_rotation_not_an_exception():
    plan, road, _ = BackHalf().run(np.zeros((480, 640), np.uint8))
    assert not road.any()
    assert plan.status == "blocked" and plan.destination is None
    assert abs(plan.rotate_deg) == 15.0 and plan.path_px.shape == (0, 2)


def test_no_destination_rotates_towards_the_side_with_more_road():
    raw = np.zeros((480, 640), np.uint8)
    raw[:, 620:] = 1  # a 20-px strip on the right: narrower than T = 26.7
    plan, _, _ = BackHalf().run(raw)
    assert plan.status == "blocked" and plan.destination is None and plan.rotate_deg == -15.0
    plan, _, _ = BackHalf().run(raw[:, ::-1].copy())
    assert plan.rotate_deg == 15.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_blocked_samples_have_no_destination_and_rotate(seed):
    plan, _, _ = BackHalf().run(road_mask("blocked", seed=seed))
    assert plan.status == "blocked" and plan.destination is None
    assert abs(plan.rotate_deg) == 15.0


def test_destination_rule_comes_from_the_config():
    raw = np.zeros((480, 640), np.uint8)
    raw[300:, 280:360] = 1
    raw[50:, 20:120] = 1  # wide road beyond a wall (see test_destination)
    reachable, _, _ = BackHalf(plan_cfg=PlanningConfig(destination="reachable",
                                                       plan_width_px=None)).run(raw)
    paper, _, _ = BackHalf(plan_cfg=PlanningConfig(destination="paper",
                                                   plan_width_px=None)).run(raw)
    assert reachable.destination == (302, 319)  # the closing/erosion moved the edge by 2 px
    assert paper.destination[0] < 100 and paper.destination[1] < 120
    with pytest.raises(InputError, match="destination"):
        BackHalf(plan_cfg=PlanningConfig(destination="nearest"))


def test_ground_model_gives_a_metric_path_of_the_same_length():
    ground = GroundModel(CameraIntrinsics.default(), 1.2, 15.0)
    plan, _, _ = BackHalf().run(np.ones((480, 640), np.uint8), ground)
    assert plan.path_m is not None and plan.path_m.shape == plan.path_px.shape
    x0, y0 = plan.path_m[0]
    assert x0 > 0 and abs(y0) < 0.01  # the robot's pixel is on the ground ahead, centred


@pytest.mark.parametrize("bad, problem", [
    (np.ones((4, 4, 3), np.uint8), "2-D"),
    (np.ones((0, 5), np.uint8), "empty"),
    (np.ones((4, 4), np.float32), "float32"),
    (np.ones((4, 4), np.uint16), "uint16"),
    ([[1, 1]], "numpy array"),
])
def test_bad_masks_are_input_errors(bad, problem):
    with pytest.raises(InputError, match=problem):
        validate_road(bad)
    with pytest.raises(InputError, match=problem):
        BackHalf().run(bad)


# Planning resolution (planning.plan_width_px, 320 by default; planning/backhalf.py).

def test_plan_shape_keeps_the_aspect_and_never_enlarges():
    assert plan_shape((480, 640), 320) == (240, 320)
    assert plan_shape((480, 848), 320) == (181, 320)  # RealSense 848x480: 0.377
    assert plan_shape((240, 320), 320) == (240, 320) == plan_shape((240, 320), 640)
    assert plan_shape((480, 640), None) == (480, 640)
    with pytest.raises(InputError, match="plan_width_px"):
        PlanningConfig(plan_width_px=8)


def test_a_640_mask_plans_as_its_320_half_and_comes_back_in_its_own_pixels():
    half = road_mask("corridor", 320, 240, seed=4)
    full = half.repeat(2, axis=0).repeat(2, axis=1)  # every 2x2 block one value
    ground = GroundModel(CameraIntrinsics.default(), 1.2, 15.0)
    # The step is a length in the input's pixels: 8 px at 640 wide are 4 px at 320.
    small, small_road, _ = BackHalf(plan_cfg=dataclasses.replace(FULL, step_px=4.0)).run(
        half, GroundModel(CameraIntrinsics.default(320, 240), 1.2, 15.0))
    plan, road, timings = BackHalf().run(full, ground)
    assert road.shape == (480, 640)
    np.testing.assert_array_equal(road, small_road.repeat(2, axis=0).repeat(2, axis=1))
    assert (plan.status, plan.iterations) == (small.status, small.iterations) == (
        "oscillating", 42)
    steps = np.hypot(*np.diff(plan.path_px, axis=0).T)
    assert steps.max() == pytest.approx(8.0) and (steps <= 8.0 + 1e-9).all()
    np.testing.assert_allclose(plan.path_px, (small.path_px + 0.5) * 2 - 0.5, atol=1e-9)
    np.testing.assert_allclose(plan.path_m, small.path_m, atol=1e-9)  # the same metres
    assert plan.destination == (2 * small.destination[0], 2 * small.destination[1])
    assert timings["total"] == pytest.approx(
        timings["morphology"] + timings["destination"] + timings["apf"], rel=1e-6)


def test_shrinking_keeps_every_obstacle_pixel():
    # One non-road pixel (and one obstacle pixel) anywhere in a 2x2 block makes the
    # planning pixel non-road, also at a ratio that is not a whole number (848 -> 320).
    for shape, pixel in (((480, 640), (301, 203)), ((480, 848), (300, 500))):
        raw = np.ones(shape, np.uint8)
        raw[pixel] = 0
        obstacles = raw == 0
        small = plan_shape(shape, 320)
        road = ~_any_share(raw == 0, small)
        kept = _any_share(obstacles, small)
        s = small[1] / shape[1]
        at = (int(pixel[0] * small[0] / shape[0]), int(pixel[1] * s))
        assert not road[at] and kept[at]
        assert int((~road).sum()) <= 4 and kept.sum() == (~road).sum()
        plan, refined, _ = BackHalf().run(raw, obstacles=obstacles)
        assert refined.shape == shape


@pytest.mark.parametrize("keep, kept", [(12, True), (16, True), (20, False)])
def test_the_kept_area_counts_the_inputs_pixels_at_any_planning_width(keep, kept):
    # A 4x4 px obstacle (16 camera pixels, 4 at 320 wide): the closing fills it at
    # either width unless keep_obstacles keeps it, which it does up to 16 px at both.
    raw = np.ones((480, 640), np.uint8)
    raw[300:304, 400:404] = 0
    post = PostprocessConfig(mode="keep_obstacles", keep_min_area_px=keep)
    for plan_cfg in (PlanningConfig(), FULL):
        _, road, _ = BackHalf(post, plan_cfg).run(raw, None, raw == 0)
        assert (road[300:304, 400:404] == 0).all() == kept
        assert int((road == 0).sum()) == (64 if kept else 0)  # grown by the erosion


def test_the_refined_road_comes_back_to_the_input_s_size_as_nearest_neighbours():
    import cv2

    rng = np.random.default_rng(3)
    road = (rng.random((240, 320)) > 0.3).astype(np.uint8)
    for shape in ((480, 640), (480, 848), (241, 320)):  # twice each way, or cv2's resize
        np.testing.assert_array_equal(
            _enlarged(road, shape),
            cv2.resize(road, shape[::-1], interpolation=cv2.INTER_NEAREST))
    # Not-road in the planning image: any unset pixel under it, as ~(any non-road).
    raw = (rng.random((480, 640)) > 0.01).astype(np.uint8)
    np.testing.assert_array_equal(~_any_share(raw, (240, 320), cv2.CMP_EQ),
                                  ~_any_share(raw == 0, (240, 320)))
    assert (~_any_share(raw, (240, 320), cv2.CMP_EQ)).sum() == sum(
        raw[r:r + 2, c:c + 2].all() for r in range(0, 480, 2) for c in range(0, 640, 2))
