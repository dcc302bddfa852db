"""A robot's recording without a robot (issue 21, item 4): ``simulate --out-bag`` records an
episode as a robot would (colour, depth, camera info, odometry, TF), and ``run --source
BAG`` replays it through the same pipeline and driver with the same plans and commands;
the TF mounting and the odometry the bag reader takes from it (geometry/transforms.py)."""

from __future__ import annotations

import contextlib
import io
import json
import logging
import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from smallobstacle.cli import main
from smallobstacle.commands.simulate import BAG_START_NS
from smallobstacle.frame import InputError
from smallobstacle.geometry.transforms import TransformTree, mounting_of, mounting_transform
from smallobstacle.ros2.messages import rosbags_factory, tf_message
from smallobstacle.sources.rosbag import RosBag

TS = get_typestore(Stores.ROS2_HUMBLE)


def _rewritten(bag: Path, out: Path, edit) -> Path:
    """A copy of ``bag`` at ``out`` with each message ``edit(topic, time_ns, raw)``
    returns (raw CDR bytes; None drops the message)."""
    from rosbags.rosbag2 import Reader, Writer

    with Reader(bag) as reader, Writer(out, version=9) as writer:
        conns = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=TS)
                 for c in reader.connections}
        for c, t, raw in reader.messages():
            raw = edit(c.topic, t, raw)
            if raw is not None:
                writer.write(conns[c.id], t, raw)
    return out


def _restamped(bag: Path, out: Path, factor: float) -> Path:
    """A copy of ``bag`` at ``out`` with time after its start (:data:`BAG_START_NS`)
    scaled by ``factor``: every header stamp and message time (a camera ``1 / factor``
    times as fast over the same frames and poses); ``run``'s own topics dropped."""
    from rosbags.rosbag2 import Reader, Writer

    def scaled(ns: int) -> int:
        return BAG_START_NS + round((ns - BAG_START_NS) * factor)

    def restamp(header) -> None:
        ns = scaled(header.stamp.sec * 10**9 + header.stamp.nanosec)
        header.stamp.sec, header.stamp.nanosec = divmod(ns, 10**9)

    with Reader(bag) as reader, Writer(out, version=9) as writer:
        conns = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=TS)
                 for c in reader.connections if not c.topic.startswith("/smallobstacle")}
        for c, t, raw in reader.messages():
            if c.id not in conns:
                continue
            msg = TS.deserialize_cdr(raw, c.msgtype)
            for header in ([tf.header for tf in msg.transforms] if hasattr(msg, "transforms")
                           else [msg.header]):
                restamp(header)
            writer.write(conns[c.id], scaled(t), TS.serialize_cdr(msg, c.msgtype))
    return out


