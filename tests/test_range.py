"""The range-only baseline: floor = ground-plane inliers, obstacles stand above it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from smallobstacle import labels
from smallobstacle.cli import main
from smallobstacle.evaluation.evaluator import predicted_obstacles
from smallobstacle.evaluation.metrics import ConfusionMatrix, instance_scores
from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.segmenters import Segmenter
from smallobstacle.segmenters.range import RangeSegmenter

W, H = 160, 120


@pytest.fixture(scope="module")
def box_view():
    """A 160x120 indoor view 2.5 m before a box of >= 20 cm on every side, and the box's
    instance id. The sensor's edge dropout threshold (relative depth step between
    neighbouring pixels, 4 % at 640x480) is scaled by 640 / 160 for the coarser pixels."""
    from smallobstacle.sim.camera import CameraModel
    from smallobstacle.sim.sensor import DepthSensor
    from smallobstacle.sim.world import World

    camera = CameraModel(width=W, height=H)
    with World("indoor", 2, camera=camera, sensor=DepthSensor(edge_rel=0.16)) as world:
        box = next(p for p in world.bodies if p.obstacle and p.shape == "box"
                   and 0 <= p.group < 1000 and min(p.size) >= 0.2)
        x, y = box.position[:2]
        obs = world.render(camera.pose_at(x - 2.5, y, 0.0))
    return obs, box.group


def test_range_segmenter_finds_the_floor_and_a_box_on_it(box_view):
    obs, group = box_view
    seg = RangeSegmenter()
    assert isinstance(seg, Segmenter)
    out = seg.step(obs.to_frame())
    truth = np.where(obs.label == labels.IGNORE, 255, obs.label == labels.ROAD).astype(np.uint8)
    iou_floor = ConfusionMatrix(2).update(out.road, truth).iou()[1]
    assert iou_floor >= 0.8
    box = (obs.instance == group).astype(np.int32)
    assert box.sum() > 100
    assert instance_scores(predicted_obstacles(out.road), box)["detected"].tolist() == [True]
    # The plane it found is the camera's mounting: 1.2 m, pitched 15 deg down.
    assert seg.plane.camera_height_m == pytest.approx(1.2, abs=0.05)
    assert seg.plane.camera_pitch_deg == pytest.approx(15.0, abs=1.0)
    # stage 2: road where road, obstacle inside the ROI, others outside; no scene classes.
    assert set(np.unique(out.stage2)) <= {0, 1, 2}
    np.testing.assert_array_equal(out.stage2 == labels.ROAD, out.road == 1)
    np.testing.assert_array_equal(out.stage2 == labels.OBSTACLE, (out.roi == 1) & (out.road == 0))
    assert (out.scene == labels.IGNORE).all() and seg.scene_classes == ()


def _plane_depth(k: CameraIntrinsics, below_camera_m: float) -> np.ndarray:
    """``(H, W)`` depth (camera z) of a level plane ``below_camera_m`` under a camera pitched
    15 deg down; 0 where a ray misses it."""
    rows, cols = np.mgrid[0:H, 0:W].astype(np.float64)
    x, _ = GroundModel(k, below_camera_m, 15.0).pixel_to_ground(rows, cols)
    phi = np.radians(15.0)
    return np.where(np.isfinite(x), x * np.cos(phi) + below_camera_m * np.sin(phi), 0.0)


def _floor_frame(hole: tuple[slice, slice] | None = None, bump_m: float = 0.0) -> Frame:
    """A flat floor seen by a camera 1.2 m up, pitched 15 deg, 160x120, exact depth to 6 m;
    optionally a slab raised ``bump_m`` over rows 90-99, columns 70-89, and an unread
    ``hole``."""
    k = CameraIntrinsics.default(W, H)
    depth = _plane_depth(k, 1.2)
    depth[depth > 6.0] = 0.0
    if bump_m:
        depth[90:100, 70:90] = _plane_depth(k, 1.2 - bump_m)[90:100, 70:90]
    if hole is not None:
        depth[hole] = 0.0
    return Frame(rgb=np.zeros((H, W, 3), np.uint8), depth=depth.astype(np.float32),
                 intrinsics=k, camera_height_m=1.2, camera_pitch_deg=15.0)


def test_unread_pixels_are_filled_from_road_neighbours_only_when_small():
    small = _floor_frame(hole=(slice(100, 102), slice(50, 52)))
    large = _floor_frame(hole=(slice(80, 110), slice(40, 100)))
    seg = RangeSegmenter()
    assert seg.step(small).road[100:102, 50:52].all()        # speckle dropout: road
    seg.reset()
    road = seg.step(large).road
    assert not road[85:105, 45:95].any()                      # a large unread area: not road
    assert road[115, 5] == 1 and road[115, 150] == 1
    assert RangeSegmenter(fill_window=0).step(small).road[100:102, 50:52].sum() == 0


def test_a_raised_slab_above_the_threshold_is_an_obstacle_below_it_road():
    high = RangeSegmenter().step(_floor_frame(bump_m=0.10))
    assert predicted_obstacles(high.road)[90:100, 70:90].mean() > 0.9
    low = RangeSegmenter().step(_floor_frame(bump_m=0.02))
    assert low.road[90:100, 70:90].all()


def test_no_depth_at_all_gives_no_road_and_bad_arguments_are_refused():
    frame = _floor_frame(hole=(slice(None), slice(None)))
    out = RangeSegmenter().step(frame)
    assert out.road.sum() == 0 and (out.stage2 == labels.OTHERS).all()
    for kwargs in ({"height_threshold_m": 0}, {"range_ref_m": -1.0}, {"fill_window": -1}):
        with pytest.raises(InputError):
            RangeSegmenter(**kwargs)


def test_eval_runs_the_range_baseline_and_reports_no_miou1(tmp_path, capsys):
    from test_eval import write_dataset

    data = write_dataset(tmp_path)
    assert main(["eval", "--data", data, "--segmenter", "range", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["segmenter"] == "range" and result["miou1"] is None
    assert result["frames"] == 4 and result["miou2"] is not None
