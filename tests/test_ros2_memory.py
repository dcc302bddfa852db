"""The ROS 2 node's obstacle memory (ros2/node.py, geometry/poses.py): a recorded drive
towards a box that leaves the camera's view, replayed as rosbags messages; odometry from
nav_msgs/Odometry and TF; jumps and missing poses."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from rosmsgs import STAMP, image_msg, info_msg, typestore
from test_hha import HEIGHT_M, PITCH_DEG, K, render_floor_and_box

from smallobstacle.config import load_config, planning_config, postprocess_config
from smallobstacle.frame import InputError
from smallobstacle.geometry.camera import CameraFlags
from smallobstacle.geometry.poses import PoseHistory
from smallobstacle.pipeline import Pipeline
from smallobstacle.planning.backhalf import BackHalf
from smallobstacle.planning.control import GUARD_HORIZON_S, arc, sweep_times
from smallobstacle.planning.memory import footprint_hits
from smallobstacle.ros2.messages import rosbags_factory
from smallobstacle.ros2.node import StreamPlanner, memory_driver
from smallobstacle.segmenters.range import RangeSegmenter

TS = typestore(False)
T = TS.types
BOX_X, BOX_Y, BOX_H = (2.0, 2.4), (-0.3, 0.3), 0.25  # odometry frame, metres
STEP_M, PERIOD_NS = 0.1, 100_000_000  # the recorded robot: 0.1 m forward every 0.1 s
W, H = 320, 240


def _quaternion(yaw: float):
    return T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                               w=math.cos(yaw / 2))


def _header(stamp_ns: int, frame_id: str):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
        sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=frame_id)


def odometry_msg(stamp_ns: int, x: float, y: float = 0.0, yaw: float = 0.0):
    pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                       orientation=_quaternion(yaw))
    cov = np.zeros(36)
    zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return T["nav_msgs/msg/Odometry"](
        header=_header(stamp_ns, "odom"), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=cov))


def tf_msg(stamp_ns: int, x: float, parent: str = "odom", child: str = "base_link"):
    transform = T["geometry_msgs/msg/Transform"](
        translation=T["geometry_msgs/msg/Vector3"](x=x, y=0.0, z=0.0), rotation=_quaternion(0.0))
    return T["tf2_msgs/msg/TFMessage"](transforms=[T["geometry_msgs/msg/TransformStamped"](
        header=_header(stamp_ns, parent), child_frame_id=child, transform=transform)])


def drive(k: int):
    """Frame ``k`` of the recording: stamp, robot x, colour and depth messages, and whether
    the box is in view."""
    x = STEP_M * k
    box = {"forward": (BOX_X[0] - x, BOX_X[1] - x), "lateral": BOX_Y, "up": (0.0, BOX_H)}
    depth, surface, _ = render_floor_and_box(box=box)
    stamp = STAMP + k * PERIOD_NS
    rgb = np.full((H, W, 3), 128, np.uint8)
    return (stamp, x, image_msg(TS, stamp, rgb, "rgb8"),
            image_msg(TS, stamp, depth.astype(np.float32), "32FC1"), bool((surface > 0).any()))


def planner(memory: bool) -> StreamPlanner:
    cfg = load_config("compact")
    pipeline = Pipeline(RangeSegmenter(), BackHalf(postprocess_config(cfg), planning_config(cfg)))
    odometry, driver = memory_driver(planning_config(cfg)) if memory else (None, None)
    p = StreamPlanner(pipeline, rosbags_factory(TS), CameraFlags(
        camera_height_m=HEIGHT_M, camera_pitch_deg=PITCH_DEG), overlay=False, cloud=False,
        odometry=odometry, driver=driver)
    p.camera_info(info_msg(TS, STAMP, K, W, H, ros1=False))
    return p


def _hits_box(x: float, v: float, w: float, seconds: float) -> bool:
    """Whether the command's motion from (x, 0, 0) over ``seconds`` touches the box."""
    gx, gy = np.meshgrid(np.linspace(*BOX_X, 9), np.linspace(*BOX_Y, 13))
    box = np.column_stack([gx.ravel(), gy.ravel()])
    return footprint_hits(box, arc((x, 0.0, 0.0), v, w, sweep_times(v, w, seconds)), 0.5, 0.5)


@pytest.fixture(scope="module")
def replay():
    """Each frame: (robot x, box in view, command with memory, command without)."""
    frames = [drive(k) for k in range(15)]
    with_memory, without = planner(True), planner(False)
    out = []
    for stamp, x, colour, depth, visible in frames:
        with_memory.odom(odometry_msg(stamp, x))
        cmds = []
        for p in (with_memory, without):
            twist = p.step(colour, depth)["cmd_vel"]
            cmds.append((twist.linear.x, twist.angular.z))
        out.append((x, visible, *cmds))
    return out, with_memory