def _run_summary(bag: Path, out: Path, capsys) -> tuple[dict, list[dict]]:
    capsys.readouterr()
    assert main(["run", "--source", str(bag), "--segmenter", "range", "--out", str(out),
                 "--no-images", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    return summary, [json.loads(x) for x in (out / "plans.jsonl").read_text().splitlines()]


def _messages(bag: Path, topic: str) -> dict[int, object]:
    with AnyReader([bag], default_typestore=TS) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return {t: reader.deserialize(raw, c.msgtype)
                for c, t, raw in reader.messages(connections=conns)}


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """Indoor episode 0 (5-8 obstacles, goal 4 m, 160x120) driven by the range baseline
    with the memory, recorded; and ``run``'s replay of it."""
    root = tmp_path_factory.mktemp("replay")
    bag, out, replay = root / "episode", root / "run", root / "replay"
    assert main(["simulate", "--scenario", "indoor", "--episodes", "1", "--perception",
                 "range", "--size", "160x120", "--goal-m", "4", "--obstacles", "5,8",
                 "--out-bag", str(bag), "--out", str(root / "sim")]) == 0
    episode = json.loads((root / "sim" / "episodes.jsonl").read_text().splitlines()[0])
    with contextlib.redirect_stdout(io.StringIO()) as printed:
        assert main(["run", "--source", str(bag), "--segmenter", "range", "--out", str(out),
                     "--out-bag", str(replay), "--no-images", "--json"]) == 0
    summary = json.loads(printed.getvalue().strip().splitlines()[-1])
    return bag, out, replay, episode, summary


def test_simulate_records_what_a_robot_publishes(recording):
    bag, _, _, episode, _ = recording
    source = RosBag(bag)
    frames = list(source)
    assert len(frames) == episode["steps"] == 53 and episode["outcome"] == "goal"
    assert source.odometry_source == "odometry /odom"
    first, last = frames[0], frames[-1]
    assert (first.width, first.height) == (160, 120)
    assert first.camera_height_m == pytest.approx(1.2, abs=1e-12)
    assert first.camera_pitch_deg == pytest.approx(15.0, abs=1e-9)
    assert first.extras["odometry"] == [0.0, 0.0, 0.0]
    # each frame's pose is where the simulated robot stood when it was taken
    trajectory = np.array(episode["trajectory"])
    poses = np.array([f.extras["odometry"] for f in frames])
    np.testing.assert_allclose(poses, trajectory[:-1], atol=5e-5)  # the JSON keeps 4 digits
    assert first.extras["stamp_ns"] == 1_000_000_000  # BAG_START_NS, then 0.25 s apart
    assert frames[1].extras["stamp_ns"] - first.extras["stamp_ns"] == 250_000_000
    assert last.extras["odometry"][0] < 4.0 <= trajectory[-1][0]  # crossed the goal line
    tf = _messages(bag, "/tf_static")
    assert len(tf) == 1
    (edge,) = next(iter(tf.values())).transforms
    assert (edge.header.frame_id, edge.child_frame_id) == ("base_link",
                                                           "camera_color_optical_frame")


def test_run_on_the_recording_gives_simulates_plans_and_commands(recording):
    bag, out, replay, episode, summary = recording
    recorded = _messages(bag, "/smallobstacle/cmd_vel")
    replayed = _messages(replay, "/smallobstacle/cmd_vel")
    assert sorted(recorded) == sorted(replayed) and len(recorded) == 53
    v = np.array([[m.linear.x, m.angular.z] for _, m in sorted(recorded.items())])
    v2 = np.array([[m.linear.x, m.angular.z] for _, m in sorted(replayed.items())])
    np.testing.assert_allclose(v2, v, atol=1e-9)
    # the memory's guard acted on this episode: the replay's guard changed the same steps,
    # one driver step per frame (frames 0.25 s apart, the 4 Hz control rate)
    assert episode["guarded"] > 0 and summary["driving"]["guarded"] == episode["guarded"]
    assert summary["driving"]["steps"] == summary["driving"]["frames"] == 53
    report = [json.loads(line) for line in (out / "plans.jsonl").read_text().splitlines()]
    assert [r["status"] for r in report].count("blocked") == episode["statuses"]["blocked"]
    np.testing.assert_allclose([r["command"] for r in report], v, atol=1e-6)
    paths, paths2 = (_messages(b, "/smallobstacle/path") for b in (bag, replay))
    for stamp, path in paths.items():
        a = [(p.pose.position.x, p.pose.position.y) for p in path.poses]
        b = [(p.pose.position.x, p.pose.position.y) for p in paths2[stamp].poses]
        assert len(a) == len(b)
        np.testing.assert_allclose(np.reshape(b, (-1, 2)), np.reshape(a, (-1, 2)), atol=1e-9)


def test_the_mounting_comes_off_a_tf_chain():
    make = rosbags_factory(TS)
    tree = TransformTree()
    # base_link -> camera_link 0.1 m ahead, 1.0 m up, pitched 10 deg down; then the
    # optical frame's fixed rotation (REP 103: z forward, x right, y down)
    link = mounting_transform(1.0, 10.0)
    from scipy.spatial.transform import Rotation

    body = Rotation.from_euler("y", 10.0, degrees=True).as_quat()
    optical = Rotation.from_euler("y", 10.0, degrees=True).inv() * Rotation.from_quat(link[1])
    tree.add(tf_message([("base_link", "camera_link", (0.1, 0.0, 1.0), body),
                         ("camera_link", "camera_optical", (0.0, 0.0, 0.0),
                          optical.as_quat())], 5, make))
    m = tree.lookup("base_link", "camera_optical")
    mounting = mounting_of(m)
    assert mounting.height_m == pytest.approx(1.0) and mounting.pitch_deg == pytest.approx(10.0)
    np.testing.assert_allclose(mounting.offset, [0.1, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(m[:3, 3], [0.1, 0.0, 1.0])
    # the optical axis points ahead and down, its x axis to the robot's right
    np.testing.assert_allclose(m[:3, 2], [math.cos(math.radians(10)), 0,
                                          -math.sin(math.radians(10))], atol=1e-12)
    np.testing.assert_allclose(m[:3, 0], [0, -1, 0], atol=1e-12)
    assert tree.lookup("odom", "camera_optical") is None
    assert mounting_of(tree.lookup("base_link", "camera_link")).pitch_deg == pytest.approx(-80.0)


def test_odometry_that_jumps_clears_runs_memory(recording, tmp_path, caplog, capsys):
    """A bag whose odometry restarts from the origin half-way (a reset): the memory is
    cleared, said once, counted in the summary's driving."""
    def jump(topic: str, t: int, raw):
        if topic == "/odom" and t >= 1_000_000_000 + 5_000_000_000:
            msg = TS.deserialize_cdr(raw, "nav_msgs/msg/Odometry")
            msg.pose.pose.position.x -= 2.0
            raw = TS.serialize_cdr(msg, "nav_msgs/msg/Odometry")
        return raw

    jumped = _rewritten(recording[0], tmp_path / "jumped", jump)
    caplog.set_level(logging.WARNING)
    assert main(["run", "--source", str(jumped), "--segmenter", "range", "--out",
                 str(tmp_path / "run"), "--no-images", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["driving"]["jumps"] == 1 and summary["driving"]["frames"] == 53
    assert caplog.text.count("the odometry jumped") == 1


def test_frames_without_a_pose_plan_without_the_memory_counted(recording, tmp_path, capsys,
                                                                caplog):
    """Odometry missing for 1 s (TF or the driver dropped out): those frames are
    commanded without the memory, said once and counted; the rest drive as before."""
    start, end = 1_000_000_000 + 3_000_000_000, 1_000_000_000 + 4_000_000_000
    gap = _rewritten(recording[0], tmp_path / "gap", lambda topic, t, raw: None if (
        topic in ("/odom", "/tf") and start <= t < end) else raw)
    caplog.set_level(logging.WARNING)
    assert main(["run", "--source", str(gap), "--segmenter", "range", "--out",
                 str(tmp_path / "run"), "--no-images", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["driving"]["unposed"] == 4 and summary["driving"]["frames"] == 53
    assert caplog.text.count("no odometry pose within 0.2 s") == 1
    records = [json.loads(x) for x in (tmp_path / "run" / "plans.jsonl").read_text()
               .splitlines()]
    assert [r["frame"] for r in records if r["odometry"] is None] == [12, 13, 14, 15]
    assert all("command" in r for r in records)


def test_a_missing_odometry_topic_is_one_line(recording):
    with pytest.raises(InputError, match="no odometry topic '/wheel_odom'.*/odom"):
        RosBag(recording[0], odom_topic="/wheel_odom")


def test_the_node_replays_the_recording_to_simulates_commands(recording):
    """The ROS 2 node's work (StreamPlanner, without rclpy) fed the recording's messages
    as `ros2 bag play` would: camera info, /tf_static (the mounting), /odom, then each
    colour / depth pair; with simulate's driver (camera_driver at 4 Hz, the goal along
    the odometry frame's +x) its Twist is the command simulate drove, to 1e-9."""
    from smallobstacle.config import load_config, planning_config, postprocess_config
    from smallobstacle.geometry.ground import GroundModel
    from smallobstacle.geometry.poses import PoseHistory
    from smallobstacle.pipeline import Pipeline
    from smallobstacle.planning.backhalf import BackHalf
    from smallobstacle.planning.control import GuardedDriver, camera_driver
    from smallobstacle.ros2.node import StreamPlanner
    from smallobstacle.segmenters.range import RangeSegmenter

    bag = recording[0]
    cfg = load_config("compact")
    pipeline = Pipeline(RangeSegmenter(), BackHalf(postprocess_config(cfg),
                                                   planning_config(cfg)))
    first = next(iter(RosBag(bag)))
    ground = GroundModel(first.intrinsics, 1.2, 15.0)
    driver = GuardedDriver(camera_driver(ground, first.width, first.height))
    node = StreamPlanner(pipeline, rosbags_factory(TS), overlay=False, cloud=False,
                         odometry=PoseHistory(), driver=driver, goal_yaw=0.0)
    by_stamp: dict[int, dict[str, object]] = {}
    with AnyReader([bag], default_typestore=TS) as reader:
        for c, t, raw in reader.messages():
            by_stamp.setdefault(t, {})[c.topic] = reader.deserialize(raw, c.msgtype)
    commands = []
    for _, msgs in sorted(by_stamp.items()):
        node.camera_info(msgs["/camera/color/camera_info"])
        if "/tf_static" in msgs:
            node.tf_static(msgs["/tf_static"])
        node.odom(msgs["/odom"])
        out = node.step(msgs["/camera/color/image_raw"],
                        msgs["/camera/aligned_depth_to_color/image_raw"])
        commands.append((out["cmd_vel"].linear.x, out["cmd_vel"].angular.z))
    recorded = [(m["/smallobstacle/cmd_vel"].linear.x, m["/smallobstacle/cmd_vel"].angular.z)
                for _, m in sorted(by_stamp.items())]
    assert node.stops == 0 and node.unposed == 0 and len(commands) == 53
    np.testing.assert_allclose(commands, recorded, atol=1e-9)
    assert node.driver.guarded == 20


@pytest.mark.parametrize("camera_hz", [15.0, 5.0])
def test_run_steps_the_driver_at_the_control_rate_at_any_camera_rate(recording, tmp_path,
                                                                     capsys, camera_hz):
    """The recording restamped as a camera at 15 Hz and at 5 Hz (the same 53 frames and
    poses, 1/15 s or 1/5 s apart): the driver steps about duration x 4 times (the 4 Hz
    control rate), not once per frame, and each record between two steps carries the last
    step's command."""
    bag = _restamped(recording[0], tmp_path / "restamped", 4.0 / camera_hz)
    summary, records = _run_summary(bag, tmp_path / "run", capsys)
    duration_s = 52 / camera_hz
    commands = [tuple(r["command"]) for r in records]
    changes = sum(a != b for a, b in zip(commands, commands[1:], strict=False))
    assert len(commands) == 53 and 0 < changes <= duration_s * 4.0
    driving = summary["driving"]
    assert driving["frames"] == 53 and driving["jumps"] == 0 and driving["unposed"] == 0
    assert abs(driving["steps"] - duration_s * 4.0) <= 1.0
    assert changes < driving["steps"]  # a command changes only at a step


def test_a_one_second_gap_in_the_frames_at_driving_speed_is_no_jump(recording, tmp_path,
                                                                   capsys):
    """The camera drops out for 1 s (frames 47-50) while the robot drives on at its 0.5 m/s:
    the poses of frames 46 and 51, 1.25 s apart, lie farther apart than the 0.5 m floor
    of a jump, yet they are no reset (a robot at walking speed covers that)."""
    start, end = BAG_START_NS + 47 * 250_000_000, BAG_START_NS + 51 * 250_000_000
    gap = _rewritten(recording[0], tmp_path / "gap", lambda topic, t, raw: None if (
        topic.startswith("/camera/") and start <= t < end) else raw)
    poses = np.array(recording[3]["trajectory"])
    assert np.hypot(*(poses[51, :2] - poses[46, :2])) == pytest.approx(0.625, abs=1e-3)
    summary, records = _run_summary(gap, tmp_path / "run", capsys)
    assert summary["driving"]["frames"] == 49 and summary["driving"]["jumps"] == 0
