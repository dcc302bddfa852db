"""ROS 2 output: Plan -> nav_msgs/Path, geometry_msgs/Twist, sensor_msgs/Image through the
rosbags type store (serialise, deserialise, compare), the plan bag, the node's work without
rclpy, and the node's import guard."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from rosmsgs import STAMP, image_msg, info_msg, typestore

from smallobstacle.frame import CameraIntrinsics, InputError
from smallobstacle.geometry.cloud import Cloud
from smallobstacle.planning.apf import Plan, stop_plan
from smallobstacle.ros2.messages import (
    TOPICS,
    PlanBagWriter,
    TwistRule,
    cloud_points,
    image_message,
    path_message,
    twist_command,
    twist_message,
)

TS = typestore(False)


def round_trip(msg, msgtype: str):
    return TS.deserialize_cdr(TS.serialize_cdr(msg, msgtype), msgtype)


def plan(status="reached", path_m=((1.0, 0.0), (1.2, 0.1), (1.4, 0.3), (np.nan, np.nan)),
         rotate=0.0) -> Plan:
    path_m = None if path_m is None else np.array(path_m, np.float64).reshape(-1, 2)
    n = 0 if path_m is None else len(path_m)
    return Plan(status, (10, 20), np.zeros((n, 2)), path_m, rotate, 3)


def test_path_message_round_trips_with_poses_facing_the_next_point():
    msg = round_trip(path_message(plan(), STAMP + 5, frame_id="base_link"), "nav_msgs/msg/Path")
    assert msg.header.frame_id == "base_link"
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (STAMP // 10**9, 5)
    assert len(msg.poses) == 3  # the point above the horizon (NaN) ends the path
    xy = [(p.pose.position.x, p.pose.position.y, p.pose.position.z) for p in msg.poses]
    assert xy == [(1.0, 0.0, 0.0), (1.2, 0.1, 0.0), (1.4, 0.3, 0.0)]
    yaws = [2 * math.atan2(p.pose.orientation.z, p.pose.orientation.w) for p in msg.poses]
    assert yaws == pytest.approx([math.atan2(0.1, 0.2), math.atan2(0.2, 0.2),
                                  math.atan2(0.2, 0.2)])
    assert all(p.header.frame_id == "base_link" for p in msg.poses)
    for empty in (plan(path_m=None), stop_plan(), plan("blocked", path_m=np.zeros((0, 2)))):
        assert round_trip(path_message(empty, STAMP), "nav_msgs/msg/Path").poses == []


def test_twist_rule_pure_pursuit_recovery_turn_and_stop():
    rule = TwistRule(speed_mps=0.4, lookahead_m=1.2, rotate_time_s=1.0, max_yaw_rate=1.0)
    # The first point at least 1.2 m away is (1.2, 0.1): yaw rate = v * 2y / (x^2 + y^2).
    v, w = twist_command(plan(), rule)
    assert v == 0.4 and w == pytest.approx(0.4 * 0.2 / 1.45)
    v, w = twist_command(plan("oscillating", rotate=15.0), rule)
    assert v == 0.2 and w == pytest.approx(0.2 * 0.2 / 1.45)  # half speed, on the path
    assert twist_command(plan("blocked", path_m=np.zeros((0, 2)), rotate=-15.0), rule) == (
        0.0, pytest.approx(-math.radians(15.0)))
    assert twist_command(plan(path_m=None), rule) == (0.0, 0.0)  # no metres: stand still
    assert twist_command(stop_plan(), rule) == (0.0, 0.0)
    # A sharp turn slows down on its own arc (v and w scaled together to max_yaw_rate);
    # beyond the path's end the last point leads: curvature 2 * 0.3 / 0.13.
    sharp = plan(path_m=((0.1, 0.0), (0.2, 0.3)))
    v, w = twist_command(sharp, rule)
    assert w == 1.0 and v == pytest.approx(0.13 / 0.6) and w / v == pytest.approx(0.6 / 0.13)
    msg = round_trip(twist_message(plan(), rule), "geometry_msgs/msg/Twist")
    assert (msg.linear.x, msg.linear.y, msg.linear.z) == (0.4, 0.0, 0.0)
    assert msg.angular.z == pytest.approx(0.4 * 0.2 / 1.45)  # > 0: the path bends left
    with pytest.raises(InputError, match="speed_mps must be positive"):
        TwistRule(speed_mps=0.0)


def test_overlay_image_round_trips_as_rgb8():
    rgb = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    msg = round_trip(image_message(rgb, STAMP), "sensor_msgs/msg/Image")
    assert (msg.height, msg.width, msg.encoding, msg.step) == (5, 7, "rgb8", 21)
    np.testing.assert_array_equal(np.asarray(msg.data).reshape(5, 7, 3), rgb)


def test_plan_bag_reads_back_with_anyreader(tmp_path):
    from rosbags.highlevel import AnyReader

    path = tmp_path / "plans"
    overlay = np.full((4, 6, 3), 200, np.uint8)
    cloud = Cloud(np.array([[2.0, 0.1, 0.3]], np.float32), np.zeros((2, 3), np.float32))
    with PlanBagWriter(path) as bag:
        bag.write(plan(), STAMP, overlay, cloud)
        bag.write(stop_plan(), STAMP + 10**8)
    with pytest.raises(InputError, match="already exists"):
        PlanBagWriter(path)
    with AnyReader([path]) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {
            TOPICS["path"]: "nav_msgs/msg/Path", TOPICS["cmd_vel"]: "geometry_msgs/msg/Twist",
            TOPICS["overlay"]: "sensor_msgs/msg/Image",
            TOPICS["obstacles"]: "sensor_msgs/msg/PointCloud2",
            TOPICS["free"]: "sensor_msgs/msg/PointCloud2"}
        got = [(c.topic, t, reader.deserialize(raw, c.msgtype))
               for c, t, raw in reader.messages()]
    assert [(topic, t) for topic, t, _ in got] == [
        (TOPICS["path"], STAMP), (TOPICS["cmd_vel"], STAMP), (TOPICS["overlay"], STAMP),
        (TOPICS["obstacles"], STAMP), (TOPICS["free"], STAMP),
        (TOPICS["path"], STAMP + 10**8), (TOPICS["cmd_vel"], STAMP + 10**8)]
    assert len(got[0][2].poses) == 3 and got[5][2].poses == []
    assert got[1][2].linear.x == pytest.approx(0.3) and got[6][2].linear.x == 0.0
    assert bytes(got[2][2].data) == overlay.tobytes()
    np.testing.assert_array_equal(cloud_points(got[3][2]), cloud.obstacles)
    assert cloud_points(got[4][2]).shape == (2, 3)


def test_stream_planner_publishes_a_plan_and_a_stop_for_a_bad_pair():
    """The node's work on rosbags messages: intrinsics from CameraInfo, mounting estimated."""
    from realframes import real_frame

    from smallobstacle.config import load_config, planning_config, postprocess_config
    from smallobstacle.pipeline import Pipeline
    from smallobstacle.planning.backhalf import BackHalf
    from smallobstacle.ros2.messages import rosbags_factory
    from smallobstacle.ros2.node import StreamPlanner
    from smallobstacle.segmenters.range import RangeSegmenter

    cfg = load_config("compact")
    pipeline = Pipeline(RangeSegmenter(), BackHalf(postprocess_config(cfg), planning_config(cfg)))
    planner = StreamPlanner(pipeline, rosbags_factory(TS))
    k = CameraIntrinsics(525.0, 525.0, 319.5, 239.5)
    planner.camera_info(info_msg(TS, STAMP, k, 640, 480, ros1=False))
    assert planner.info == (k, 640, 480)
    rgb, raw = real_frame(0)
    colour = image_msg(TS, STAMP, rgb, "rgb8")
    depth = image_msg(TS, STAMP, (raw // 5).astype(np.uint16), "16UC1")  # mm
    frame = planner.geometry.mount(planner.frame(colour, depth))
    assert frame.intrinsics == k and frame.extras["mounting"] == "estimated"
    assert frame.camera_height_m == pytest.approx(1.777, abs=0.03)
    out = planner.step(colour, depth)
    assert set(out) == {"path", "cmd_vel", "overlay", "obstacles", "free"}
    walls = cloud_points(out["obstacles"])  # the office's walls and desks, above the floor
    assert len(walls) > 1000 and (walls[:, 2] >= 0.025).mean() > 0.9
    assert np.abs(cloud_points(out["free"])[:, 2]).max() < 0.025
    planner.cloud = lambda: False  # nobody subscribes: no cloud is built
    assert set(planner.step(colour, depth)) == {"path", "cmd_vel", "overlay"}
    planner.cloud = True
    assert out["path"].header.stamp.sec == STAMP // 10**9
    assert out["overlay"].height == 480 and out["overlay"].encoding == "rgb8"
    bad = image_msg(TS, STAMP, rgb[..., 0].copy(), "mono8")  # not a depth encoding
    stopped = planner.step(colour, bad)
    assert set(stopped) == {"path", "cmd_vel"} and stopped["path"].poses == []
    assert (stopped["cmd_vel"].linear.x, stopped["cmd_vel"].angular.z) == (0.0, 0.0)
    assert (planner.frames, planner.stops) == (3, 1)


def test_node_without_rclpy_exits_with_a_one_line_error(monkeypatch, capsys):
    from smallobstacle.ros2.node import main

    monkeypatch.setitem(sys.modules, "rclpy", None)
    assert main(["--rgb-topic", "/a"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "rclpy is not importable" in err
    assert "source /opt/ros/<distro>/setup.bash" in err


def test_node_runs_the_shipped_model_by_default_and_refuses_a_misspelt_option(capsys):
    from smallobstacle.ros2.node import _planner, main, parser
    from smallobstacle.segmenters.network import DEFAULT_MODEL, file_sha256

    planner = _planner(parser().parse_args([]))
    assert planner.pipeline.segmenter.model_sha256 == file_sha256(DEFAULT_MODEL)
    with pytest.raises(SystemExit) as stop:
        main(["--modle", "x.safetensors"])
    assert stop.value.code == 2 and "unrecognized arguments: --modle" in capsys.readouterr().err


def test_twist_rule_and_driver_share_one_pure_pursuit():
    from smallobstacle.planning.control import Robot, pure_pursuit

    rule = TwistRule(speed_mps=0.4, lookahead_m=0.3, max_yaw_rate=1.0)
    robot = Robot(max_speed_mps=0.4, max_yaw_rate=1.0)
    for path in (((0.1, 0.0), (0.2, 0.3)), ((0.5, -0.4), (1.0, -0.2)), ((1.0, 0.0), (2.0, 0.0))):
        p = plan(path_m=path)
        assert twist_command(p, rule) == pure_pursuit(p, robot, 0.3)


def test_tf_static_is_recorded_transient_local_so_a_replay_latches_the_mounting(tmp_path):
    from rosbags.interfaces import QosDurability, QosHistory, QosReliability
    from rosbags.rosbag2 import Reader

    from smallobstacle.frame import Frame
    from smallobstacle.ros2.messages import SENSOR_TOPICS

    k = CameraIntrinsics(100.0, 100.0, 3.5, 2.5)
    frame = Frame(np.zeros((6, 8, 3), np.uint8), np.ones((6, 8), np.float32), k,
                  camera_height_m=0.8, camera_pitch_deg=10.0)
    path = tmp_path / "rec"
    with PlanBagWriter(path, sensors=True) as bag:
        bag.write_sensors(frame, (0.0, 0.0, 0.0), (0.0, 0.0), STAMP)
        bag.write(plan(), STAMP)
    with Reader(path) as reader:
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    (latched,) = qos[SENSOR_TOPICS["tf_static"]]
    assert latched.durability == QosDurability.TRANSIENT_LOCAL
    assert latched.reliability == QosReliability.RELIABLE
    assert (latched.history, latched.depth) == (QosHistory.KEEP_LAST, 1)
    assert qos[SENSOR_TOPICS["tf"]] == [] and qos[TOPICS["path"]] == []  # defaults elsewhere
