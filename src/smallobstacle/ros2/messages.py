"""Plans as ROS 2 messages: ``nav_msgs/Path``, ``geometry_msgs/Twist``, ``sensor_msgs/Image``,
and the detections as ``sensor_msgs/PointCloud2`` for a Nav2 costmap.

The same numbers feed two message libraries: ``rosbags``' type store (``run --out-bag``,
the tests) and ``rclpy``'s generated classes (:mod:`smallobstacle.ros2.node`). A
*factory* ``make(type_name, **fields)`` builds one message of either
(:func:`rosbags_factory`, the node's own).

* **Path** (``/smallobstacle/path``): ``plan.path_m`` in the robot frame (REP 103, x
  forward, y left; ``frame_id`` ``base_link`` by default), one ``PoseStamped`` per path
  point at z = 0 up to the first point above the horizon (NaN), each facing the next
  point (yaw about z); stamped like the input frame. Empty when the plan has no metric
  path (mounting unknown) or no path (blocked, stop).
* **Twist** (``/smallobstacle/cmd_vel``), from :func:`twist_command` with a
  :class:`TwistRule`:

  - ``stop``: zero;
  - a metric path (``reached``; ``oscillating`` at half speed): pure pursuit on its
    first steps: the look-ahead point ``(x, y)`` is the first path point at least
    ``lookahead_m`` from the robot (else the last one); forward speed ``speed_mps``,
    yaw rate ``v * 2 y / (x^2 + y^2)`` (the arc through the robot and that point);
    a turn faster than ``max_yaw_rate`` slows ``v`` and ``w`` together, so the robot
    stays on that arc (the driver's own rule,
    :func:`smallobstacle.planning.control.pursuit_command`);
  - otherwise (``blocked``, or no metric path): no forward speed, turning in place
    by ``rotate_deg`` over ``rotate_time_s`` (the paper's recovery; zero when
    ``rotate_deg`` is 0).
* **Image** (``/smallobstacle/overlay``): the overlay as ``rgb8``, stamped like the input.
* **A robot's recording** (``PlanBagWriter(sensors=True)``, ``simulate --out-bag``):
  :data:`SENSOR_TOPICS`, a RealSense's colour (``rgb8``) and aligned depth (``32FC1``)
  with their ``CameraInfo`` in ``camera_color_optical_frame``, ``nav_msgs/Odometry`` on
  ``/odom`` and ``odom`` → ``base_link`` on ``/tf``, and the mounting ``base_link`` →
  ``camera_color_optical_frame`` on ``/tf_static`` (once, offered transient local and
  reliable as a static broadcaster does, :func:`latched_qos`, so ``ros2 bag play``
  latches it for a node that starts listening later); what the robot was commanded on
  ``/smallobstacle/cmd_vel`` beside its plans.
* **PointCloud2** (``/smallobstacle/obstacles``, marking, and ``/smallobstacle/free``,
  clearing): the points of :func:`smallobstacle.geometry.cloud.obstacle_cloud` in the
  robot frame, fields ``x, y, z`` float32 (12 bytes a point, little-endian, one row,
  dense), stamped like the input; only when the frame's mounting is known. README shows
  the Nav2 obstacle-layer block that reads them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smallobstacle.frame import Frame, InputError
from smallobstacle.planning.apf import Plan, metric_path
from smallobstacle.planning.control import keep_arc, pursuit_command

ROBOT_FRAME = "base_link"
CAMERA_FRAME = "camera"
TOPICS = {"path": "/smallobstacle/path", "cmd_vel": "/smallobstacle/cmd_vel",
          "overlay": "/smallobstacle/overlay", "obstacles": "/smallobstacle/obstacles",
          "free": "/smallobstacle/free"}
TYPES = {"path": "nav_msgs/msg/Path", "cmd_vel": "geometry_msgs/msg/Twist",
         "overlay": "sensor_msgs/msg/Image", "obstacles": "sensor_msgs/msg/PointCloud2",
         "free": "sensor_msgs/msg/PointCloud2"}
FLOAT32 = 7  # sensor_msgs/PointField.FLOAT32
# A robot's recording (simulate --out-bag): a RealSense's topics, odometry and TF; the
# node's default topics, so a bag replayed with `ros2 bag play` drives the node as is.
ODOM_FRAME = "odom"
OPTICAL_FRAME = "camera_color_optical_frame"
SENSOR_TOPICS = {"rgb": "/camera/color/image_raw",
                 "depth": "/camera/aligned_depth_to_color/image_raw",
                 "info": "/camera/color/camera_info", "odom": "/odom", "tf": "/tf",
                 "tf_static": "/tf_static"}
SENSOR_TYPES = {"rgb": "sensor_msgs/msg/Image", "depth": "sensor_msgs/msg/Image",
                "info": "sensor_msgs/msg/CameraInfo", "odom": "nav_msgs/msg/Odometry",
                "tf": "tf2_msgs/msg/TFMessage", "tf_static": "tf2_msgs/msg/TFMessage"}

Factory = Callable[..., object]  # make(type_name, **fields) -> message


@dataclass(frozen=True)
class TwistRule:
    """How a plan becomes a velocity command (module docstring): forward speed (m/s),
    pure-pursuit look-ahead (m), the time a recovery turn takes (s), the largest yaw
    rate (rad/s)."""

    speed_mps: float = 0.3
    lookahead_m: float = 0.5
    rotate_time_s: float = 1.0
    max_yaw_rate: float = 1.0

    def __post_init__(self) -> None:
        for name in ("speed_mps", "lookahead_m", "rotate_time_s", "max_yaw_rate"):
            if not getattr(self, name) > 0:
                raise InputError(f"twist rule: {name} must be positive, got "
                                 f"{getattr(self, name)}")


def path_poses(plan: Plan) -> np.ndarray:
    """``(N, 3)`` float64 ``(x, y, yaw)`` of the Path's poses: each point facing the next
    one (the last facing like the one before; a single point faces forward)."""
    xy = metric_path(plan)
    if len(xy) == 0:
        return np.zeros((0, 3))
    d = np.diff(xy, axis=0)
    yaw = np.arctan2(d[:, 1], d[:, 0]) if len(d) else np.zeros(0)
    yaw = np.concatenate([yaw, yaw[-1:] if len(yaw) else [0.0]])
    return np.column_stack([xy, yaw])


def twist_command(plan: Plan, rule: TwistRule | None = None) -> tuple[float, float]:
    """``(forward speed m/s, yaw rate rad/s, positive = left)`` for ``plan`` (module
    docstring; the pursuit is the driver's, :func:`~smallobstacle.planning.control.
    pursuit_command`)."""
    rule = rule or TwistRule()
    if plan.status == "stop":
        return 0.0, 0.0
    xy = metric_path(plan)
    if plan.status in ("reached", "oscillating") and len(xy) >= 2:
        v = rule.speed_mps * (0.5 if plan.status == "oscillating" else 1.0)
        return pursuit_command(xy, rule.lookahead_m, v, rule.max_yaw_rate)
    w = math.radians(plan.rotate_deg) / rule.rotate_time_s
    return keep_arc(0.0, w, rule.max_yaw_rate)


def frame_stamp_ns(frame: Frame) -> int:
    """The input frame's stamp in nanoseconds (``extras["stamp_ns"]`` from a bag or a
    camera, else ``timestamp`` seconds)."""
    stamp = frame.extras.get("stamp_ns")
    return int(stamp) if stamp is not None else int(round(frame.timestamp * 1e9))


def rosbags_factory(typestore=None) -> Factory:
    """A factory building ``rosbags`` message objects (ROS 2 Humble type store by default)."""
    if typestore is None:
        from rosbags.typesys import Stores, get_typestore

        typestore = get_typestore(Stores.ROS2_HUMBLE)

    def make(type_name: str, **fields):
        return typestore.types[type_name](**fields)

    return make


def _header(make: Factory, stamp_ns: int, frame_id: str):
    stamp = make("builtin_interfaces/msg/Time", sec=int(stamp_ns // 1_000_000_000),
                 nanosec=int(stamp_ns % 1_000_000_000))
    return make("std_msgs/msg/Header", stamp=stamp, frame_id=frame_id)


def path_message(plan: Plan, stamp_ns: int, make: Factory | None = None,
                 frame_id: str = ROBOT_FRAME):
    """``nav_msgs/msg/Path`` of ``plan`` (module docstring)."""
    make = make or rosbags_factory()
    poses = []
    for x, y, yaw in path_poses(plan):
        poses.append(make("geometry_msgs/msg/PoseStamped",
                          header=_header(make, stamp_ns, frame_id),
                          pose=_planar_pose(make, x, y, yaw)))
    return make("nav_msgs/msg/Path", header=_header(make, stamp_ns, frame_id), poses=poses)


def twist_message(plan: Plan, rule: TwistRule | None = None, make: Factory | None = None):
    """``geometry_msgs/msg/Twist`` of ``plan`` by :func:`twist_command`."""
    return velocity_message(*twist_command(plan, rule), make)


def velocity_message(v: float, w: float, make: Factory | None = None):
    """``geometry_msgs/msg/Twist``: forward ``v`` m/s, yaw rate ``w`` rad/s (left > 0)."""
    make = make or rosbags_factory()
    return make("geometry_msgs/msg/Twist",
                linear=make("geometry_msgs/msg/Vector3", x=v, y=0.0, z=0.0),
                angular=make("geometry_msgs/msg/Vector3", x=0.0, y=0.0, z=w))


def image_message(rgb: np.ndarray, stamp_ns: int, make: Factory | None = None,
                  frame_id: str = CAMERA_FRAME):
    """``sensor_msgs/msg/Image`` ``rgb8`` of an ``(H, W, 3)`` uint8 RGB image."""
    make = make or rosbags_factory()
    h, w = rgb.shape[:2]
    return make("sensor_msgs/msg/Image", header=_header(make, stamp_ns, frame_id), height=h,
                width=w, encoding="rgb8", is_bigendian=0, step=3 * w,
                data=np.ascontiguousarray(rgb, np.uint8).reshape(-1))


def depth_message(depth: np.ndarray, stamp_ns: int, make: Factory | None = None,
                  frame_id: str = OPTICAL_FRAME):
    """``sensor_msgs/msg/Image`` ``32FC1`` (metres, REP 118; 0 = no reading) of an
    ``(H, W)`` depth image: the floats exactly as they are."""
    make = make or rosbags_factory()
    h, w = depth.shape
    data = np.ascontiguousarray(depth, "<f4").view(np.uint8).reshape(-1)
    return make("sensor_msgs/msg/Image", header=_header(make, stamp_ns, frame_id), height=h,
                width=w, encoding="32FC1", is_bigendian=0, step=4 * w, data=data)


def camera_info_message(intrinsics, width: int, height: int, stamp_ns: int,
                        make: Factory | None = None, frame_id: str = OPTICAL_FRAME):
    """``sensor_msgs/msg/CameraInfo`` of a pinhole camera without distortion."""
    make = make or rosbags_factory()
    k = intrinsics
    roi = make("sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0,
               width=0, do_rectify=False)
    return make("sensor_msgs/msg/CameraInfo", header=_header(make, stamp_ns, frame_id),
                height=int(height), width=int(width), distortion_model="plumb_bob",
                d=np.zeros(5), k=np.array([k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1], float),
                r=np.eye(3).reshape(-1),
                p=np.array([k.fx, 0, k.cx, 0, 0, k.fy, k.cy, 0, 0, 0, 1, 0], float),
                binning_x=0, binning_y=0, roi=roi)


def _quaternion(make: Factory, xyzw):
    x, y, z, w = (float(v) for v in xyzw)
    return make("geometry_msgs/msg/Quaternion", x=x, y=y, z=z, w=w)


def _yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)


def _planar_pose(make: Factory, x: float, y: float, yaw: float):
    """``geometry_msgs/msg/Pose`` at ``(x, y, 0)`` facing ``yaw`` about z."""
    return make("geometry_msgs/msg/Pose",
                position=make("geometry_msgs/msg/Point", x=float(x), y=float(y), z=0.0),
                orientation=_quaternion(make, _yaw_quaternion(yaw)))


def odometry_message(pose, command: tuple[float, float], stamp_ns: int,
                     make: Factory | None = None, odom_frame: str = ODOM_FRAME,
                     robot_frame: str = ROBOT_FRAME):
    """``nav_msgs/msg/Odometry``: ``pose`` ``(x, y, yaw)`` in ``odom_frame``, the twist
    ``command`` ``(v, w)`` in ``robot_frame`` (covariances zero: exact, as simulated)."""
    make = make or rosbags_factory()
    v, w = (float(c) for c in command)
    vector = "geometry_msgs/msg/Vector3"
    pose_msg = _planar_pose(make, *pose)
    twist = make("geometry_msgs/msg/Twist", linear=make(vector, x=v, y=0.0, z=0.0),
                 angular=make(vector, x=0.0, y=0.0, z=w))
    return make("nav_msgs/msg/Odometry", header=_header(make, stamp_ns, odom_frame),
                child_frame_id=robot_frame,
                pose=make("geometry_msgs/msg/PoseWithCovariance", pose=pose_msg,
                          covariance=np.zeros(36)),
                twist=make("geometry_msgs/msg/TwistWithCovariance", twist=twist,
                           covariance=np.zeros(36)))


def tf_message(transforms, stamp_ns: int, make: Factory | None = None):
    """``tf2_msgs/msg/TFMessage`` of ``(parent, child, translation xyz, quaternion xyzw)``
    transforms."""
    make = make or rosbags_factory()
    out = []
    for parent, child, (tx, ty, tz), q in transforms:
        transform = make("geometry_msgs/msg/Transform",
                         translation=make("geometry_msgs/msg/Vector3", x=float(tx),
                                          y=float(ty), z=float(tz)),
                         rotation=_quaternion(make, q))
        out.append(make("geometry_msgs/msg/TransformStamped",
                        header=_header(make, stamp_ns, parent), child_frame_id=child,
                        transform=transform))
    return make("tf2_msgs/msg/TFMessage", transforms=out)


def cloud_message(points: np.ndarray, stamp_ns: int, make: Factory | None = None,
                  frame_id: str = ROBOT_FRAME):
    """``sensor_msgs/msg/PointCloud2`` of ``points`` ``(P, 3)`` metres ``(x, y, z)`` in
    ``frame_id`` (module docstring)."""
    make = make or rosbags_factory()
    xyz = np.ascontiguousarray(points, "<f4").reshape(-1, 3)
    fields = [make("sensor_msgs/msg/PointField", name=name, offset=4 * i, datatype=FLOAT32,
                   count=1) for i, name in enumerate("xyz")]
    return make("sensor_msgs/msg/PointCloud2", header=_header(make, stamp_ns, frame_id),
                height=1, width=len(xyz), fields=fields, is_bigendian=False, point_step=12,
                row_step=12 * len(xyz), data=xyz.view(np.uint8).reshape(-1), is_dense=True)


def cloud_points(msg) -> np.ndarray:
    """The ``(P, 3)`` float32 ``(x, y, z)`` of a PointCloud2 whose ``x, y, z`` fields are
    float32 (any offsets and point step, rows ``row_step`` bytes apart, either byte
    order): what a costmap reads."""
    offsets = {f.name: int(f.offset) for f in msg.fields if int(f.datatype) == FLOAT32}
    if not {"x", "y", "z"} <= set(offsets):
        raise InputError("PointCloud2: expected float32 fields x, y and z")
    h, w = int(msg.height), int(msg.width)
    step, row_step = int(msg.point_step), int(msg.row_step)
    if w * step > row_step or len(msg.data) < h * row_step:
        raise InputError(f"PointCloud2: {h} rows of {w} points of {step} bytes do not fit "
                         f"row_step {row_step} and {len(msg.data)} bytes of data")
    order = ">" if msg.is_bigendian else "<"
    point = np.dtype({"names": ["x", "y", "z"], "formats": [order + "f4"] * 3,
                      "offsets": [offsets[k] for k in "xyz"], "itemsize": step})
    rows = np.frombuffer(bytes(msg.data), np.uint8)[:h * row_step].reshape(h, row_step)
    packed = np.ascontiguousarray(rows[:, :w * step]).view(point).reshape(-1)
    return np.stack([packed[k] for k in "xyz"], axis=1).astype(np.float32)


def latched_qos():
    """The QoS ``/tf_static`` is offered with (``tf2_ros.StaticTransformBroadcaster``'s):
    reliable, transient local, keep last 1. ``ros2 bag play`` republishes a topic with the
    QoS its bag recorded, and a node subscribing to ``/tf_static`` transient local (as
    every TF listener does) gets nothing from a volatile publisher, so the mounting,
    written once, would never arrive. A ``rosbags`` ``Qos``."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    unset = QosTime(0, 0)  # RMW_DURATION_UNSPECIFIED
    return Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE,
               QosDurability.TRANSIENT_LOCAL, unset, unset, QosLiveliness.AUTOMATIC, unset,
               False)


class PlanBagWriter:
    """Writes plans as a ROS 2 bag (folder ``path``, must not exist): per frame a Path, a
    Twist and, when given, the overlay Image and the costmap clouds, on :data:`TOPICS`;
    with ``sensors`` also what a robot's camera, odometry and TF publish
    (:data:`SENSOR_TOPICS`, :meth:`write_sensors`), so the bag is a recording ``run
    --source`` and the node read. A context manager."""

    def __init__(self, path: str | Path, rule: TwistRule | None = None,
                 robot_frame: str = ROBOT_FRAME, camera_frame: str = CAMERA_FRAME,
                 sensors: bool = False) -> None:
        from rosbags.rosbag2 import Writer
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        if self.path.exists():
            raise InputError(f"--out-bag {self.path}: already exists (a bag is written to a "
                             "new folder)")
        self.typestore = get_typestore(Stores.ROS2_HUMBLE)
        self.make = rosbags_factory(self.typestore)
        self.rule, self.robot_frame, self.camera_frame = rule, robot_frame, camera_frame
        self.sensors = bool(sensors)
        if self.sensors:
            self.camera_frame = OPTICAL_FRAME
        self.writer = Writer(self.path, version=9)
        self.connections: dict = {}
        self.count = 0
        self._static = False

    def __enter__(self) -> PlanBagWriter:
        try:
            self.writer.open()
        except Exception as e:
            raise InputError(f"--out-bag {self.path}: cannot write: {e}") from None
        topics = [(k, t, TYPES[k]) for k, t in TOPICS.items()]
        if self.sensors:
            topics += [(k, t, SENSOR_TYPES[k]) for k, t in SENSOR_TOPICS.items()]
        for key, topic, msgtype in topics:
            qos = [latched_qos()] if key == "tf_static" else []
            self.connections[key] = self.writer.add_connection(
                topic, msgtype, typestore=self.typestore, offered_qos_profiles=qos)
        return self

    def __exit__(self, *exc) -> None:
        self.writer.close()

    def _write(self, key: str, msg, stamp_ns: int) -> None:
        msgtype = TYPES.get(key) or SENSOR_TYPES[key]
        self.writer.write(self.connections[key], int(stamp_ns),
                          self.typestore.serialize_cdr(msg, msgtype))

    def write(self, plan: Plan, stamp_ns: int, overlay: np.ndarray | None = None,
              cloud=None, command: tuple[float, float] | None = None,
              path: Plan | None = None) -> None:
        """One frame's messages, stamped (header and bag time) ``stamp_ns``; ``cloud`` a
        :class:`~smallobstacle.geometry.cloud.Cloud` (robot frame) or None; ``command``
        the ``(v, w)`` the robot was given (default: the plan's Twist rule); ``path`` the
        plan whose ``path_m`` the Path publishes (default ``plan``; in ``base_link``:
        :func:`smallobstacle.pipeline.robot_path`)."""
        make = self.make
        messages = {"path": path_message(plan if path is None else path, stamp_ns, make,
                                         self.robot_frame),
                    "cmd_vel": (twist_message(plan, self.rule, make) if command is None
                                else velocity_message(*command, make))}
        if overlay is not None:
            messages["overlay"] = image_message(overlay, stamp_ns, make, self.camera_frame)
        if cloud is not None:
            for key in ("obstacles", "free"):
                messages[key] = cloud_message(getattr(cloud, key), stamp_ns, make,
                                              self.robot_frame)
        for key, msg in messages.items():
            self._write(key, msg, stamp_ns)
        self.count += 1

    def write_sensors(self, frame: Frame, pose, command: tuple[float, float],
                      stamp_ns: int) -> None:
        """What the robot's sensors published for ``frame``: ``/tf_static`` once (the
        mounting, :func:`~smallobstacle.geometry.transforms.mounting_transform`), ``/tf``
        and ``/odom`` at ``pose`` ``(x, y, yaw)`` driving ``command`` ``(v, w)``, the
        camera info, colour (``rgb8``) and depth (``32FC1``), all stamped ``stamp_ns``."""
        from smallobstacle.geometry.transforms import mounting_transform

        make = self.make
        if not self._static:
            mount = mounting_transform(frame.camera_height_m, frame.camera_pitch_deg)
            self._write("tf_static", tf_message(
                [(self.robot_frame, OPTICAL_FRAME, *mount)], stamp_ns, make), stamp_ns)
            self._static = True
        x, y, yaw = (float(v) for v in pose)
        self._write("tf", tf_message([(ODOM_FRAME, self.robot_frame, (x, y, 0.0),
                                       _yaw_quaternion(yaw))], stamp_ns, make), stamp_ns)
        self._write("odom", odometry_message(pose, command, stamp_ns, make,
                                             robot_frame=self.robot_frame), stamp_ns)
        self._write("info", camera_info_message(frame.intrinsics, frame.width, frame.height,
                                                stamp_ns, make), stamp_ns)
        self._write("rgb", image_message(frame.rgb, stamp_ns, make, OPTICAL_FRAME), stamp_ns)
        self._write("depth", depth_message(frame.depth, stamp_ns, make), stamp_ns)
