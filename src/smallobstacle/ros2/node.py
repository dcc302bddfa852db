"""``smallobstacle-ros2``: the pipeline as a ROS 2 node.

Subscribes to a colour and a depth ``sensor_msgs/Image`` (matched by stamp with
``message_filters.ApproximateTimeSynchronizer``, ``--max-time-diff`` seconds apart) and a
``sensor_msgs/CameraInfo`` (the intrinsics; until one arrives, ``--fx ...`` or the TUM
defaults), runs the pipeline on each pair, and publishes, stamped like the colour image:

* ``/smallobstacle/path``: ``nav_msgs/Path`` in ``--robot-frame`` (``base_link``),
* ``/smallobstacle/cmd_vel``: ``geometry_msgs/Twist`` (the rule in
  :mod:`smallobstacle.ros2.messages`),
* ``/smallobstacle/overlay``: ``sensor_msgs/Image`` ``rgb8`` (unless ``--no-overlay``),
* ``/smallobstacle/obstacles`` and ``/smallobstacle/free``: ``sensor_msgs/PointCloud2``
  in ``--robot-frame``, the marking and clearing points of a Nav2 costmap source
  (:mod:`smallobstacle.geometry.cloud`; README's Nav2 block), when the mounting is known
  (given or estimated); a cloud nobody subscribes to is not built.

The mounting comes from ``--camera-height-m`` / ``--camera-pitch-deg``, else the TF
tree (``/tf_static`` and ``/tf`` at the image's stamp: the transform ``--robot-frame`` →
the colour image's optical frame, found from its ``frame_id`` by REP 103's names;
:mod:`smallobstacle.sources.ros_frames`), else the ground-plane tracker estimates it
from the depth. The tree's camera offset (the camera's ground point in
``--robot-frame``) carries the plan's Path and the clouds into ``--robot-frame`` and
places the memory's points: a camera 0.3 m ahead of ``base_link`` publishes its path
and points 0.3 m ahead. A pair that cannot be decoded or
segmented publishes a ``stop`` plan (zero Twist, empty Path) and the node goes on.

**Obstacle memory** (as ``simulate``'s): with odometry (``--odometry topic``, a
``nav_msgs/Odometry`` on ``--odom-topic``, the default; or ``--odometry tf``, the
``--odom-frame`` → ``--robot-frame`` transforms on ``/tf``) the node keeps what it saw in
:class:`~smallobstacle.planning.memory.ObstacleMemory` (odometry frame) and commands
the robot with :class:`~smallobstacle.planning.control.Driver`: the plan's command, then
the memory's guard, which turns a motion that would touch a remembered obstacle (one the
camera no longer shows, 1.5 m ahead and nearer) into a detour, a turn or a stop. The
driver steps once every ``1 / --control-hz`` seconds (4 Hz, as ``run``'s) of the frames'
stamps, whatever the camera's rate, and the frames between get the last step's command
(:mod:`smallobstacle.planning.stream_driver`). A step
with no pose within 0.2 s plans without the memory (counted, said once); odometry that
jumps (a reset: farther than 0.5 m plus 2 m/s times the time since the last pose, or back
in time) clears the memory, with a warning (:mod:`smallobstacle.geometry.poses`).
``--odometry none``, or no odometry arriving: the plan's Twist rule alone.

``rclpy`` is not on PyPI: it comes with a ROS 2 installation (``source
/opt/ros/<distro>/setup.bash``, then ``pip install smallobstacle`` in that
environment). Without it, ``smallobstacle-ros2`` exits with a one-line error (code 2).
:class:`StreamPlanner` holds the node's work without ``rclpy`` (messages in, messages
out), so it is tested with ``rosbags`` messages.

Example::

    smallobstacle-ros2 --rgb-topic /camera/color/image_raw \\
        --depth-topic /camera/aligned_depth_to_color/image_raw \\
        --info-topic /camera/color/camera_info --model model.safetensors \\
        --ros-args -r __ns:=/robot

The network is the shipped model unless ``--model FILE`` (or ``--config C --weights W``)
names another, as for every command; ROS's own arguments follow ``--ros-args``.
"""

