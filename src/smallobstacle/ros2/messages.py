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
    yaw rate ``v * 2 y / (x^2 + y^2)`` (the arc through the robot and that point),
    clipped to ``max_yaw_rate``;
  - otherwise (``blocked``, or no metric path): no forward speed, turning in place
    by ``rotate_deg`` over ``rotate_time_s`` (the paper's recovery; zero when
    ``rotate_deg`` is 0).
* **Image** (``/smallobstacle/overlay``): the overlay as ``rgb8``, stamped like the input.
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

ROBOT_FRAME = "base_link"
CAMERA_FRAME = "camera"
TOPICS = {"path": "/smallobstacle/path", "cmd_vel": "/smallobstacle/cmd_vel",
          "overlay": "/smallobstacle/overlay", "obstacles": "/smallobstacle/obstacles",
          "free": "/smallobstacle/free"}
TYPES = {"path": "nav_msgs/msg/Path", "cmd_vel": "geometry_msgs/msg/Twist",
         "overlay": "sensor_msgs/msg/Image", "obstacles": "sensor_msgs/msg/PointCloud2",
         "free": "sensor_msgs/msg/PointCloud2"}
FLOAT32 = 7  # sensor_msgs/PointField.FLOAT32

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
    docstring)."""
    rule = rule or TwistRule()
    if plan.status == "stop":
        return 0.0, 0.0
    xy = metric_path(plan)
    if plan.status in ("reached", "oscillating") and len(xy) >= 2:
        reach = np.hypot(xy[:, 0], xy[:, 1])
        ahead = np.nonzero(reach >= rule.lookahead_m)[0]
        x, y = xy[ahead[0]] if len(ahead) else xy[-1]
        v = rule.speed_mps * (0.5 if plan.status == "oscillating" else 1.0)
        curvature = 2.0 * y / max(x * x + y * y, 1e-9)
        return v, float(np.clip(v * curvature, -rule.max_yaw_rate, rule.max_yaw_rate))
    w = math.radians(plan.rotate_deg) / rule.rotate_time_s
    return 0.0, float(np.clip(w, -rule.max_yaw_rate, rule.max_yaw_rate))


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
        pose = make("geometry_msgs/msg/Pose",
                    position=make("geometry_msgs/msg/Point", x=float(x), y=float(y), z=0.0),
                    orientation=make("geometry_msgs/msg/Quaternion", x=0.0, y=0.0,
                                     z=math.sin(yaw / 2), w=math.cos(yaw / 2)))
        poses.append(make("geometry_msgs/msg/PoseStamped",
                          header=_header(make, stamp_ns, frame_id), pose=pose))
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
    float32 (any offsets and point step, either byte order): what a costmap reads."""
    offsets = {f.name: int(f.offset) for f in msg.fields if int(f.datatype) == FLOAT32}
    if not {"x", "y", "z"} <= set(offsets):
        raise InputError("PointCloud2: expected float32 fields x, y and z")
    n, step = int(msg.width) * int(msg.height), int(msg.point_step)
    raw = np.frombuffer(bytes(msg.data), np.uint8)[:n * step].reshape(n, step)
    dtype = np.dtype(">f4" if msg.is_bigendian else "<f4")
    return np.stack([raw[:, offsets[k]:offsets[k] + 4].copy().view(dtype)[:, 0]
                     for k in "xyz"], axis=1).astype(np.float32)


def yaw_of(q) -> float:
    """The yaw (rad, about z) of a ``geometry_msgs/Quaternion``."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def stamp_ns_of(msg) -> int:
    """A stamped message's ``header.stamp`` in nanoseconds."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def odometry_pose(msg) -> tuple[int, float, float, float]:
    """``(stamp_ns, x, y, yaw)`` of a ``nav_msgs/Odometry`` (its pose in its own frame)."""
    p = msg.pose.pose
    return stamp_ns_of(msg), float(p.position.x), float(p.position.y), yaw_of(p.orientation)


def tf_poses(msg, parent: str, child: str) -> list[tuple[int, float, float, float]]:
    """``(stamp_ns, x, y, yaw)`` of each transform ``parent`` → ``child`` in a
    ``tf2_msgs/TFMessage`` (direct transforms only, leading ``/`` ignored)."""
    out = []
    for t in msg.transforms:
        if (t.header.frame_id.lstrip("/"), t.child_frame_id.lstrip("/")) == (
                parent.lstrip("/"), child.lstrip("/")):
            tr = t.transform
            out.append((stamp_ns_of(t), float(tr.translation.x), float(tr.translation.y),
                        yaw_of(tr.rotation)))
    return out


class PlanBagWriter:
    """Writes plans as a ROS 2 bag (folder ``path``, must not exist): per frame a Path, a
    Twist and, when given, the overlay Image and the costmap clouds, on :data:`TOPICS`.
    A context manager."""

    def __init__(self, path: str | Path, rule: TwistRule | None = None,
                 robot_frame: str = ROBOT_FRAME, camera_frame: str = CAMERA_FRAME) -> None:
        from rosbags.rosbag2 import Writer
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        if self.path.exists():
            raise InputError(f"--out-bag {self.path}: already exists (a bag is written to a "
                             "new folder)")
        self.typestore = get_typestore(Stores.ROS2_HUMBLE)
        self.make = rosbags_factory(self.typestore)
        self.rule, self.robot_frame, self.camera_frame = rule, robot_frame, camera_frame
        self.writer = Writer(self.path, version=9)
        self.connections: dict = {}
        self.count = 0

    def __enter__(self) -> PlanBagWriter:
        try:
            self.writer.open()
        except Exception as e:
            raise InputError(f"--out-bag {self.path}: cannot write: {e}") from None
        for key, topic in TOPICS.items():
            self.connections[key] = self.writer.add_connection(topic, TYPES[key],
                                                               typestore=self.typestore)
        return self

    def __exit__(self, *exc) -> None:
        self.writer.close()

    def write(self, plan: Plan, stamp_ns: int, overlay: np.ndarray | None = None,
              cloud=None) -> None:
        """One frame's messages, stamped (header and bag time) ``stamp_ns``; ``cloud`` a
        :class:`~smallobstacle.geometry.cloud.Cloud` (robot frame) or None."""
        messages = {"path": path_message(plan, stamp_ns, self.make, self.robot_frame),
                    "cmd_vel": twist_message(plan, self.rule, self.make)}
        if overlay is not None:
            messages["overlay"] = image_message(overlay, stamp_ns, self.make,
                                                self.camera_frame)
        if cloud is not None:
            for key in ("obstacles", "free"):
                messages[key] = cloud_message(getattr(cloud, key), stamp_ns, self.make,
                                              self.robot_frame)
        for key, msg in messages.items():
            self.writer.write(self.connections[key], int(stamp_ns),
                              self.typestore.serialize_cdr(msg, TYPES[key]))
        self.count += 1
