"""A robot's TF tree as the bag reader and the ROS 2 node meet it (issue 33, items 1, 2, 5
and 10): images stamped in a body frame (``camera_link``), flags that win over a TF
mounting that cannot be right, zero quaternions, a mounting that changes over ``/tf``,
several Odometry topics, and a camera mounted ahead of and beside ``base_link``."""

from __future__ import annotations

import json
import logging
import math

import numpy as np
import pytest
from rosmsgs import STAMP, image_msg, info_msg, typestore, write_bag
from scipy.spatial.transform import Rotation
from test_hha import HEIGHT_M, PITCH_DEG, K, render_floor_and_box

from smallobstacle.cli import main
from smallobstacle.config import load_config, planning_config, postprocess_config
from smallobstacle.geometry.camera import CameraFlags
from smallobstacle.pipeline import Pipeline
from smallobstacle.planning.backhalf import BackHalf
from smallobstacle.ros2.messages import cloud_points, rosbags_factory, tf_message
from smallobstacle.ros2.node import StreamPlanner, memory_driver
from smallobstacle.segmenters.range import RangeSegmenter
from smallobstacle.sources.rosbag import RosBag

TS = typestore(False)
MAKE = rosbags_factory(TS)
W, H = 320, 240
PERIOD_NS = 100_000_000
BOX = {"forward": (1.5, 1.9), "lateral": (-0.9, -0.5), "up": (0.0, 0.25)}  # from the camera
OPTICAL = "camera_color_optical_frame"
LEVER = (0.3, 0.1)  # the camera 0.3 m ahead of base_link and 0.1 m to its left


def body_quaternion(pitch_deg: float, yaw_deg: float = 0.0) -> tuple:
    """A camera body frame (x forward, z up) pitched ``pitch_deg`` down."""
    return tuple(Rotation.from_euler("ZY", [yaw_deg, pitch_deg], degrees=True).as_quat())


def optical_quaternion() -> tuple:
    """REP 103's body → optical rotation (z forward, x right, y down)."""
    return tuple(Rotation.from_euler("ZX", [-90.0, -90.0], degrees=True).as_quat())


def pair(k: int, frame_id: str = "camera_link"):
    """Frame ``k``'s colour and depth messages (a floor and a box, the camera at
    HEIGHT_M pitched PITCH_DEG) stamped ``frame_id``."""
    stamp = STAMP + k * PERIOD_NS
    depth, _, _ = render_floor_and_box(box=BOX)
    colour = image_msg(TS, stamp, np.full((H, W, 3), 128, np.uint8), "rgb8")
    depth_msg = image_msg(TS, stamp, depth.astype(np.float32), "32FC1")
    for msg in (colour, depth_msg):
        msg.header.frame_id = frame_id
    return stamp, colour, depth_msg


def camera_bag(path, static, frames: int = 2, frame_id: str = "camera_link",
               extra=lambda k, stamp: ()):
    """A ROS 2 bag: ``/tf_static`` ``static`` transforms first, then per frame camera info,
    colour and depth (and ``extra(k, stamp)`` messages)."""
    messages = [("/tf_static", "tf2_msgs/msg/TFMessage", STAMP,
                 tf_message(static, STAMP, MAKE))]
    for k in range(frames):
        stamp, colour, depth = pair(k, frame_id)
        messages += [("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", stamp,
                      info_msg(TS, stamp, K, W, H, ros1=False)),
                     *extra(k, stamp),
                     ("/camera/color/image_raw", "sensor_msgs/msg/Image", stamp, colour),
                     ("/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image",
                      stamp, depth)]
    return write_bag(path, messages)


def planner(camera=None, odometry: bool = False) -> StreamPlanner:
    cfg = load_config("compact")
    pipeline = Pipeline(RangeSegmenter(), BackHalf(postprocess_config(cfg), planning_config(cfg)))
    odom, driver = memory_driver(planning_config(cfg)) if odometry else (None, None)
    p = StreamPlanner(pipeline, MAKE, camera, overlay=False, odometry=odom, driver=driver)
    p.camera_info(info_msg(TS, STAMP, K, W, H, ros1=False))
    return p


