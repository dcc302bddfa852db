"""The driver over a stream of frames (planning/stream_driver.py), as ``run`` and the ROS 2
node use it (issue 33, items 4 and 10): one driver step every ``1 / control_hz`` seconds of
the frames' stamps whatever the camera's rate, the command held between steps; an odometry
jump judged against the time between the poses; a new sequence rebuilds the look-ahead from
its own mounting."""

from __future__ import annotations

import argparse
import logging
from types import SimpleNamespace

import numpy as np
import pytest

from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.geometry.poses import PoseHistory
from smallobstacle.planning.apf import Plan
from smallobstacle.planning.control import (
    LOOKAHEAD_MARGIN_M,
    GuardedDriver,
    camera_driver,
    nearest_ground_m,
)

W, H = 64, 48
K = CameraIntrinsics(60.0, 60.0, 31.5, 23.5)
START_NS = 1_000_000_000


def frame(stamp_ns: int, pose, height_m: float = 1.2, pitch_deg: float = 15.0,
          sequence: str = "a") -> Frame:
    extras = {"stamp_ns": stamp_ns, "sequence": sequence}
    if pose is not None:
        extras["odometry"] = [float(p) for p in pose]
    return Frame(np.full((H, W, 3), 128, np.uint8), np.full((H, W), 2.0, np.float32), K,
                 timestamp=stamp_ns * 1e-9, camera_height_m=height_m,
                 camera_pitch_deg=pitch_deg, name=f"f{stamp_ns}", extras=extras)


def result(k: int):
    """A reached plan 3 m ahead whose end moves 1 cm left per frame: each driver step's
    pure-pursuit command differs from the one before."""
    plan = Plan("reached", (0, 0), np.zeros((2, 2)), np.array([[0.0, 0.0], [3.0, 0.01 * k]]),
                0.0, 1)
    return SimpleNamespace(plan=plan, seg=SimpleNamespace(road=np.ones((H, W), np.uint8)))


def run_drive(control_hz: float | None = 4.0):
    from smallobstacle.commands.run import _Drive

    return _Drive(argparse.Namespace(control_hz=control_hz, goal_yaw_deg=0.0, memory=True))


@pytest.fixture
def steps(monkeypatch):
    """The times ``t`` (s) of every GuardedDriver step (its ``command`` calls)."""
    times: list[float] = []
    original = GuardedDriver.command

    def spy(self, plan, pose=None, road=None, depth=None, ground=None, t=0.0, heading=None):
        times.append(t)
        return original(self, plan, pose, road, depth, ground, t, heading)

    monkeypatch.setattr(GuardedDriver, "command", spy)
    return times


def stream(hz: float, seconds: float, speed_mps: float = 0.3):
    """``(stamp_ns, pose)`` of a camera at ``hz`` on a robot driving along +x."""
    n = round(hz * seconds)
    return [(START_NS + round(k * 1e9 / hz), (speed_mps * k / hz, 0.0, 0.0)) for k in range(n)]


def test_run_steps_the_driver_at_the_control_rate_and_holds_its_command_between(steps):
    """30 Hz frames, --control-hz 4: a step on the first frame at or after each quarter
    second, up to a tenth of a step early (4 a second, not 30), the frame's own time
    passed as t; between steps the command of the last step."""
    drive = run_drive(4.0)
    commands = [drive.command(frame(stamp, pose), result(k))
                for k, (stamp, pose) in enumerate(stream(30.0, 3.0))]
    stepped = [0, 7, 15, 22, 30, 37, 45, 52, 60, 67, 75, 82]  # k / 30 >= 0.25 n - 0.025
    assert steps == pytest.approx([START_NS * 1e-9 + k / 30 for k in stepped], abs=1e-9)
    changes = [k for k in range(len(commands)) if k == 0 or commands[k] != commands[k - 1]]
    assert changes == stepped
    assert all(c is not None for c in commands)
    summary = drive.to_json()
    assert summary["frames"] == 90 and summary["steps"] == 12 and summary["jumps"] == 0


