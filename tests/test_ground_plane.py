"""RANSAC ground plane: simulated mountings recovered, the real TUM frames against
least-squares planes through hand-picked floor and desk pixels, desk tops refused, the
tracker, heights above the plane. (Its speed is measured by ``smallobstacle bench``.)"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from smallobstacle.frame import CameraIntrinsics, InputError
from smallobstacle.geometry.plane import (
    GroundPlane,
    GroundPlaneTracker,
    fit_ground_plane,
    heights_above,
    heights_at,
)

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
TUM_DEFAULT = CameraIntrinsics(525.0, 525.0, 319.5, 239.5)
FR2 = CameraIntrinsics(520.9, 521.0, 325.1, 249.7)


def tum_depth(name: str) -> np.ndarray:
    path = REALDATA / name
    if not path.is_file():
        pytest.skip(f"{path} not available")
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED).astype(np.float32) / 5000.0


# Hand-picked boxes (rows r0:r1, cols c0:c1) of floor in the real frames, chosen by looking
# at the colour and depth images: nothing but floor, with depth readings.
FLOOR_BOXES = {
    "tum-office/depth.png": [
        (290, 460, 240, 295),  # between the purple chair and the desk's left leg
        (455, 472, 240, 600),  # along the bottom edge, in front of both chairs
        (290, 325, 350, 395),  # between the desk's left leg and the yellow chair
        (385, 450, 545, 600),  # right of the yellow chair's base, below the desk's leg
        (440, 472, 12, 50),    # bottom left, beside the purple chair's wheel
    ],
    "tum-fr2-desk/depth_1.png": [
        (110, 200, 480, 590),  # beyond the desk, right of the monitor (3.5-5.2 m)
        (445, 466, 130, 500),  # seen below the desk's front edge (1.8-1.9 m)
    ],
    "tum-fr2-desk/depth_2.png": [
        (120, 220, 470, 595),  # beyond the desk, right of the monitor
        (250, 320, 585, 600),  # right of the desk's right edge
        (445, 466, 120, 400),  # below the desk's front edge
    ],
}
DESK_BOX = (330, 380, 100, 300)  # bare desk top in front of the keyboard (fr2/desk)


def box_points(depth: np.ndarray, k: CameraIntrinsics, boxes) -> np.ndarray:
    """The valid readings of ``depth`` in ``boxes`` back-projected: ``(N, 3)`` camera
    frame metres (x right, y down, z forward)."""
    points = []
    for r0, r1, c0, c1 in boxes:
        rows, cols = np.mgrid[r0:r1, c0:c1]
        z = depth[r0:r1, c0:c1].astype(np.float64)
        ok = z > 0
        points.append(np.stack([(cols[ok] - k.cx) / k.fx * z[ok],
                                (rows[ok] - k.cy) / k.fy * z[ok], z[ok]], axis=1))
    return np.concatenate(points)


def least_squares_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """The total-least-squares plane ``n . X + d = 0`` through ``points`` (SVD of the
    centred points), ``n`` pointing up (towards -y), ``d`` the camera's height above it."""
    centre = points.mean(axis=0)
    normal = np.linalg.svd(points - centre, full_matrices=False)[2][2]
    normal = -normal if normal[1] > 0 else normal
    return normal, float(-normal @ centre)


def reference_floor(name: str, k: CameraIntrinsics) -> tuple[np.ndarray, float]:
    return least_squares_plane(box_points(tum_depth(name), k, FLOOR_BOXES[name]))


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, abs(float(a @ b)))))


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


def on_plane_share(depth: np.ndarray, k: CameraIntrinsics, normal: np.ndarray,
                   height: float, stride: int = 4) -> float:
    """The share of the valid readings (every ``stride``-th row and column) within 3 cm
    of the plane, the tolerance growing with the square of the depth beyond 3 m."""
    rows, cols = np.mgrid[0:depth.shape[0]:stride, 0:depth.shape[1]:stride]
    z = depth[rows, cols].astype(np.float64)
    ok = z > 0
    points = np.stack([(cols[ok] - k.cx) / k.fx * z[ok], (rows[ok] - k.cy) / k.fy * z[ok],
                       z[ok]], axis=1)
    tolerance = 0.03 * np.maximum(1.0, (z[ok] / 3.0) ** 2)
    return float(np.mean(np.abs(points @ normal + height) <= tolerance))


