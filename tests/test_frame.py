import numpy as np
import pytest

from smallobstacle.frame import (
    CameraIntrinsics,
    Frame,
    InputError,
    depth_from_mm,
    depth_to_mm,
)

K = CameraIntrinsics(525.0, 525.0, 319.5, 239.5)


def _frame(**kw):
    args = dict(rgb=np.zeros((4, 6, 3), np.uint8), depth=np.ones((4, 6), np.float32),
                intrinsics=K)
    args.update(kw)
    return Frame(**args)


def test_frame_accepts_nan_and_zero_as_no_reading():
    depth = np.array([[0.0, np.nan, 1.5]], np.float32)
    f = _frame(rgb=np.zeros((1, 3, 3), np.uint8), depth=depth)
    assert f.valid_depth.tolist() == [[False, False, True]]
    assert (f.height, f.width) == (1, 3)


@pytest.mark.parametrize("depth, message", [
    (np.full((4, 6), -1.0, np.float32), "negative"),
    (np.full((4, 6), np.inf, np.float32), "infinite"),
    (np.ones((4, 6), np.uint16), "float metres"),
    (np.ones((4, 5), np.float32), "differ in size"),
    (np.ones((4, 6, 2), np.float32), "shape"),
])
def test_frame_rejects_bad_depth(depth, message):
    with pytest.raises(InputError, match=message):
        _frame(depth=depth)


@pytest.mark.parametrize("rgb, message", [
    (np.zeros((4, 6), np.uint8), "shape"),
    (np.zeros((4, 6, 4), np.uint8), "shape"),
    (np.zeros((4, 6, 3), np.float32), "uint8"),
    (np.zeros((0, 6, 3), np.uint8), "empty"),
])
def test_frame_rejects_bad_rgb(rgb, message):
    with pytest.raises(InputError, match=message):
        _frame(rgb=rgb, depth=np.ones(rgb.shape[:2], np.float32))


def test_frame_rejects_bad_pose_and_mounting():
    with pytest.raises(InputError, match="pose"):
        _frame(pose=np.eye(3))
    with pytest.raises(InputError, match="camera_height_m"):
        _frame(camera_height_m=0.0)
    with pytest.raises(InputError, match="camera_pitch_deg"):
        _frame(camera_pitch_deg=95.0)


def test_depth_mm_round_trip_and_no_reading():
    depth = np.array([[0.0, np.nan, 1.2344, 70.0]], np.float32)
    mm = depth_to_mm(depth)
    assert mm.dtype == np.uint16
    assert mm.tolist() == [[0, 0, 1234, 65535]]
    assert depth_from_mm(np.array([[0, 1200]], np.uint16)).tolist() == [[0.0, pytest.approx(1.2)]]


def test_intrinsics_validation_and_scaling():
    with pytest.raises(InputError, match="positive"):
        CameraIntrinsics(0.0, 525.0, 319.5, 239.5)
    with pytest.raises(InputError, match="missing key 'cy'"):
        CameraIntrinsics.from_dict({"fx": 1, "fy": 1, "cx": 1})
    half = K.scaled(0.5, 0.5)
    assert (half.fx, half.cx, half.cy) == (262.5, 159.5, 119.5)
    assert CameraIntrinsics.default(320, 240) == half