from __future__ import annotations

import argparse
import array
import importlib
import logging
import math
import sys

import numpy as np

from smallobstacle.frame import Frame, InputError
from smallobstacle.planning.control import CONTROL_HZ
from smallobstacle.ros2.messages import (
    CAMERA_FRAME,
    ROBOT_FRAME,
    TOPICS,
    Factory,
    TwistRule,
    cloud_message,
    image_message,
    path_message,
    twist_message,
    velocity_message,
)
from smallobstacle.segmenters.from_args import (
    add_backend_argument,
    add_network_arguments,
    network_segmenter,
)
from smallobstacle.sources.ros_frames import stamp_ns_of

log = logging.getLogger(__name__)

TF_HISTORY = 500  # /tf transforms kept per edge (10 s at 50 Hz) for lookups at a stamp

RCLPY_HINT = ("rclpy is not importable: run smallobstacle-ros2 inside a ROS 2 environment "
              "(source /opt/ros/<distro>/setup.bash); rclpy is not on PyPI")


def rclpy_factory() -> Factory:
    """A factory building ``rclpy`` message objects (``nav_msgs/msg/Path`` →
    ``nav_msgs.msg.Path``); numpy arrays become ``array('B')`` byte arrays."""
    def make(type_name: str, **fields):
        package, _, name = type_name.split("/")
        cls = getattr(importlib.import_module(f"{package}.msg"), name)
        for key, value in fields.items():
            if isinstance(value, np.ndarray):
                fields[key] = array.array("B", value.tobytes())
        return cls(**fields)

    return make


