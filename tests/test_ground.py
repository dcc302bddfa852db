import math

import numpy as np
import pytest

from smallobstacle.frame import CameraIntrinsics, InputError
from smallobstacle.geometry.ground import GroundModel

K = CameraIntrinsics(525.0, 525.0, 319.5, 239.5)
META = {"format": "smallobstacle-v1", "width": 640, "height": 480,
        "intrinsics": {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5},
        "camera_height_m": 1.2, "camera_pitch_deg": 15.0}


def test_level_camera_gives_x_equal_h_fy_over_row_offset():
    ground = GroundModel(K, 1.2, 0.0)
    # v = (344.5 - 239.5) / 525 = 0.2: x = h / v = 6 m; u = 0.2 to the right: y = -x u.
    x, y = ground.pixel_to_ground(np.array([344.5, 344.5]), np.array([319.5, 424.5]))
    np.testing.assert_allclose(x, [6.0, 6.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(y, [0.0, -1.2], rtol=0, atol=1e-12)


def test_camera_pitched_45_degrees_sees_its_optical_axis_meet_the_ground_h_ahead():
    ground = GroundModel(K, 1.2, 45.0)
    # The optical axis, 45 deg down from 1.2 m, meets the ground 1.2 m ahead, after
    # 1.2 * sqrt(2) m along the axis; 105 px right (u = 0.2) is 0.2 * 1.2 * sqrt(2) m right.
    x, y = ground.pixel_to_ground(239.5, 319.5 + 105.0)
    assert x == pytest.approx(1.2, abs=1e-12)
    assert y == pytest.approx(-0.2 * 1.2 * math.sqrt(2), abs=1e-12)
    r, c = ground.ground_to_pixel(1.2, -0.2 * 1.2 * math.sqrt(2))
    assert (r, c) == (pytest.approx(239.5, abs=1e-9), pytest.approx(424.5, abs=1e-9))


@pytest.mark.parametrize("pitch", [90.0, -90.0, float("nan")])
def test_pitch_must_lie_strictly_between_minus_90_and_90_like_frame_and_camera(pitch):
    with pytest.raises(InputError, match=r"\(-90, 90\)"):
        GroundModel(K, 1.2, pitch)
    assert GroundModel(K, 1.2, 89.9).horizon_row < -200_000  # far above the image


def test_bottom_centre_pixel_is_ahead_on_the_centre_line():
    ground = GroundModel.from_meta(META)
    x, y = ground.pixel_to_ground(479, 320)
    # pitch 15: x = h (cos - v sin) / (v cos + sin) with v = 239.5 / 525.
    v = 239.5 / 525
    phi = math.radians(15)
    expected = 1.2 * (math.cos(phi) - v * math.sin(phi)) / (v * math.cos(phi) + math.sin(phi))
    assert x == pytest.approx(expected, rel=1e-12)
    assert 1.4 < x < 1.5
    assert abs(y) < 2e-3  # half a pixel right of the principal point


def test_round_trip_below_the_horizon():
    ground = GroundModel.from_meta(META)
    rows, cols = np.meshgrid(np.linspace(110, 479, 40), np.linspace(0, 639, 50), indexing="ij")
    x, y = ground.pixel_to_ground(rows, cols)
    assert np.isfinite(x).all() and (x > 0).all()
    r, c = ground.ground_to_pixel(x, y)
    np.testing.assert_allclose(r, rows, atol=1e-8)
    np.testing.assert_allclose(c, cols, atol=1e-8)


def test_pixels_on_and_above_the_horizon_are_nan():
    ground = GroundModel.from_meta(META)
    assert ground.horizon_row == pytest.approx(239.5 - 525 * math.tan(math.radians(15)))
    x, y = ground.pixel_to_ground(np.array([0.0, ground.horizon_row, 120.0]), 320.0)
    assert np.isnan(x[:2]).all() and np.isnan(y[:2]).all()
    assert np.isfinite(x[2])
    assert np.isnan(ground.metres_per_pixel(np.array([50.0]))).all()
    # A point behind the camera has no pixel.
    r, c = ground.ground_to_pixel(-10.0, 0.0)
    assert np.isnan(r) and np.isnan(c)


def test_metres_per_pixel_and_per_row_match_finite_differences():
    ground = GroundModel.from_meta(META)
    rows = np.array([150.0, 250.0, 479.0])
    _, y0 = ground.pixel_to_ground(rows, 100.0)
    _, y1 = ground.pixel_to_ground(rows, 101.0)
    np.testing.assert_allclose(ground.metres_per_pixel(rows), y0 - y1, rtol=1e-12)
    x0, _ = ground.pixel_to_ground(rows - 1e-4, 320.0)
    x1, _ = ground.pixel_to_ground(rows + 1e-4, 320.0)
    np.testing.assert_allclose(ground.metres_per_row(rows), (x0 - x1) / 2e-4, rtol=1e-6)


def test_from_meta_reads_the_dataset_keys_and_names_what_is_missing():
    ground = GroundModel.from_meta(META)
    assert ground == GroundModel(K, 1.2, 15.0)
    with pytest.raises(InputError, match="camera_height_m"):
        GroundModel.from_meta({k: v for k, v in META.items() if k != "camera_height_m"})
    with pytest.raises(InputError, match="intrinsics"):
        GroundModel.from_meta({**META, "intrinsics": None})
    with pytest.raises(InputError, match="fy"):
        GroundModel.from_meta({**META, "intrinsics": {"fx": 1, "cx": 0, "cy": 0}})
    with pytest.raises(InputError, match="pitch"):
        GroundModel.from_meta({**META, "camera_pitch_deg": 120})
    with pytest.raises(InputError, match="numbers"):
        GroundModel.from_meta({**META, "camera_height_m": "high"})