def test_the_box_leaves_the_view_and_without_memory_the_node_drives_into_it(replay):
    frames, _ = replay
    assert frames[0][1] and not frames[-1][1]  # seen at first, out of view at the end
    seconds = 1.0 + GUARD_HORIZON_S  # the driver's step (the recovery's turn time) + horizon
    blind = [(x, plain) for x, visible, _, plain in frames if not visible]
    assert any(_hits_box(x, *plain, seconds) for x, plain in blind)  # drives on, into it


def test_with_memory_the_command_stops_or_turns_and_never_heads_into_the_box(replay):
    frames, node = replay
    seconds = 1.0 + GUARD_HORIZON_S
    for x, visible, guarded, _plain in frames:
        assert not _hits_box(x, *guarded, seconds), (x, visible, guarded)
    changed = [(g, p) for x, visible, g, p in frames if not visible and g != p]
    assert changed and all(g[0] < p[0] or abs(g[1]) > 0.1 for g, p in changed)
    assert len(node.memory.points) > 0 and node.unposed == 0
    inside = ((node.memory.points[:, 0] > BOX_X[0] - 0.05) & (node.memory.points[:, 0] < BOX_X[1])
              & (np.abs(node.memory.points[:, 1]) < BOX_Y[1] + 0.05))
    assert inside.sum() > 10  # the box's face, remembered in the odometry frame


def test_tf_poses_a_jump_clears_the_memory_and_a_missing_pose_is_counted(caplog):
    p = planner(True)
    stamp, x, colour, depth, _ = drive(0)
    p.tf(tf_msg(stamp, x, parent="map"))  # not odom -> base_link: ignored
    with caplog.at_level(logging.WARNING):
        p.step(colour, depth)
    assert p.unposed == 1 and p.memory is None and "without the obstacle memory" in caplog.text
    # the node's driver steps once a second (its dt): the next step 1 s later, the box
    # 1.0 m ahead, within the memory's 2 m
    stamp, x, colour, depth, _ = drive(10)
    p.tf(tf_msg(stamp, x))
    p.step(colour, depth)
    assert p.unposed == 1 and len(p.memory.points) > 0
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        p.tf(tf_msg(stamp + PERIOD_NS, 5.0))  # 5 m in 0.1 s: a reset
    assert len(p.memory.points) == 0 and "odometry jumped" in caplog.text
    assert p.odometry.jumps == 1


def test_pose_history_nearest_within_age_and_jumps():
    h = PoseHistory(max_age_s=0.2, jump_m=0.5)
    assert h.at(STAMP) is None
    assert h.add(STAMP, 0.0, 0.0, 0.0) is False and h.add(STAMP + PERIOD_NS, 0.1, 0.0, 0.1) is False
    assert h.at(STAMP + 80_000_000) == (0.1, 0.0, 0.1) and h.at(STAMP + 10**9) is None
    assert h.add(STAMP, 0.1, 0.0, 0.0) is True  # back in time: a replayed bag
    assert len(h.poses) == 1 and h.jumps == 1
    with pytest.raises(InputError, match="odometry: need"):
        PoseHistory(max_age_s=0)


def test_the_nodes_odometry_gives_the_network_the_flow_from_the_motion():
    """Frames of a node with odometry carry base_link's pose: the network propagates by
    the camera's motion (the TF-less mounting composed with it), not its flow network."""
    from test_segmenter import tiny_config

    from smallobstacle.segmenters.network import NetworkSegmenter

    cfg = tiny_config()
    cfg["model"]["flow"]["scene_cut"] = 1.0           # a random network: propagate anyway
    seg = NetworkSegmenter(cfg)
    pipeline = Pipeline(seg, BackHalf(postprocess_config(cfg), planning_config(cfg)))
    odometry, driver = memory_driver(planning_config(cfg))
    p = StreamPlanner(pipeline, rosbags_factory(TS), CameraFlags(
        camera_height_m=HEIGHT_M, camera_pitch_deg=PITCH_DEG), overlay=False, cloud=False,
        odometry=odometry, driver=driver)
    p.camera_info(info_msg(TS, STAMP, K, W, H, ros1=False))
    for k in range(4):
        stamp, x, colour, depth, _ = drive(k)
        p.odom(odometry_msg(stamp, x))
        p.step(colour, depth)
    assert seg.flow_sources == {"network": 0, "motion": 3}