def test_tum_office_floor_is_the_least_squares_plane_of_hand_picked_floor_pixels():
    name = "tum-office/depth.png"
    depth = tum_depth(name)
    normal, height = reference_floor(name, TUM_DEFAULT)
    # The reference: 1.746 m, pitch 27.73 deg, roll -0.5 deg (rms 1.2 cm over 20 000
    # readings at 2.1-3.2 m); dropping any one box moves it by up to 0.4 deg and 1.4 cm.
    assert (height, math.degrees(math.asin(-normal[2]))) == pytest.approx((1.746, 27.73),
                                                                          abs=0.01)
    fit = fit_ground_plane(depth, TUM_DEFAULT)
    # The fit, over floor out to 3.4 m, is 1.3 deg and 3.1 cm off it.
    assert angle_deg(fit.normal, normal) < 2.0
    assert abs(fit.camera_height_m - height) < 0.05
    assert abs(fit.camera_roll_deg) < 1.5
    # Its share of the valid readings: that of the readings the reference plane holds
    # within the same tolerance (3 cm, growing with the square of the depth beyond 3 m).
    assert fit.inlier_fraction == pytest.approx(
        on_plane_share(depth, TUM_DEFAULT, normal, height), abs=0.025)  # 0.289 vs 0.269
    assert fit.confidence == pytest.approx(1.0)
    # The same plane from any seed (tracked fits must not wander).
    heights = [fit_ground_plane(depth, TUM_DEFAULT, rng=s).camera_height_m for s in range(8)]
    assert np.ptp(heights) < 0.02


@pytest.mark.parametrize("name, reference", [
    ("depth_1.png", (1.579, 30.46)),   # 15 500 readings at 1.8-5.2 m, rms 1.3 cm
    ("depth_2.png", (1.586, 28.89)),   # 17 000 readings at 1.9-5.6 m, rms 1.6 cm
])
def test_tum_fr2_desk_finds_the_floor_beyond_the_desk_not_the_desk_top(name, reference):
    name = f"tum-fr2-desk/{name}"
    depth = tum_depth(name)
    normal, height = reference_floor(name, FR2)
    assert (height, math.degrees(math.asin(-normal[2]))) == pytest.approx(reference,
                                                                          abs=0.01)
    fit = fit_ground_plane(depth, FR2)
    # Floor both near and far: the reference is well placed, the fit agrees closely
    # (0.17 and 0.27 deg, 0.2 cm measured).
    assert angle_deg(fit.normal, normal) < 1.0
    assert abs(fit.camera_height_m - height) < 0.02
    assert fit.inlier_fraction == pytest.approx(on_plane_share(depth, FR2, normal, height),
                                                abs=0.025)  # 0.207 and 0.236, both +-0.001
    # Less of the image is floor than in tum-office: confidence below 1.
    assert 0.5 < fit.confidence < 0.85, fit.to_json()
    # The desk top, the largest plane, lies where the reference floor puts it: 0.768 and
    # 0.765 m above it (the bare desk in front of the keyboard).
    desk = box_points(depth, FR2, [DESK_BOX])
    desk_height = float(np.median(desk @ normal + height))
    assert 0.7 < desk_height < 0.8
    h = heights_above(depth, FR2, fit)
    r0, r1, c0, c1 = DESK_BOX
    assert np.nanmedian(h[r0:r1, c0:c1]) == pytest.approx(desk_height, abs=0.01)
    assert np.mean(np.abs(h[np.isfinite(h)] - desk_height) < 0.03) > 0.3  # larger than the floor