class StreamPlanner:
    """The node's work, without ``rclpy``: camera info and image messages in, the plan's
    messages out (a dict ``{"path", "cmd_vel", "overlay"}`` of ``make``'s messages).

    Args:
        pipeline: the :class:`~smallobstacle.pipeline.Pipeline` to run.
        make: the message factory of the outputs.
        camera: the user's camera flags (intrinsics until a CameraInfo arrives, mounting).
        rule, robot_frame, camera_frame, overlay: as the outputs need.
        cloud: publish the costmap clouds (a bool, or a callable asked every frame).
        odometry: a :class:`~smallobstacle.geometry.poses.PoseHistory` fed by
            :meth:`odom` / :meth:`tf`, with ``driver`` the
            :class:`~smallobstacle.planning.control.GuardedDriver` (module docstring: the
            obstacle memory); None: no memory, the Twist rule alone.
        goal_yaw: the goal's direction in the odometry frame (rad): recovery turns and
            detours stay within the driver's heading limit of it; None: no limit.
    """

    def __init__(self, pipeline, make: Factory, camera=None, rule: TwistRule | None = None,
                 robot_frame: str = ROBOT_FRAME, camera_frame: str = CAMERA_FRAME,
                 overlay: bool = True, cloud=True, odometry=None, driver=None,
                 goal_yaw: float | None = None) -> None:
        from smallobstacle.geometry.camera import CameraFlags, CameraGeometry
        from smallobstacle.geometry.transforms import TransformTree
        from smallobstacle.sources.ros_frames import CameraFrames

        self.pipeline, self.make = pipeline, make
        self.camera = camera or CameraFlags()
        self.geometry = CameraGeometry(self.camera)
        self.rule, self.robot_frame, self.camera_frame = rule, robot_frame, camera_frame
        self.overlay = overlay
        self.cloud = cloud  # bool, or a callable saying whether anyone subscribes now
        self.odometry, self.driver, self.goal_yaw = odometry, driver, goal_yaw
        # /tf_static and /tf (the last TF_HISTORY transforms of each edge): the mounting
        self.camera_frames = CameraFrames("smallobstacle-ros2", self.camera, robot_frame,
                                          TransformTree(size=TF_HISTORY))
        self.tree = self.camera_frames.tree
        if (odometry is None) != (driver is None):
            raise InputError("StreamPlanner: odometry and driver come together")
        self.drive = None  # the driver over the stream: one step every driver.dt seconds
        if driver is not None:
            from smallobstacle.planning.stream_driver import StreamDriver

            self.drive = StreamDriver(1.0 / driver.driver.dt, odometry, driver,
                                      goal_yaw=goal_yaw, who="smallobstacle-ros2")
        self.frames = 0
        self.stops = 0

    def odom(self, msg) -> None:
        """Take a ``nav_msgs/Odometry`` (its pose, the odometry frame)."""
        from smallobstacle.sources.ros_frames import odometry_pose

        self._pose(*odometry_pose(msg))

    def tf(self, msg, parent: str | None = "odom") -> None:
        """Take a ``tf2_msgs/TFMessage`` from ``/tf``: every transform into the tree (the
        mounting, by stamp) and its ``parent`` → robot-frame transforms as poses (None:
        none). Transforms with a zero or non-finite quaternion are skipped and counted
        (``tree.skipped``, one warning)."""
        from smallobstacle.sources.ros_frames import tf_poses

        self.tree.add(msg)
        for pose in tf_poses(msg, parent, self.robot_frame) if parent is not None else ():
            self._pose(*pose)

    def tf_static(self, msg) -> None:
        """Take a ``tf2_msgs/TFMessage`` from ``/tf_static`` (the camera's mounting, fixed)."""
        self.tree.add(msg, static=True)

    def _pose(self, stamp_ns: int, x: float, y: float, yaw: float) -> None:
        if self.drive is not None:  # a jump clears the memory, with a warning
            self.drive.pose(stamp_ns, x, y, yaw)

    @property
    def unposed(self) -> int:
        """Driver steps planned without the memory: no pose near their frame's stamp."""
        return 0 if self.drive is None else self.drive.unposed

    @property
    def memory(self):
        """The driver's :class:`~smallobstacle.planning.memory.ObstacleMemory` (None until
        the first posed frame with a mounting, or without odometry)."""
        return None if self.driver is None else self.driver.memory

    def _command(self, frame: Frame, result, stamp_ns: int) -> tuple[float, float]:
        """The driver's ``(v, w)`` for this frame (a step every ``driver.dt`` seconds of
        the stamps, the last step's command between), guarded by the memory when posed
        (:class:`~smallobstacle.planning.stream_driver.StreamDriver`: base_link's pose
        nearest the stamp, composed with the frame's camera offset)."""
        from smallobstacle.pipeline import ground_model

        return self.drive.command(frame, result.plan, result.seg.road, ground_model(frame),
                                  stamp_ns, self.drive.at(stamp_ns))

    @property
    def info(self):
        """The latest calibrated ``CameraInfo``'s ``(intrinsics, width, height)``, or None."""
        return self.camera_frames.info

    def camera_info(self, msg) -> None:
        """Keep the latest calibrated ``CameraInfo``'s intrinsics."""
        from smallobstacle.sources.rosbag import camera_info_intrinsics

        info = camera_info_intrinsics(msg)
        if info is not None:
            self.camera_frames.info = info

    def frame(self, colour_msg, depth_msg, colour_type: str = "sensor_msgs/msg/Image",
              depth_type: str = "sensor_msgs/msg/Image") -> Frame:
        """The :class:`Frame` of one colour / depth pair (decoded and built as the bag
        reader does: :class:`~smallobstacle.sources.ros_frames.CameraFrames`)."""
        from smallobstacle.sources.rosbag import decode_colour, decode_depth

        rgb, depth = decode_colour(colour_msg, colour_type), decode_depth(depth_msg, depth_type)
        return self.camera_frames.frame(rgb, depth, stamp_ns_of(colour_msg),
                                        colour_msg.header.frame_id, f"ros2/{self.frames:06d}")

    def step(self, colour_msg, depth_msg, colour_type: str = "sensor_msgs/msg/Image",
             depth_type: str = "sensor_msgs/msg/Image") -> dict:
        """Plan on one pair; a pair that fails yields a ``stop`` plan (logged, counted)."""
        from smallobstacle.pipeline import costmap_cloud, robot_path
        from smallobstacle.planning.apf import stop_plan
        from smallobstacle.viz import draw_overlay

        stamp_ns = stamp_ns_of(colour_msg)
        self.frames += 1
        image = cloud = command = frame = None
        try:
            frame = self.geometry.mount(self.frame(colour_msg, depth_msg, colour_type,
                                                   depth_type))
            if self.odometry is not None:  # base_link's pose: the motion flow's (Eq. 1)
                pose = self.drive.at(stamp_ns)
                if pose is not None:
                    frame.extras["odometry"] = [float(v) for v in pose]
            result = self.pipeline.step(frame)
            plan = result.plan
            if self.overlay:
                image = draw_overlay(frame.rgb, result.refined_road, plan)
            if self.cloud() if callable(self.cloud) else self.cloud:
                cloud = costmap_cloud(frame, result)
            if self.odometry is not None:
                command = self._command(frame, result, stamp_ns)
        except Exception as e:  # one bad pair never stops the node
            self.stops += 1
            log.warning("smallobstacle-ros2: frame %d: stop: %s: %s", self.frames,
                        type(e).__name__, e)
            plan = stop_plan()
        path = plan if frame is None else robot_path(frame, plan)  # the camera's offset
        out = {"path": path_message(path, stamp_ns, self.make, self.robot_frame),
               "cmd_vel": (twist_message(plan, self.rule, self.make) if command is None
                           else velocity_message(*command, self.make))}
        if image is not None:
            out["overlay"] = image_message(image, stamp_ns, self.make, self.camera_frame)
        if cloud is not None:
            for key in ("obstacles", "free"):
                out[key] = cloud_message(getattr(cloud, key), stamp_ns, self.make,
                                         self.robot_frame)
        return out


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="smallobstacle-ros2", description=__doc__.split("\n")[0])
    p.add_argument("--rgb-topic", default="/camera/color/image_raw")
    p.add_argument("--depth-topic", default="/camera/aligned_depth_to_color/image_raw")
    p.add_argument("--info-topic", default="/camera/color/camera_info")
    add_network_arguments(p)  # --model (default: the shipped model), --config, --weights
    add_backend_argument(p)  # as run's: --backend onnxruntime --precision int8 --onnx-dir DIR
    p.add_argument("--segmenter", choices=("network",), default="network")
    p.add_argument("--max-time-diff", type=float, default=0.02, metavar="S")
    p.add_argument("--robot-frame", default=ROBOT_FRAME)
    p.add_argument("--odometry", choices=("topic", "tf", "none"), default="topic",
                   help="the obstacle memory's poses: a nav_msgs/Odometry topic (default), "
                        "the TF tree (--odom-frame -> --robot-frame on /tf), or none")
    p.add_argument("--odom-topic", default="/odom")
    p.add_argument("--odom-frame", default="odom")
    p.add_argument("--robot-length-m", type=float, default=0.5,
                   help="the footprint's length for the memory's guard (its width is the "
                        "config's planning.robot_width_m)")
    p.add_argument("--control-hz", type=float, default=CONTROL_HZ,
                   help="with odometry: the driver's control rate, steps per second of the "
                        "frames' stamps, the command held between (default: %(default)s, "
                        "as run's)")
    p.add_argument("--goal-yaw-deg", type=float, default=None,
                   help="the goal's direction in the odometry frame: recovery turns and "
                        "detours stay within 90 deg of it (default: no limit)")
    p.add_argument("--no-overlay", action="store_true")
    for flag in ("--fx", "--fy", "--cx", "--cy", "--camera-height-m", "--camera-pitch-deg"):
        p.add_argument(flag, type=float, default=None)
    return p


