"""The simulated world: determinism, geometry of the ground truth, GT flow, sensor model."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest

from smallobstacle import labels
from smallobstacle.frame import Frame, InputError
from smallobstacle.sim.camera import (
    CameraModel,
    back_project,
    exposure_poses,
    interpolate_pose,
    look_pose,
    project,
)
from smallobstacle.sim.flow import flow_from_depth
from smallobstacle.sim.scenes import build_scene
from smallobstacle.sim.sensor import DepthSensor
from smallobstacle.sim.world import World, road_roi, stage2_label

W, H = 160, 120


def small_camera() -> CameraModel:
    return CameraModel(width=W, height=H)


@pytest.fixture(scope="module", params=["indoor", "outdoor"])
def walk(request):
    """(world, [observations]) of a 3-frame walk at 160x120 in each scenario."""
    world = World(request.param, seed=3, camera=small_camera())
    obs = [o for _, o in world.walk(3, np.random.default_rng(0))]
    yield world, obs
    world.close()


def test_same_seed_gives_identical_bytes_and_another_seed_differs():
    pose = small_camera().pose_at(1.0, 0.1, 3.0)
    outs = []
    for seed in (5, 5, 6):
        with World("indoor", seed, camera=small_camera()) as world:
            outs.append(world.render(pose))
    a, b, c = outs
    for name in ("rgb", "depth", "depth_true", "scene", "label", "instance"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    assert a.rgb.tobytes() != c.rgb.tobytes()
    assert a.rgb.shape == (H, W, 3) and a.rgb.dtype == np.uint8
    assert a.depth.dtype == np.float32 and a.label.dtype == np.uint8
    assert a.instance.dtype == np.uint16 and a.scene.dtype == np.uint8


def test_floor_pixels_back_project_onto_the_ground_plane(walk):
    world, obs = walk
    o = obs[1]
    pts = back_project(o.depth_true, o.pose, o.intrinsics)
    floor = (o.label == labels.ROAD) & (o.depth_true > 0)
    assert floor.mean() > 0.2  # the camera looks down at the walkway
    # Flat walkable surfaces are at z = 0 (plus <= 2 mm distractors); the outdoor road
    # lies one curb lower and is left out by the height window.
    z = pts[floor][:, 2]
    on_walkway = z > -0.05
    assert on_walkway.mean() > 0.7
    assert np.abs(z[on_walkway]).max() < 0.01


def test_every_obstacle_pixel_is_above_the_ground_plane(walk):
    world, obs = walk
    n_obstacle = 0
    for o in obs:
        obst = o.label == labels.OBSTACLE
        n_obstacle += obst.sum()
        z = back_project(o.depth_true, o.pose, o.intrinsics)[obst][:, 2]
        if len(z):
            assert z.min() > -0.005, z.min()
            assert np.median(z) > 0.02
    assert n_obstacle > 0


def test_obstacle_pixels_lie_inside_the_road_contour(walk):
    world, obs = walk
    for o in obs:
        roi = road_roi(o.road).astype(bool)
        assert roi[o.label == labels.OBSTACLE].all()
        assert not roi[o.label == labels.OTHERS].any()
        assert (o.instance[o.label != labels.OBSTACLE] == 0).all()
        assert (o.instance[o.label == labels.OBSTACLE] > 0).all()
        # Road pixels are exactly the walkable stage-1 class pixels.
        road_ids = labels.road_class_ids(labels.SCENE_CLASSES[world.scenario],
                                         labels.ROAD_SCENE_CLASSES[world.scenario])
        assert np.array_equal(np.isin(o.scene, road_ids), o.label == labels.ROAD)


def test_stage2_label_follows_the_road_contour():
    road = np.ones((10, 12), np.uint8)
    road[:3] = 0          # a wall across the top: touches the border -> others
    road[5:7, 4:6] = 0    # a hole in the road -> obstacle
    road[8:, 9:11] = 0    # an object cut by the bottom border -> still obstacle
    lab = stage2_label(road)
    assert (lab[:3] == labels.OTHERS).all()
    assert (lab[5:7, 4:6] == labels.OBSTACLE).all()
    assert (lab[8:, 9:11] == labels.OBSTACLE).all()
    assert (lab[road == 1] == labels.ROAD).all()
    assert (lab == labels.OBSTACLE).sum() == 4 + 4


def test_gt_flow_warps_the_previous_frame_onto_the_current(walk):
    world, obs = walk
    prev, cur = obs[1], obs[2]
    flow, valid = cur.flow, cur.flow_valid
    assert flow.shape == (H, W, 2) and flow.dtype == np.float32
    assert valid.mean() > 0.5
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    warped = cv2.remap(prev.rgb, u + flow[..., 0], v + flow[..., 1], cv2.INTER_LINEAR)
    err_warp = np.abs(warped.astype(float) - cur.rgb)[valid].mean()
    err_none = np.abs(prev.rgb.astype(float) - cur.rgb)[valid].mean()
    assert err_warp < 6.0, err_warp
    assert err_warp < 0.5 * err_none, (err_warp, err_none)


def test_flow_is_exact_for_a_pure_translation_of_a_fronto_parallel_plane():
    cam = small_camera()
    k = cam.intrinsics
    depth = np.full((H, W), 2.0, np.float32)
    pose_cur = look_pose((0, 0, 1), pitch_deg=0.0)
    pose_prev = pose_cur.copy()
    pose_prev[:3, 3] += pose_cur[:3, 0] * 0.1  # previous camera 10 cm to the right
    flow, valid = flow_from_depth(depth, pose_cur, pose_prev, k, depth)
    # A point seen by a camera moved right appears further left: dx = -fx * 0.1 / 2.
    assert np.allclose(flow[valid][:, 0], -k.fx * 0.05, atol=1e-4)
    assert np.allclose(flow[valid][:, 1], 0.0, atol=1e-4)
    # The columns that leave the previous view are invalid.
    assert not valid[:, :6].any() and valid[:, 7:].all()


def test_projection_matrix_matches_the_pinhole_model():
    cam = small_camera()
    pose = cam.pose_at(0.0)
    with World("indoor", 1, camera=cam) as world:
        o = world.render(pose)
    v, u = 90, 100
    p = back_project(o.depth_true, pose, o.intrinsics)[v, u]
    uv, z = project(p[None], pose, o.intrinsics)
    assert np.allclose(uv[0], (u, v), atol=1e-3) and z[0] == pytest.approx(o.depth_true[v, u])


@pytest.mark.parametrize("sensor", [DepthSensor.structured_light(random_dropout=0.0),
                                    DepthSensor.stereo(525.0, random_dropout=0.0)])
@pytest.mark.parametrize("z", [2.0, 4.0])
def test_sensor_noise_on_a_flat_wall_matches_the_model(sensor, z):
    wall = np.full((240, 320), z, np.float32)
    depth = sensor.apply(wall, None, np.random.default_rng(0))
    assert (depth > 0).mean() > 0.99
    sigma = (depth[depth > 0] - z).std()
    assert sigma == pytest.approx(float(sensor.sigma(z)), rel=0.2)


@pytest.mark.parametrize("scenario, wall_class, sensor", [
    ("indoor", "wall", DepthSensor.structured_light(random_dropout=0.0)),
    ("outdoor", "construction", DepthSensor.stereo(262.5, random_dropout=0.0)),  # fx at 320
])
def test_rendered_flat_wall_at_2_and_4_m_has_the_models_noise(scenario, wall_class, sensor):
    """A grey wall filling the view, rendered by pybullet and read by the sensor model: the
    readings scatter about the plane with the model's sigma(z), and the renderer adds no
    bias or ripple of its own."""
    from smallobstacle.sim.camera import look_pose
    from smallobstacle.sim.scenes import Part, Scene

    camera = CameraModel(width=320, height=240)
    assert camera.intrinsics.fx == 262.5
    for z in (2.0, 4.0):
        wall = Part("box", (0.2, 40.0, 20.0), (z + 0.1, 0.0, 1.2), wall_class,
                    rgba=(0.7, 0.7, 0.7, 1.0))  # its face at x = z, the camera at x = 0
        scene = Scene(scenario, "test", [wall], {}, length_m=10.0, walk_half_width_m=1.0)
        with World(scenario, seed=0, camera=camera, sensor=sensor, scene=scene) as world:
            o = world.render(look_pose((0.0, 0.0, 1.2), pitch_deg=0.0),
                             noise_rng=np.random.default_rng(0))
        assert np.abs(o.depth_true - z).max() < 1e-3  # the renderer's wall is flat, at z
        valid = o.depth > 0
        assert valid.mean() > 0.99
        error = o.depth[valid] - z
        # 76,800 readings: sigma is measured to well under 1 % (6.05 mm against the model's
        # 6.06 mm at 2 m indoors, 51.5 against 50.8 mm at 4 m outdoors)
        assert abs(error.mean()) < 0.05 * float(sensor.sigma(z))  # no bias
        assert error.std() == pytest.approx(float(sensor.sigma(z)), rel=0.05), z
    other = "outdoor" if scenario == "indoor" else "indoor"
    with pytest.raises(InputError, match=rf"^scene: built for '{scenario}', not '{other}'$"):
        World(other, seed=0, camera=camera, scene=scene)


def test_structured_light_numbers_and_missing_readings():
    s = DepthSensor.structured_light()
    assert float(s.sigma(2.0)) == pytest.approx(0.0012 + 0.0019 * 1.6 ** 2)
    depth_true = np.full((60, 80), 3.0, np.float32)
    depth_true[:, 40:] = 1.5   # a step: readings vanish along it
    depth_true[:10] = 9.0      # beyond 8 m
    depth_true[50:] = 0.4      # below 0.6 m
    rgb = np.full((60, 80, 3), 128, np.uint8)
    rgb[20:30, :20] = 5        # a dark surface
    d = s.apply(depth_true, rgb, np.random.default_rng(1))
    assert (d[:10] == 0).all() and (d[50:] == 0).all()
    assert (d[12:48, 39:41] == 0).all()
    assert 0.3 < (d[20:30, 2:18] == 0).mean() < 0.7
    mm = d[d > 0] * 1000
    assert np.allclose(mm, np.rint(mm), atol=1e-3)


def test_blur_of_a_still_camera_is_the_sharp_frame_and_motion_blurs():
    cam = small_camera()
    pose = cam.pose_at(1.0)
    with World("outdoor", 2, camera=cam) as world:
        sharp = world.render(pose)
        still = world.render_blurred(pose, pose, n_sub=3)
        moved = look_pose((1.0, 0, 1.2), 3.0, 15.0)
        blurred = world.render_blurred(pose, moved, n_sub=4)
        mid = world.render(look_pose((1.0, 0, 1.2), 1.5, 15.0))
    assert np.array_equal(still.rgb, sharp.rgb)
    assert np.array_equal(still.label, sharp.label)
    assert np.array_equal(blurred.label, mid.label)
    # Blur smooths: less energy in the horizontal gradient than the sharp mid frame.
    gx = lambda img: np.abs(np.diff(img.astype(float), axis=1)).mean()  # noqa: E731
    assert gx(blurred.rgb) < 0.9 * gx(mid.rgb)


def test_test_split_uses_meshes_and_floor_families_train_never_uses():
    from smallobstacle.sim import textures

    for scenario in ("indoor", "outdoor"):
        assert not set(textures.families(scenario, "train")) & set(
            textures.families(scenario, "test"))
        for split, (lo, hi) in (("train", (0, 800)), ("test", (800, 1000))):
            ids = [int(os.path.basename(p.mesh_file)[:3])
                   for seed in range(6)
                   for p in build_scene(scenario, np.random.default_rng(seed), split).parts
                   if p.mesh_file]
            assert ids and all(lo <= i < hi for i in ids)


def test_obstacle_sizes_stay_in_the_papers_range():
    for seed in range(5):
        scene = build_scene("indoor", np.random.default_rng(seed))
        for p in scene.parts:
            if p.obstacle and p.scene_class == "objects" and p.shape == "box":
                assert all(0.05 - 1e-9 <= s <= 0.5 + 1e-9 for s in p.size)
            if p.shape == "flat":
                assert p.walkable and 0 < p.position[2] <= 0.002


def test_observation_converts_to_a_frame(walk):
    world, obs = walk
    frame = obs[0].to_frame()
    assert isinstance(frame, Frame) and frame.camera_height_m == pytest.approx(1.2)
    assert frame.camera_pitch_deg == pytest.approx(15.0) and obs[0].flow is None


def test_bad_input_is_a_clear_error():
    with pytest.raises(InputError, match="unknown scenario"):
        World("moon", 0)
    with pytest.raises(InputError, match="unknown split"):
        World("indoor", 0, split="val")
    with pytest.raises(InputError, match="image size"):
        CameraModel(width=0, height=480)
    with World("indoor", 0, camera=small_camera()) as world:
        with pytest.raises(InputError, match="pose"):
            world.render(np.eye(3))
        with pytest.raises(InputError, match="longer than the scene"):
            world.trajectory(10_000, np.random.default_rng(0))


def test_wood_texture_builds_for_every_plank_count():
    # 256 px do not divide into 6 planks: the last plank takes the remainder.
    from smallobstacle.sim.textures import SIZE, texture

    for seed in range(40):
        img = texture("wood", np.random.default_rng(seed))
        assert img.shape == (SIZE, SIZE, 3) and img.dtype == np.uint8


def test_exposure_poses_span_the_exposure_centred_on_the_frame():
    prev, pose, nxt = (look_pose((x, 0.0, 1.2), yaw_deg=yaw) for x, yaw in
                       ((0.0, 0.0), (1.0, 10.0), (2.0, 30.0)))
    start, end = exposure_poses(prev, pose, nxt, 0.5)
    np.testing.assert_allclose(start[:3, 3], [0.75, 0, 1.2], atol=1e-12)
    np.testing.assert_allclose(end[:3, 3], [1.25, 0, 1.2], atol=1e-12)
    np.testing.assert_allclose(start[:3, :3], look_pose((0, 0, 1.2), yaw_deg=7.5)[:3, :3],
                               atol=1e-9)  # a quarter of the way back to the previous yaw
    np.testing.assert_allclose(end[:3, :3], look_pose((0, 0, 1.2), yaw_deg=15.0)[:3, :3],
                               atol=1e-9)
    mid = interpolate_pose(start, end, 0.5)  # what render_blurred renders depth at
    np.testing.assert_allclose(mid[:3, 3], pose[:3, 3], atol=1e-12)
    zero = exposure_poses(prev, pose, nxt, 0.0)
    np.testing.assert_allclose(zero[0], pose, atol=1e-12)
    np.testing.assert_allclose(zero[1], pose, atol=1e-12)