def test_desk_top_alone_is_taken_without_a_prior_but_refused_by_the_tracker():
    depth = tum_depth("tum-fr2-desk/depth_1.png")
    floor = fit_ground_plane(depth, FR2)
    desk_only = np.where(heights_above(depth, FR2, floor) > 0.5, depth, 0.0)
    alone = fit_ground_plane(desk_only, FR2)
    # nothing lower is left: the desk top's plane, 0.791 m below the camera by least
    # squares on the bare desk (0.812 m by the fit over the whole desk top)
    _, desk_below_camera = least_squares_plane(box_points(depth, FR2, [DESK_BOX]))
    assert desk_below_camera == pytest.approx(0.791, abs=0.005)
    assert alone.camera_height_m == pytest.approx(desk_below_camera, abs=0.03)
    tracker = GroundPlaneTracker(alpha=0.5, max_misses=1)
    first = tracker.update(depth, FR2)
    assert first.camera_height_m == pytest.approx(floor.camera_height_m, abs=1e-6)
    kept = tracker.update(desk_only, FR2)
    assert kept.camera_height_m == pytest.approx(floor.camera_height_m, abs=1e-6)
    assert kept.confidence == pytest.approx(first.confidence * 0.5)
    # After max_misses frames without the floor, the tracker starts over.
    restarted = tracker.update(desk_only, FR2)
    assert restarted.camera_height_m == pytest.approx(desk_below_camera, abs=0.03)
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


def test_a_reset_tracker_replays_a_stream_as_a_fresh_one_does():
    """The network segmenter is reused over ``simulate``'s episodes and reset before each:
    its tracker's random samples restart with the reset, so an episode's planes (and the
    2 cm rule's road) do not depend on the episodes before it."""
    k = CameraIntrinsics.default(160, 120)
    noise = np.random.default_rng(7)

    def stream(height: float, pitch: float) -> list[np.ndarray]:
        clean = plane_depth(GroundPlane.from_mounting(height, pitch), k)
        return [np.where(clean > 0, clean + noise.normal(0, 0.02, clean.shape), 0.0)
                .astype(np.float32) for _ in range(3)]

    first, second = stream(1.0, 20.0), stream(1.2, 15.0)
    used = GroundPlaneTracker()
    for depth in first:
        used.update(depth, k)
    used.reset()
    fresh = GroundPlaneTracker()
    # the fits' random samples start again: the next draws are a fresh tracker's
    assert used.rng.bit_generator.state == fresh.rng.bit_generator.state
    for depth in second:
        a, b = used.update(depth, k), fresh.update(depth, k)
        np.testing.assert_array_equal(a.normal, b.normal)
        assert a.offset == b.offset
    assert a.camera_height_m == pytest.approx(1.2, abs=0.02)


def test_the_tracker_draws_from_its_own_copy_of_a_generator_passed_in():
    """A caller's Generator is left as it was: the tracker neither advances it nor, on a
    reset, rewinds it (the caller's other draws would repeat); a reset still replays."""
    k = CameraIntrinsics.default(160, 120)
    depth = plane_depth(GroundPlane.from_mounting(1.0, 20.0), k)
    depth = np.where(depth > 0, depth + np.random.default_rng(3).normal(0, 0.02, depth.shape),
                     0.0).astype(np.float32)
    mine = np.random.default_rng(11)
    before = mine.bit_generator.state
    tracker = GroundPlaneTracker(rng=mine)
    first = tracker.update(depth, k)
    assert mine.bit_generator.state == before  # not advanced
    mine.random(5)  # the caller draws on
    after = mine.bit_generator.state
    tracker.reset()
    assert mine.bit_generator.state == after  # not rewound
    again = tracker.update(depth, k)
    np.testing.assert_array_equal(again.normal, first.normal)  # the reset replays
    seeded = GroundPlaneTracker(rng=11).update(depth, k)  # as the same seed does
    np.testing.assert_array_equal(seeded.normal, first.normal)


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


def test_heights_at_some_pixels_are_heights_above_there():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 8.0, (48, 64)).astype(np.float32)
    depth[:4] = 0.0
    depth[4:8] = np.nan
    k, plane = CameraIntrinsics.default(64, 48), GroundPlane.from_mounting(1.2, 15.0)
    rows, cols = rng.integers(0, 48, 200), rng.integers(0, 64, 200)
    np.testing.assert_allclose(heights_at(depth, k, plane, rows, cols),
                               heights_above(depth, k, plane)[rows, cols], rtol=1e-5,
                               atol=1e-5, equal_nan=True)
