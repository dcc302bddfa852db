"""eval's Hausdorff: how many frames entered, and a missing path counted as a failure."""

from types import SimpleNamespace

import numpy as np
import pytest

from smallobstacle.evaluation.evaluator import Evaluator, true_path_m
from smallobstacle.frame import CameraIntrinsics, Frame
from smallobstacle.geometry.ground import GroundModel

H, W = 480, 640


def _frame(with_route: bool = True) -> Frame:
    f = Frame(np.zeros((H, W, 3), np.uint8), np.ones((H, W), np.float32),
              CameraIntrinsics.default(W, H), camera_height_m=1.2, camera_pitch_deg=15.0)
    f.extras["label"] = np.zeros((H, W), np.uint8)  # all road: no obstacle to score
    if with_route:
        rows = np.linspace(479, 200, 30)
        f.extras["path_mean"] = np.stack([rows, np.full_like(rows, 320.0)], axis=1)
    return f


def _result(path_m: np.ndarray | None):
    road = np.ones((H, W), np.uint8)
    seg = SimpleNamespace(road=road, stage2=np.zeros((H, W), np.uint8),
                          scene=np.zeros((H, W), np.uint8))
    return SimpleNamespace(seg=seg, refined_road=road, plan=SimpleNamespace(path_m=path_m),
                           timings_ms={"total": 10.0})


def _true_route() -> np.ndarray:
    ground = GroundModel(CameraIntrinsics.default(W, H), 1.2, 15.0)
    rows = np.linspace(479, 200, 30)
    x, y = ground.pixel_to_ground(rows, np.full_like(rows, 320.0))
    return np.stack([x, y], axis=1)


def test_frames_that_entered_and_the_share_without_a_path_are_reported():
    route = _true_route()
    e = Evaluator()
    for offset in (0.1, 0.3):  # the plan runs beside the true route, offset metres left
        e.update(_frame(), _result(route + [0.0, offset]))
    e.update(_frame(), _result(None))                 # blocked at the start: no path
    e.update(_frame(with_route=False), _result(None))  # no true route: does not count
    h = e.report()["hausdorff_m"]
    assert h["frames"] == 2
    assert h["no_path"] == pytest.approx(1 / 3, abs=1e-4)
    assert h["median"] == pytest.approx(0.2, abs=0.011)
    assert h["mean"] == pytest.approx(0.2, abs=0.011)
    # the missing path counts as an infinite distance: the median of (0.1, 0.3, inf)
    assert h["median_failed_inf"] == pytest.approx(0.3, abs=0.011)


def test_a_segmenter_that_fails_on_half_the_frames_has_no_failure_median():
    route = _true_route()
    e = Evaluator()
    e.update(_frame(), _result(route))
    e.update(_frame(), _result(None))
    h = e.report()["hausdorff_m"]
    assert h["frames"] == 1 and h["no_path"] == 0.5 and h["median_failed_inf"] is None
    assert h["median"] == pytest.approx(0.0, abs=1e-9)


def test_no_frame_planned_still_reports_the_share():
    e = Evaluator()
    e.update(_frame(), _result(None))
    h = e.report()["hausdorff_m"]
    assert h == {"median": None, "mean": None, "median_failed_inf": None, "frames": 0,
                 "no_path": 1.0}


def test_true_path_is_cut_to_the_range_and_needs_the_mounting():
    f = _frame()
    full = true_path_m(f, range_m=100.0)
    near = true_path_m(f, range_m=2.0)
    assert full.shape == (30, 2) and 2 <= len(near) < 30 and near[:, 0].max() <= 2.0
    f.camera_height_m = None
    assert true_path_m(f) is None
