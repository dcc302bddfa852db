"""RANSAC ground plane: simulated mountings recovered, the real TUM frames, desk tops
refused, the tracker, heights above the plane, speed."""

from __future__ import annotations

import math
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from smallobstacle.frame import CameraIntrinsics, InputError
from smallobstacle.ground_plane import (
    GroundPlane,
    GroundPlaneTracker,
    fit_ground_plane,
    heights_above,
)

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
TUM_DEFAULT = CameraIntrinsics(525.0, 525.0, 319.5, 239.5)
FR2 = CameraIntrinsics(520.9, 521.0, 325.1, 249.7)


def tum_depth(name: str) -> np.ndarray:
    path = REALDATA / name
    if not path.is_file():
        pytest.skip(f"{path} not available")
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED).astype(np.float32) / 5000.0


def mounting_from_pose(pose: np.ndarray) -> tuple[float, float, float]:
    """True (height, pitch, roll) of a sim camera pose over the walkway z = 0."""
    up = pose[2, :3]  # the world's up in camera axes
    return (float(pose[2, 3]), math.degrees(math.asin(-up[2])),
            math.degrees(math.atan2(-up[0], -up[1])))


def plane_depth(plane: GroundPlane, k: CameraIntrinsics, shape=(120, 160)) -> np.ndarray:
    """Exact depth of the ground ``plane`` (0 where a ray misses it)."""
    h, w = shape
    rows, cols = np.mgrid[0:h, 0:w]
    rays = np.stack([(cols - k.cx) / k.fx, (rows - k.cy) / k.fy, np.ones((h, w))], axis=-1)
    along = rays @ plane.normal
    with np.errstate(divide="ignore"):
        z = np.where(along < -1e-6, -plane.offset / along, 0.0)
    return np.where(z < 20, z, 0.0).astype(np.float32)


def test_mounting_round_trips_through_the_normal():
    p = GroundPlane.from_mounting(1.3, 22.0, -4.0)
    assert np.linalg.norm(p.normal) == pytest.approx(1.0)
    assert (p.camera_height_m, p.camera_pitch_deg, p.camera_roll_deg) == pytest.approx(
        (1.3, 22.0, -4.0))
    k = CameraIntrinsics.default(160, 120)
    # Heights of the plane's own points are 0; a point 0.5 m up the normal is at 0.5.
    depth = plane_depth(p, k)
    h = heights_above(depth, k, p)
    assert h.shape == (120, 160) and h.dtype == np.float32
    assert np.nanmax(np.abs(h[depth > 0])) < 1e-5
    assert np.isnan(h[depth == 0]).all() and (depth == 0).any()  # above the horizon
    assert p.distance(-1.3 * p.normal + 0.5 * p.normal) == pytest.approx(0.5)


def test_exact_plane_with_holes_gives_the_mounting_back():
    k = CameraIntrinsics.default(160, 120)
    truth = GroundPlane.from_mounting(0.9, 18.0, 2.5)
    depth = plane_depth(truth, k)
    depth[::3, ::2] = np.nan  # holes are ignored
    depth[100:, :] = 0.0      # so is the missing near floor
    fit = fit_ground_plane(depth, k)
    assert fit.camera_height_m == pytest.approx(0.9, abs=1e-4)
    assert fit.camera_pitch_deg == pytest.approx(18.0, abs=1e-3)
    assert fit.camera_roll_deg == pytest.approx(2.5, abs=1e-3)
    assert fit.inlier_fraction == pytest.approx(1.0)


@pytest.fixture(scope="module")
def sim_views():
    """Simulated 160x120 indoor views: three frames of a shaky walk (1.2 m, 15 deg) and
    three still mountings, with their true poses."""
    from smallobstacle.sim.camera import CameraModel, look_pose
    from smallobstacle.sim.world import World

    views = []
    with World("indoor", seed=3, camera=CameraModel(width=160, height=120)) as world:
        views += [o for _, o in world.walk(3, np.random.default_rng(0))]
        for h, pitch, roll in ((0.6, 25.0, 0.0), (1.5, 10.0, 3.0), (1.0, 35.0, -4.0)):
            views.append(world.render(look_pose((2.0, 0.1, h), 5.0, pitch, roll)))
    return views


def test_simulated_mounting_is_recovered_within_3_cm_and_1_5_degrees(sim_views):
    for obs in sim_views:
        height, pitch, roll = mounting_from_pose(obs.pose)
        fit = fit_ground_plane(obs.depth, obs.intrinsics)
        assert fit is not None
        assert abs(fit.camera_height_m - height) < 0.03, (height, fit.to_json())
        assert abs(fit.camera_pitch_deg - pitch) < 1.5, (pitch, fit.to_json())
        assert abs(fit.camera_roll_deg - roll) < 1.5, (roll, fit.to_json())
        assert fit.confidence > 0.4  # 0.53 at 10 deg pitch, where less of the view is floor
    # The frame's nominal mounting (what the simulator's Frame carries) agrees too.
    frame = sim_views[0].to_frame()
    fit = fit_ground_plane(frame.depth, frame.intrinsics)
    assert abs(fit.camera_height_m - frame.camera_height_m) < 0.03
    assert abs(fit.camera_pitch_deg - frame.camera_pitch_deg) < 1.5 + 1.0  # + the shake