@pytest.mark.parametrize("hz", [15.0, 5.0, 4.0])
def test_driver_steps_follow_the_control_rate_at_any_camera_rate(steps, hz):
    """Frames every 1/15, 1/5 or 1/4 s: 4 driver steps a second (the first frame at or
    after each due time), never two for one frame."""
    drive = run_drive(4.0)
    for k, (stamp, pose) in enumerate(stream(hz, 5.0)):
        drive.command(frame(stamp, pose), result(k))
    assert len(steps) == 20
    assert np.diff(steps).max() < 0.25 + 1 / hz + 1e-9


def test_a_frame_after_a_long_gap_steps_once(steps):
    """No frames for 2 s (dropped): the next frame steps once, not eight times, and the
    steps then go on a quarter second apart from it."""
    drive = run_drive(4.0)
    frames = stream(30.0, 1.0) + [(START_NS + 3 * 10**9 + round(k * 1e9 / 30), (1.0, 0.0, 0.0))
                                  for k in range(30)]
    for k, (stamp, pose) in enumerate(frames):
        drive.command(frame(stamp, pose), result(k))
    times = list(np.array(steps) - START_NS * 1e-9)
    assert times == pytest.approx([0, 7 / 30, 0.5, 22 / 30, 3.0, 3 + 7 / 30, 3.5, 3 + 22 / 30],
                                  abs=1e-6)


def test_a_one_second_gap_at_walking_speed_is_no_jump_a_teleport_is(caplog):
    """Frames 1 s apart on a robot at 1.2 m/s (1.2 m between poses) keep the memory; a
    3 m teleport a quarter second later clears it (a reset), once."""
    drive = run_drive(4.0)
    poses = [(0, 0.0), (10**9, 1.2), (2 * 10**9, 2.4), (2 * 10**9 + 250_000_000, 5.4),
             (2 * 10**9 + 500_000_000, 5.7)]
    caplog.set_level(logging.WARNING)
    jumps = []
    for k, (dt_ns, x) in enumerate(poses):
        drive.command(frame(START_NS + dt_ns, (x, 0.0, 0.0)), result(k))
        jumps.append(drive.to_json()["jumps"])
    assert jumps == [0, 0, 0, 1, 1]
    assert caplog.text.count("the odometry jumped") == 1


def test_pose_history_jumps_scale_with_the_time_between_poses():
    h = PoseHistory()
    assert h.add(START_NS, 0.0, 0.0, 0.0) is False
    assert h.add(START_NS + 10**9, 1.2, 0.0, 0.0) is False       # 1.2 m in 1 s: walking
    assert h.add(START_NS + 10**9 + 10**8, 1.25, 0.0, 0.0) is False
    assert h.add(START_NS + 10**9 + 2 * 10**8, 4.25, 0.0, 0.0) is True  # 3 m in 0.1 s
    assert h.add(START_NS + 10**9 + 3 * 10**8, 4.3, 0.0, 0.0) is False
    assert h.add(START_NS, 4.3, 0.0, 0.0) is True                 # back in time
    assert h.jumps == 2


def test_a_new_sequence_with_another_mounting_rebuilds_the_look_ahead():
    """run's driver is built from the first posed frame's ground model; after a reset (a
    new sequence) a camera mounted lower and steeper sees the ground nearer, and the
    look-ahead follows it."""
    drive = run_drive(4.0)
    drive.command(frame(START_NS, (0.0, 0.0, 0.0), 1.2, 15.0), result(0))
    first = nearest_ground_m(GroundModel(K, 1.2, 15.0), W, H) + LOOKAHEAD_MARGIN_M
    assert drive.driver.driver.lookahead_m == pytest.approx(first)
    drive.reset()
    drive.command(frame(START_NS + 10**9, (0.0, 0.0, 0.0), 0.5, 35.0, "b"), result(1))
    second = nearest_ground_m(GroundModel(K, 0.5, 35.0), W, H) + LOOKAHEAD_MARGIN_M
    assert second < first - 1.0
    assert drive.driver.driver.lookahead_m == pytest.approx(second)