# ------------------------------------------------------------- item 1: body frames
def test_images_stamped_in_camera_link_take_the_rep103_optical_rotation(tmp_path, caplog):
    """Only the body frame in the tree: its optical frame by the fixed rotation."""
    bag = camera_bag(tmp_path / "body", [("base_link", "camera_link", (0.0, 0.0, HEIGHT_M),
                                          body_quaternion(PITCH_DEG))])
    with caplog.at_level(logging.WARNING):
        frames = list(RosBag(bag))
    assert len(frames) == 2
    for f in frames:
        assert f.camera_height_m == pytest.approx(HEIGHT_M)
        assert f.camera_pitch_deg == pytest.approx(PITCH_DEG)
        np.testing.assert_allclose(f.extras["camera_offset"], [0, 0, 0], atol=1e-12)
    assert caplog.text.count("camera mounting from TF") == 1
    assert "camera_link (a body frame" in caplog.text


def test_images_stamped_in_camera_link_use_the_optical_frame_beside_it(tmp_path):
    """A RealSense's tree: camera_link -> camera_color_optical_frame, images in camera_link."""
    bag = camera_bag(tmp_path / "tree", [
        ("base_link", "camera_link", (0.1, 0.0, HEIGHT_M), body_quaternion(PITCH_DEG)),
        ("camera_link", "camera_color_optical_frame", (0.0, 0.015, 0.0),
         optical_quaternion())])
    frame = next(iter(RosBag(bag)))
    assert frame.camera_height_m == pytest.approx(HEIGHT_M)
    assert frame.camera_pitch_deg == pytest.approx(PITCH_DEG)
    np.testing.assert_allclose(frame.extras["camera_offset"], [0.1, 0.015, 0.0], atol=1e-12)


def test_a_mounting_looking_up_is_refused_once_and_run_takes_the_flags(tmp_path, capsys,
                                                                       caplog):
    """An optical frame whose z axis points up (and one below the ground): one warning
    each, no error; ``run`` goes on with --camera-height-m / --camera-pitch-deg."""
    up = camera_bag(tmp_path / "up", [("base_link", "camera", (0.0, 0.0, HEIGHT_M),
                                       (0.0, 0.0, 0.0, 1.0))], frames=3, frame_id="camera")
    with caplog.at_level(logging.WARNING):
        frames = list(RosBag(up))
    assert [f.camera_height_m for f in frames] == [None] * 3
    assert "camera_offset" not in frames[0].extras
    refused = [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]
    assert len(refused) == 1
    assert "camera: its optical axis (z) points 90 deg from base_link's x axis, expected " \
           "within 80 deg" in refused[0]
    low = camera_bag(tmp_path / "low", [("base_link", "camera_link", (0.0, 0.0, -0.5),
                                         body_quaternion(PITCH_DEG))], frames=1)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        assert next(iter(RosBag(low))).camera_height_m is None
    assert "-0.500 m above base_link, expected a positive height" in caplog.text
    code = main(["run", "--source", str(up), "--segmenter", "range", "--out",
                 str(tmp_path / "out"), "--no-images", "--camera-height-m", str(HEIGHT_M),
                 "--camera-pitch-deg", str(PITCH_DEG), "--json"])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    plans = [json.loads(line) for line in (tmp_path / "out/plans.jsonl").read_text()
             .splitlines()]
    assert code == 0 and summary["frames"] == 3
    assert [p["mounting"] for p in plans] == ["flags"] * 3
    assert all(p["path_m"] is not None for p in plans)