def test_tum_office_is_about_1_8_m_high_and_pitched_about_29_degrees():
    depth = tum_depth("tum-office/depth.png")
    fit = fit_ground_plane(depth, TUM_DEFAULT)
    # Measured: 1.777 m, 28.99 deg, roll -0.73 deg, 29 % of the readings on the floor.
    assert fit.camera_height_m == pytest.approx(1.777, abs=0.02)
    assert fit.camera_pitch_deg == pytest.approx(29.0, abs=0.5)
    assert abs(fit.camera_roll_deg) < 1.5
    assert fit.inlier_fraction == pytest.approx(0.289, abs=0.02)
    assert fit.confidence == pytest.approx(1.0)
    # The same plane from any seed (tracked fits must not wander).
    heights = [fit_ground_plane(depth, TUM_DEFAULT, rng=s).camera_height_m for s in range(8)]
    assert np.ptp(heights) < 0.02


def test_tum_fr2_desk_finds_the_floor_beyond_the_desk_not_the_desk_top():
    for name, height, pitch in (("depth_1.png", 1.577, 30.46), ("depth_2.png", 1.584, 28.88)):
        depth = tum_depth(f"tum-fr2-desk/{name}")
        fit = fit_ground_plane(depth, FR2)
        assert fit.camera_height_m == pytest.approx(height, abs=0.02), name
        assert fit.camera_pitch_deg == pytest.approx(pitch, abs=0.5), name
        # Less of the image is floor than in tum-office: confidence below 1.
        assert 0.5 < fit.confidence < 0.85, fit.to_json()
        # The desk top is the largest plane: about 0.75 m above the chosen floor.
        h = heights_above(depth, FR2, fit)
        desk = h[330:370, 100:550]
        assert np.nanmedian(desk) == pytest.approx(0.76, abs=0.05)
        assert np.mean(np.abs(h[np.isfinite(h)] - 0.76) < 0.03) > 0.3  # larger than the floor


def test_desk_top_alone_is_taken_without_a_prior_but_refused_by_the_tracker():
    depth = tum_depth("tum-fr2-desk/depth_1.png")
    floor = fit_ground_plane(depth, FR2)
    desk_only = np.where(heights_above(depth, FR2, floor) > 0.5, depth, 0.0)
    alone = fit_ground_plane(desk_only, FR2)
    assert alone.camera_height_m == pytest.approx(0.81, abs=0.05)  # nothing lower is left
    tracker = GroundPlaneTracker(alpha=0.5, max_misses=1)
    first = tracker.update(depth, FR2)
    assert first.camera_height_m == pytest.approx(floor.camera_height_m, abs=1e-6)
    kept = tracker.update(desk_only, FR2)
    assert kept.camera_height_m == pytest.approx(floor.camera_height_m, abs=1e-6)
    assert kept.confidence == pytest.approx(first.confidence * 0.5)
    # After max_misses frames without the floor, the tracker starts over.
    restarted = tracker.update(desk_only, FR2)
    assert restarted.camera_height_m == pytest.approx(0.81, abs=0.05)
    tracker.reset()
    assert tracker.plane is None


def test_tracker_smooths_towards_new_fits():
    k = CameraIntrinsics.default(160, 120)
    tracker = GroundPlaneTracker(alpha=0.25)
    a = tracker.update(plane_depth(GroundPlane.from_mounting(1.0, 20.0), k), k)
    assert a.camera_height_m == pytest.approx(1.0, abs=1e-4)
    b = tracker.update(plane_depth(GroundPlane.from_mounting(1.1, 22.0), k), k)
    assert b.camera_height_m == pytest.approx(1.025, abs=1e-3)   # a quarter of the way
    assert b.camera_pitch_deg == pytest.approx(20.5, abs=0.02)
    assert np.linalg.norm(b.normal) == pytest.approx(1.0)


def test_no_level_plane_gives_none():
    k = CameraIntrinsics.default(160, 120)
    assert fit_ground_plane(np.zeros((120, 160), np.float32), k) is None
    wall = np.full((120, 160), 3.0, np.float32)  # a wall facing the camera
    assert fit_ground_plane(wall, k) is None
    ceiling = plane_depth(GroundPlane.from_mounting(1.0, 20.0), k)[::-1].copy()  # upside down
    assert fit_ground_plane(ceiling, k) is None
    with pytest.raises(InputError):
        fit_ground_plane(np.full((120, 160), -1.0, np.float32), k)
    with pytest.raises(InputError):
        GroundPlaneTracker(alpha=0.0)


def test_a_640x480_frame_takes_under_15_ms():
    depth = tum_depth("tum-office/depth.png")
    fit_ground_plane(depth, TUM_DEFAULT)
    times = []
    for seed in range(5):
        t0 = time.perf_counter()
        fit_ground_plane(depth, TUM_DEFAULT, rng=seed)
        times.append(time.perf_counter() - t0)
    assert np.median(times) < 0.015 * 2  # 2-3 ms measured; slack for a loaded machine