def main(argv: list[str] | None = None) -> int:
    """The ``smallobstacle-ros2`` console script: our options, then ROS's after
    ``--ros-args`` (an option of ours misspelt is an error, not passed on to ROS)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    cut = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    args, ros_args = parser().parse_args(argv[:cut]), argv[cut:]
    try:
        import message_filters
        import rclpy
        from rclpy.node import Node
        from sensor_msgs.msg import CameraInfo, Image
    except ImportError:
        print(f"smallobstacle-ros2: error: {RCLPY_HINT}", file=sys.stderr)
        return 2
    try:
        planner = _planner(args)
    except InputError as e:
        print(f"smallobstacle-ros2: error: {e}", file=sys.stderr)
        return 2
    rclpy.init(args=ros_args)
    node = Node("smallobstacle")
    publishers = {key: node.create_publisher(_msg_class(key), topic, 10)
                  for key, topic in TOPICS.items()}
    planner.cloud = lambda: any(publishers[k].get_subscription_count() > 0
                                for k in ("obstacles", "free"))

    def on_pair(colour, depth) -> None:
        for key, msg in planner.step(colour, depth).items():
            publishers[key].publish(msg)

    node.create_subscription(CameraInfo, args.info_topic, planner.camera_info, 10)
    if args.odometry == "topic":
        from nav_msgs.msg import Odometry

        node.create_subscription(Odometry, args.odom_topic, planner.odom, 50)
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from tf2_msgs.msg import TFMessage

    latched = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(TFMessage, "/tf_static", planner.tf_static, latched)
    node.create_subscription(TFMessage, "/tf",  # the mounting, and with --odometry tf poses
                             lambda msg: planner.tf(msg, args.odom_frame
                                                    if args.odometry == "tf" else None), 50)
    subs = [message_filters.Subscriber(node, Image, t) for t in (args.rgb_topic,
                                                                  args.depth_topic)]
    sync = message_filters.ApproximateTimeSynchronizer(subs, 10, args.max_time_diff)
    sync.registerCallback(on_pair)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _msg_class(key: str):
    from smallobstacle.ros2.messages import TYPES

    package, _, name = TYPES[key].split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def _planner(args: argparse.Namespace) -> StreamPlanner:
    from smallobstacle.config import planning_config, postprocess_config
    from smallobstacle.geometry.camera import CameraFlags
    from smallobstacle.pipeline import Pipeline
    from smallobstacle.planning.backhalf import BackHalf

    if not args.control_hz > 0:
        raise InputError(f"--control-hz must be positive, got {args.control_hz}")
    segmenter = network_segmenter(args, backend=args.backend)  # the shipped model by default
    cfg = segmenter.config
    camera = CameraFlags(args.fx, args.fy, args.cx, args.cy, args.camera_height_m,
                         args.camera_pitch_deg)
    plan_cfg = planning_config(cfg)
    pipeline = Pipeline(segmenter, BackHalf(postprocess_config(cfg), plan_cfg))
    odometry = driver = None
    if args.odometry != "none":
        odometry, driver = memory_driver(plan_cfg, args.robot_length_m,
                                         control_hz=args.control_hz)
    goal_yaw = None if args.goal_yaw_deg is None else math.radians(args.goal_yaw_deg)
    return StreamPlanner(pipeline, rclpy_factory(), camera, robot_frame=args.robot_frame,
                         overlay=not args.no_overlay, odometry=odometry, driver=driver,
                         goal_yaw=goal_yaw)


def memory_driver(plan_cfg, robot_length_m: float = 0.5, rule: TwistRule | None = None,
                  control_hz: float | None = None):
    """The node's ``(PoseHistory, GuardedDriver)``: the robot ``robot_length_m`` x
    ``planning.robot_width_m``, the Twist rule's speed, yaw-rate limit and look-ahead,
    ``planning.rotate_deg``; one driver step every ``1 / control_hz`` seconds of the
    frames' stamps (:class:`StreamPlanner` steps it at that rate and holds the command
    between), the recovery turn within the step; ``control_hz`` None: one step per the
    rule's ``rotate_time_s``."""
    from smallobstacle.geometry.poses import PoseHistory
    from smallobstacle.planning.control import Driver, GuardedDriver, Robot

    rule = rule or TwistRule()
    robot = Robot(length_m=robot_length_m, width_m=plan_cfg.robot_width_m,
                  max_speed_mps=rule.speed_mps, max_yaw_rate=rule.max_yaw_rate)
    dt = rule.rotate_time_s if control_hz is None else 1.0 / control_hz
    return PoseHistory(), GuardedDriver(Driver(robot, dt, rule.lookahead_m,
                                               rotate_deg=plan_cfg.rotate_deg))


if __name__ == "__main__":
    sys.exit(main())