def test_the_node_plans_on_camera_link_images_and_its_flags_win(caplog):
    static = tf_message([("base_link", "camera_link", (0.0, 0.0, 0.9),
                          body_quaternion(0.0))], STAMP, MAKE)  # level: read as -90 before
    p = planner(CameraFlags(camera_height_m=HEIGHT_M, camera_pitch_deg=PITCH_DEG))
    p.tf_static(static)
    stamp, colour, depth = pair(0)
    frame = p.geometry.mount(p.frame(colour, depth))
    assert (frame.camera_height_m, frame.camera_pitch_deg) == (HEIGHT_M, PITCH_DEG)
    assert frame.extras["mounting"] == "flags"
    p.step(colour, depth)
    assert (p.frames, p.stops) == (1, 0)
    # No flags: the tree's mounting (the body frame turned to its optical axes).
    q = planner()
    q.tf_static(static)
    frame = q.geometry.mount(q.frame(colour, depth))
    assert frame.extras["mounting"] == "source"
    assert (frame.camera_height_m, frame.camera_pitch_deg) == (pytest.approx(0.9),
                                                               pytest.approx(0.0))


# ------------------------------------------------------------- item 2: bad quaternions
@pytest.mark.parametrize("bad", [(0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0)])
def test_a_zero_or_non_finite_quaternion_skips_its_edge_only(tmp_path, caplog, bad):
    static = [("base_link", "camera_link", (0.0, 0.0, HEIGHT_M), body_quaternion(PITCH_DEG)),
              ("base_link", "laser", (0.2, 0.0, 0.3), bad)]  # an unrelated edge
    bag = camera_bag(tmp_path / "bag", static, frames=1,
                     extra=lambda k, stamp: [("/tf", "tf2_msgs/msg/TFMessage", stamp,
                                              tf_message([("odom", "base_link", (0, 0, 0),
                                                           bad)], stamp, MAKE))])
    with caplog.at_level(logging.WARNING):
        source = RosBag(bag)
        frame = next(iter(source))
    assert source.tree.skipped == 2
    assert caplog.text.count("is not a finite non-zero quaternion") == 1
    assert frame.camera_pitch_deg == pytest.approx(PITCH_DEG)
    assert "odometry" not in frame.extras  # the odom edge was the bad one
    p = planner()
    p.tf(tf_message([("odom", "base_link", (0, 0, 0), bad)], STAMP, MAKE))  # no raise
    p.tf_static(tf_message(static, STAMP, MAKE))
    assert p.tree.skipped == 2 and p.tree.lookup("base_link", "laser") is None


# ------------------------------------------------------------- item 10: /tf by stamp
def test_a_mounting_on_tf_is_taken_at_each_frames_stamp(tmp_path):
    """The camera raised from 1.0 m to 1.2 m between the frames (a mast on /tf): each
    frame its own, not the bag's last."""
    def extra(k, stamp):
        return [("/tf", "tf2_msgs/msg/TFMessage", stamp, tf_message(
            [("base_link", "camera_link", (0.0, 0.0, 1.0 + 0.2 * k),
              body_quaternion(PITCH_DEG))], stamp, MAKE))]

    bag = camera_bag(tmp_path / "mast", [], extra=extra)  # nothing on /tf_static
    heights = [f.camera_height_m for f in RosBag(bag)]
    assert heights == [pytest.approx(1.0), pytest.approx(1.2)]


def test_several_odometry_topics_warn_once_and_take_odom(tmp_path, caplog):
    from test_ros2_memory import odometry_msg

    def extra(k, stamp):
        return [("/wheel/odom", "nav_msgs/msg/Odometry", stamp, odometry_msg(stamp, 5.0)),
                ("/odom", "nav_msgs/msg/Odometry", stamp, odometry_msg(stamp, 0.1 * k))]

    bag = camera_bag(tmp_path / "bag", [("base_link", "camera_link", (0, 0, HEIGHT_M),
                                         body_quaternion(PITCH_DEG))], extra=extra)
    with caplog.at_level(logging.WARNING):
        frames = list(RosBag(bag))
    assert [f.extras["odometry"][0] for f in frames] == [0.0, pytest.approx(0.1)]
    warned = [r.getMessage() for r in caplog.records if "Odometry topics" in r.getMessage()]
    assert warned == [f"{bag}: several nav_msgs/Odometry topics (/odom, /wheel/odom): took "
                      "/odom (name one with --odom-topic)"]


