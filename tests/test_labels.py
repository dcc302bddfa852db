"""Geometry labels (labelling/geometry.py) on a rendered floor with boxes of known height,
and their scores against true labels (labelling/quality.py)."""

import cv2
import numpy as np
import pytest
from test_hha import HEIGHT_M, PITCH_DEG, H, K, W, render_floor_and_box

from smallobstacle.frame import Frame, InputError
from smallobstacle.geometry.plane import GroundPlane, heights_above
from smallobstacle.labelling.geometry import LabelRule, geometry_labels
from smallobstacle.labelling.quality import LabelQuality, pixel_distance_m
from smallobstacle.labels import IGNORE, OBSTACLE, OTHERS, ROAD
from smallobstacle.sim.sensor import DepthSensor

SIGMA = DepthSensor.structured_light().sigma     # road to 4.51 m, obstacles to 3.25 m
NEAR_BOX = {"forward": (1.6, 1.8), "lateral": (-0.15, 0.15), "up": (0.0, 0.10)}


def _frame(depth: np.ndarray) -> Frame:
    return Frame(np.zeros((H, W, 3), np.uint8), depth, K)


def _inner(mask: np.ndarray, px: int = 3) -> np.ndarray:
    return cv2.erode(mask.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0


def _grown(mask: np.ndarray, px: int) -> np.ndarray:
    return cv2.dilate(mask.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0


def test_the_rule_ranges_follow_the_sensors_noise():
    """Obstacles up to where 3 sigma of one reading reach 5 cm (the fused segmenter's
    rule); road up to where 3 sigma of the 15x15 mean (25 independent readings) reach
    2 cm (0.4 of the obstacle height)."""
    rule = LabelRule()
    assert rule.obstacle_range_m(SIGMA) == pytest.approx(3.25, abs=0.005)
    assert rule.road_range_m(SIGMA) == pytest.approx(4.51, abs=0.005)
    stereo = DepthSensor.stereo(525.0).sigma
    assert rule.obstacle_range_m(stereo) == pytest.approx(3.24, abs=0.005)
    assert rule.road_range_m(stereo) == pytest.approx(4.58, abs=0.005)
    assert LabelRule(independent_readings=1).road_range_m(SIGMA) == pytest.approx(2.09, abs=0.005)
    with pytest.raises(InputError, match="road_tolerance_min_m"):
        LabelRule(road_tolerance_min_m=0.03)
    with pytest.raises(InputError, match="independent_readings"):
        LabelRule(independent_readings=300)


def test_a_floor_with_a_box_road_on_the_floor_obstacle_on_the_box():
    depth, surface, plane = render_floor_and_box(box=NEAR_BOX)
    made = geometry_labels(_frame(depth), plane, SIGMA, road_scene_id=0)
    floor, box = (surface == 0) & (depth > 0), surface > 0
    stage2 = made.stage2
    assert stage2.shape == (H, W) and stage2.dtype == np.uint8
    assert set(np.unique(stage2)) <= {ROAD, OBSTACLE, OTHERS, IGNORE}
    # never wrong: no road on the box, no obstacle on the floor
    assert not (made.road & box).any() and not (made.obstacle & floor).any()
    # road: the floor within the road range, away from the box's borders
    near_floor = _inner(floor & (depth <= 4.4)) & ~_grown(box, 8)
    assert near_floor.sum() > 5000
    assert (stage2[near_floor] == ROAD).mean() > 0.99
    # obstacle: the box's top and its front face from 6 cm up; its lower rows (in the
    # band between road and obstacle) and its borders stay ignore
    true_height = heights_above(depth, K, plane)
    assert (stage2[_inner(box, 4) & (true_height >= 0.06)] == OBSTACLE).mean() > 0.95
    assert (stage2[box & (true_height < 0.04)] == IGNORE).all()
    border = box & ~_inner(box, 1)
    assert not made.obstacle[border].any()
    # beyond the road range the floor is ignore; beyond the reliable range, no obstacle
    assert (depth > made.road_range_m).sum() > 1000
    assert (stage2[(depth > made.road_range_m) & floor] == IGNORE).all()
    assert not made.obstacle[depth > made.obstacle_range_m].any()
    # stage 1: the road scene id on the road, ignore elsewhere (no not-road id given)
    assert (made.scene[made.road] == 0).all() and (made.scene[~made.road] == IGNORE).all()
    # every obstacle pixel is known not road
    assert made.obstacle.any() and (made.not_road[made.obstacle]).all()


def test_a_tall_box_far_away_is_not_road_for_stage_1_and_ignore_for_stage_2():
    """Beyond the reliable range geometry cannot say obstacle (the road's contour ends
    before it), but a reading half a metre above the floor is no floor: stage 1's label
    says not road there, stage 2's stays ignore; the floor is never not road, even noisy."""
    far = {"forward": (6.0, 6.4), "lateral": (-0.5, 0.5), "up": (0.0, 0.5)}
    depth, surface, plane = render_floor_and_box(box=far)
    noisy = DepthSensor.structured_light(random_dropout=0.0, edge_rel=0.0).apply(
        depth, None, np.random.default_rng(1))
    made = geometry_labels(_frame(noisy), plane, SIGMA, road_scene_id=0, not_road_scene_id=6)
    box, floor = surface > 0, (surface == 0) & (noisy > 0)
    assert not made.obstacle[box].any()
    assert (made.stage2[box] == IGNORE).all()
    true_height = heights_above(depth, K, plane)
    tall = _inner(box, 3) & (true_height >= 0.3)
    assert tall.sum() > 100
    assert made.not_road[tall].mean() > 0.9
    assert (made.scene[made.not_road] == 6).all() and (made.scene[made.road] == 0).all()
    assert not made.not_road[floor].any()
    # the box's bottom rows (within the plane's error at 6 m of the floor) are not claimed
    assert not made.not_road[box & (true_height < 0.1)].any()
    with pytest.raises(InputError, match="not_road_scene_id"):
        geometry_labels(_frame(depth), plane, SIGMA, not_road_scene_id=255)


def test_a_box_lower_than_the_threshold_is_never_obstacle_nor_road():
    low = {**NEAR_BOX, "up": (0.0, 0.03)}
    depth, surface, plane = render_floor_and_box(box=low)
    made = geometry_labels(_frame(depth), plane, SIGMA)
    box = surface > 0
    assert box.sum() > 200
    assert not made.obstacle.any()
    assert not made.road[box].any()      # its top 3 cm up, its faces tilted: ignore


def test_missing_depth_is_ignore_and_a_wall_above_the_horizon_is_others():
    depth, surface, plane = render_floor_and_box(box=NEAR_BOX)
    depth[150:170, 40:80] = 0            # a hole in the near floor
    depth[:20] = 6.0                     # a wall far ahead, seen well above the horizon
    made = geometry_labels(_frame(depth), plane, SIGMA)
    assert (made.stage2[150:170, 40:80] == IGNORE).all()
    assert (made.stage2[2:18, 2:-2] == OTHERS).all()
    assert not made.others[surface > 0].any() and not made.others[25:].any()


def test_noisy_readings_label_no_false_obstacle_on_the_floor():
    depth, surface, plane = render_floor_and_box(box=NEAR_BOX)
    noisy = DepthSensor.structured_light(random_dropout=0.0, edge_rel=0.0).apply(
        depth, None, np.random.default_rng(0))
    made = geometry_labels(_frame(noisy), plane, SIGMA)
    floor, box = (surface == 0) & (noisy > 0), surface > 0
    assert not (made.obstacle & floor).any()
    assert not (made.road & box).any()
    assert made.road.sum() > 5000 and made.obstacle.sum() > 300


def test_a_plane_too_high_by_the_box_height_finds_no_road():
    """The labels trust the plane they are given: on a plane 10 cm too high the floor is
    below it (ignore) and nothing is called road or obstacle by a guess."""
    depth, _, _ = render_floor_and_box(box=NEAR_BOX)
    wrong = GroundPlane.from_mounting(HEIGHT_M - 0.10, PITCH_DEG)
    made = geometry_labels(_frame(depth), wrong, SIGMA)
    assert not made.road.any() and not made.obstacle.any()


def test_quality_counts_precision_recall_distance_and_size():
    depth, surface, plane = render_floor_and_box(box=NEAR_BOX)
    frame = _frame(depth)
    truth = np.full((H, W), OTHERS, np.uint8)
    truth[(surface == 0) & (depth > 0)] = ROAD
    truth[surface > 0] = OBSTACLE
    truth[:5] = IGNORE
    made = np.full((H, W), IGNORE, np.uint8)
    made[200:, :] = ROAD                  # the bottom floor rows: right
    made[surface > 0] = OBSTACLE          # the whole box: right
    made[100:102, :10] = OBSTACLE         # floor called obstacle: wrong
    made[:5] = OBSTACLE                   # on truth-ignore pixels: not counted
    quality = LabelQuality()
    quality.update(frame, plane, made, truth)
    report = quality.report()
    wrong = int(((truth[100:102, :10]) == ROAD).sum())
    box = int((surface > 0).sum())
    assert report["frames"] == 1
    assert report["road"]["precision"] == 1.0
    assert report["road"]["recall"] == round((made[truth == ROAD] == ROAD).sum()
                                             / (truth == ROAD).sum(), 4)
    assert report["obstacle"]["precision"] == round(box / (box + wrong), 4)
    assert report["obstacle"]["recall"] == 1.0
    assert report["ignored"] == round((made == IGNORE).mean(), 4)
    # distance: the bottom rows lie 1.5-2 m ahead, the box 1.6-1.8 m
    assert report["by_distance"]["0-2m"]["road"]["precision"] == 1.0
    assert report["by_distance"]["6m+"]["road"]["labelled_px"] == 0
    # size: one true box 30 cm wide, found whole
    by_size = report["by_size"]["20-50cm"]
    assert by_size["instances"] == 1 and by_size["instances_labelled"] == 1
    assert by_size["recall"] == 1.0
    distance = pixel_distance_m(frame, plane)
    assert np.isinf(distance[0]).all()                       # above the horizon, no reading
    bottom = distance[-1, W // 2]
    assert bottom == pytest.approx(HEIGHT_M / np.tan(np.radians(PITCH_DEG) + np.arctan(
        (H - 1 - K.cy) / K.fy)), rel=0.01)