def test_the_node_steps_its_driver_at_the_control_rate(steps):
    """The ROS 2 node's work with a 4 Hz driver (dt 0.25 s) on 30 Hz frames and 50 Hz
    odometry: 4 steps a second at the frames' stamps, the command held between."""
    from smallobstacle.ros2.node import StreamPlanner

    driver = GuardedDriver(camera_driver(GroundModel(K, 1.2, 15.0), W, H, dt=0.25))
    node = StreamPlanner(None, None, odometry=PoseHistory(), driver=driver, goal_yaw=0.0)
    commands = []
    for k, (stamp, _) in enumerate(stream(30.0, 2.0)):
        for j in range(2):  # odometry a little ahead of the camera: 60 Hz here
            t = stamp + j * 16_666_667
            node._pose(t, 0.3 * (t - START_NS) * 1e-9, 0.0, 0.0)
        commands.append(node._command(frame(stamp, None), result(k), stamp))
    stepped = [0, 7, 15, 22, 30, 37, 45, 52]
    assert steps == pytest.approx([START_NS * 1e-9 + k / 30 for k in stepped], abs=1e-9)
    assert [k for k in range(60) if k == 0 or commands[k] != commands[k - 1]] == stepped
    assert node.unposed == 0


def test_the_nodes_wedged_robot_loses_the_margin_after_stuck_s_seconds_at_any_frame_rate():
    """The node's driver (memory_driver: a 1 s step) beside a kerb that closes in within
    the 3 cm margin, the robot standing still, frames at 30 Hz: the straight plan's
    command is guarded off until the robot has stood STUCK_S seconds by the frames'
    stamps, then passes on every frame (the footprint alone is checked), not after 5
    frames."""
    from smallobstacle.config import load_config, planning_config
    from smallobstacle.planning.control import STUCK_S
    from smallobstacle.planning.memory import ObstacleMemory
    from smallobstacle.ros2.node import StreamPlanner, memory_driver

    poses, driver = memory_driver(planning_config(load_config("compact")))
    memory = ObstacleMemory(GroundModel(K, 1.2, 15.0), stride=1)
    x = np.linspace(-0.6, 1.0, 81)
    memory.points = np.column_stack([x, -0.285 + 0.03 * np.clip(x, 0.0, None)])
    driver.memory = memory
    node = StreamPlanner(None, None, odometry=poses, driver=driver, goal_yaw=0.0)
    straight = Plan("reached", (0, 0), np.zeros((3, 2)),
                    np.array([[1.45, 0.0], [2.0, 0.0], [3.0, 0.0]]), 0.0, 1)
    plain = driver.driver.command(straight)
    driver.driver.reset()
    still = SimpleNamespace(plan=straight, seg=SimpleNamespace(road=None))
    passed = []
    for stamp, _ in stream(30.0, 7.0):
        node._pose(stamp, 0.0, 0.0, 0.0)
        if node._command(frame(stamp, None), still, stamp) == plain:
            passed.append((stamp - START_NS) * 1e-9)
    assert plain[0] > 0 and passed  # the plain command: straight ahead
    # the step whose 1 s command brings the time stood to STUCK_S (steps may come a tenth
    # of a step early), not the 5th frame (0.13 s)
    assert STUCK_S - 1.1 - 1e-6 <= passed[0] <= STUCK_S + 1e-6
    assert passed == pytest.approx(np.arange(passed[0], 7.0, 1 / 30)[:len(passed)], abs=1e-6)


def test_the_nodes_control_rate_is_its_control_hz_flag_default_as_runs():
    """``smallobstacle-ros2 --control-hz``: 4 Hz by default, as ``run``'s; the node's
    driver then steps every 0.25 s (``memory_driver(control_hz=...)``), and a rate that is
    not positive is refused in one line."""
    from smallobstacle.config import load_config, planning_config
    from smallobstacle.planning.control import CONTROL_HZ
    from smallobstacle.ros2.node import _planner, memory_driver, parser

    assert parser().parse_args([]).control_hz == CONTROL_HZ == 4.0
    assert parser().parse_args(["--control-hz", "10"]).control_hz == 10.0
    cfg = planning_config(load_config("compact"))
    assert memory_driver(cfg, control_hz=4.0)[1].driver.dt == 0.25
    assert memory_driver(cfg)[1].driver.dt == 1.0  # the Twist rule's rotate_time_s
    with pytest.raises(InputError, match="--control-hz must be positive, got 0.0"):
        _planner(parser().parse_args(["--control-hz", "0", "--segmenter", "network"]))