# ------------------------------------------------------------- item 5: the lever arm
def _lever_planner(offset) -> StreamPlanner:
    """A node with odometry whose camera (HEIGHT_M, PITCH_DEG) sits at ``offset`` (x, y)
    from base_link: /tf_static base_link -> camera_color_optical_frame, the images' frame."""
    p = planner(odometry=True)
    optical = Rotation.from_quat(body_quaternion(PITCH_DEG)) * Rotation.from_quat(
        optical_quaternion())
    p.tf_static(tf_message([("base_link", OPTICAL, (*offset, HEIGHT_M), optical.as_quat())],
                           STAMP, MAKE))
    return p


def test_a_camera_ahead_and_left_of_base_link_publishes_and_remembers_in_base_link():
    """Camera 0.3 m ahead and 0.1 m left of base_link, yaw 0; base_link at (1, 2) in odom
    facing +y: the Path and the clouds are the camera-foot ones shifted by (0.3, 0.1), the
    memory's points those shifted by the offset turned by the robot's yaw, (-0.1, 0.3)."""
    stamp, colour, depth = pair(0, OPTICAL)
    base = (1.0, 2.0, math.pi / 2)
    out = {}
    for name, offset in (("lever", LEVER), ("foot", (0.0, 0.0))):
        p = _lever_planner(offset)
        p.odom(_odometry(stamp, *base))
        out[name] = (p.step(colour, depth), p.memory)
    (lever, lever_memory), (foot, foot_memory) = out["lever"], out["foot"]
    path = [(q.pose.position.x, q.pose.position.y) for q in lever["path"].poses]
    path0 = [(q.pose.position.x, q.pose.position.y) for q in foot["path"].poses]
    assert len(path) == len(path0) > 1 and lever["path"].header.frame_id == "base_link"
    np.testing.assert_allclose(np.subtract(path, path0), np.tile(LEVER, (len(path), 1)),
                               atol=1e-6)
    for key in ("obstacles", "free"):
        a, b = cloud_points(lever[key]), cloud_points(foot[key])
        assert a.shape == b.shape and len(a) > 0
        np.testing.assert_allclose(a - b, np.tile([*LEVER, 0.0], (len(a), 1)), atol=1e-4)
    box = cloud_points(lever["obstacles"])
    box = box[box[:, 2] > 0.05]  # the box's faces, in base_link: 1.8-2.2 m ahead
    assert box[:, 0].min() >= BOX["forward"][0] + LEVER[0] - 0.02
    assert box[:, 0].max() <= BOX["forward"][1] + LEVER[0] + 0.02
    # The memory (odometry frame): the same points, 0.3 m ahead and 0.1 m left of where
    # base_link's own foot would have put them: turned by the robot's yaw, (-0.1, +0.3).
    a, b = lever_memory.points, foot_memory.points
    assert len(a) > 100 and abs(len(a) - len(b)) <= 0.02 * len(b)
    np.testing.assert_allclose(a.mean(axis=0) - b.mean(axis=0), [-LEVER[1], LEVER[0]],
                               atol=0.01)


def _odometry(stamp: int, x: float, y: float, yaw: float):
    from test_ros2_memory import odometry_msg

    return odometry_msg(stamp, x, y, yaw)


def test_geometry_mounting_offset_round_trips():
    from smallobstacle.geometry.poses import compose_pose, transform_points
    from smallobstacle.geometry.transforms import matrix_of, mounting_of, mounting_transform

    xyz, q = mounting_transform(0.8, 12.0, (0.3, 0.1, math.radians(20)))
    m = mounting_of(matrix_of(xyz, q))
    assert (m.height_m, m.pitch_deg) == (pytest.approx(0.8), pytest.approx(12.0))
    np.testing.assert_allclose(m.offset, [0.3, 0.1, math.radians(20)], atol=1e-12)
    pose = compose_pose((1.0, 2.0, math.pi / 2), (0.3, 0.1, 0.2))
    np.testing.assert_allclose(pose, [0.9, 2.3, math.pi / 2 + 0.2], atol=1e-12)
    pts = transform_points(np.array([[1.0, 0.0, 0.5]], np.float32), (0.3, 0.1, math.pi / 2))
    assert pts.dtype == np.float32
    np.testing.assert_allclose(pts, [[0.3, 1.1, 0.5]], atol=1e-6)


# ------------------------------------------------------------- one Frame builder
def test_the_bag_and_the_node_build_the_same_frame(tmp_path):
    """Colour at 640x480 and its CameraInfo, depth at 320x240, the mounting on /tf_static:
    one rule (sources/ros_frames.py) for the bag reader and the node."""
    stamp = STAMP
    depth, _, _ = render_floor_and_box(box=BOX)
    rgb = np.random.default_rng(0).integers(0, 255, (2 * H, 2 * W, 3), np.uint8)
    colour = image_msg(TS, stamp, rgb, "rgb8")
    depth_msg = image_msg(TS, stamp, depth.astype(np.float32), "32FC1")
    for msg in (colour, depth_msg):
        msg.header.frame_id = "camera_link"
    info = info_msg(TS, stamp, K.scaled(2.0, 2.0), 2 * W, 2 * H, ros1=False)
    static = [("base_link", "camera_link", (0.25, -0.05, HEIGHT_M), body_quaternion(PITCH_DEG))]
    bag = write_bag(tmp_path / "bag", [
        ("/tf_static", "tf2_msgs/msg/TFMessage", stamp, tf_message(static, stamp, MAKE)),
        ("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", stamp, info),
        ("/camera/color/image_raw", "sensor_msgs/msg/Image", stamp, colour),
        ("/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image", stamp,
         depth_msg)])
    a = next(iter(RosBag(bag)))
    p = planner()
    p.camera_info(info)
    p.tf_static(tf_message(static, stamp, MAKE))
    b = p.frame(colour, depth_msg)
    assert a.rgb.shape == (H, W, 3)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.depth, b.depth)
    assert a.intrinsics == b.intrinsics
    assert a.intrinsics.fx == pytest.approx(K.fx) and a.intrinsics.cx == pytest.approx(K.cx)
    assert (a.camera_height_m, a.camera_pitch_deg) == (b.camera_height_m, b.camera_pitch_deg)
    assert a.camera_pitch_deg == pytest.approx(PITCH_DEG)
    assert a.extras["camera_offset"] == b.extras["camera_offset"]
    np.testing.assert_allclose(a.extras["camera_offset"], [0.25, -0.05, 0.0], atol=1e-12)
    assert a.extras["stamp_ns"] == b.extras["stamp_ns"] == stamp


def test_run_out_bag_publishes_its_path_in_base_link_for_a_camera_ahead_of_it(tmp_path,
                                                                             capsys):
    """``run --out-bag`` on a bag whose camera sits LEVER from base_link: the recorded
    Path is plans.jsonl's path (the frame under the camera) shifted by (0.3, 0.1)."""
    from rosbags.highlevel import AnyReader

    optical = Rotation.from_quat(body_quaternion(PITCH_DEG)) * Rotation.from_quat(
        optical_quaternion())
    bag = camera_bag(tmp_path / "lever", [("base_link", OPTICAL, (*LEVER, HEIGHT_M),
                                           optical.as_quat())], frames=1, frame_id=OPTICAL)
    out, plans_bag = tmp_path / "run", tmp_path / "plans"
    assert main(["run", "--source", str(bag), "--segmenter", "range", "--out", str(out),
                 "--out-bag", str(plans_bag), "--no-images", "--json"]) == 0
    capsys.readouterr()
    plan = json.loads((out / "plans.jsonl").read_text().splitlines()[0])
    under_camera = np.array(plan["path_m"], dtype=float)
    with AnyReader([plans_bag], default_typestore=TS) as reader:
        connection = next(c for c in reader.connections if c.topic.endswith("/path"))
        msg = reader.deserialize(next(reader.messages([connection]))[2], connection.msgtype)
    published = np.array([(q.pose.position.x, q.pose.position.y) for q in msg.poses])
    assert msg.header.frame_id == "base_link" and len(published) == len(under_camera) > 1
    # plans.jsonl rounds to the millimetre
    np.testing.assert_allclose(published - under_camera, np.tile(LEVER, (len(published), 1)),
                               atol=1e-3)
