"""The robot's pose over time and its camera's mounting, from ``nav_msgs/Odometry`` and the
TF tree: what ``run`` reads from a bag and the ROS 2 node from its subscriptions.

* :class:`PoseHistory` keeps the last poses ``(x, y, yaw)`` (metres, radians, the
  odometry frame) with their stamps and answers the pose at a camera frame's stamp: the
  nearest one within ``max_age_s``, else None (the frame then plans without the memory,
  and the caller counts it). A pose that lies more than ``jump_m`` from the one before,
  or a stamp earlier than the last one, is a **jump** (odometry reset, a bag replayed
  from the start): :meth:`PoseHistory.add` says so, the history restarts from that
  pose, and the caller clears its memory (what it remembered is in a frame that no
  longer exists).
* :func:`odometry_pose` / :func:`tf_poses` decode a message into ``(stamp_ns, x, y,
  yaw)`` (planar: z, roll and pitch are dropped).
* :class:`TransformTree` keeps ``/tf_static`` (and ``/tf``) transforms and composes a
  chain ``parent`` → ... → ``child`` (:mod:`scipy.spatial.transform`);
  :func:`mounting_of` reads the camera's height and pitch off the transform from the
  robot frame (REP 103, origin on the ground under the camera) to the camera's optical
  frame (REP 103's ``_optical_frame``: z forward, x right, y down):
  height = the optical origin's z, pitch = the optical axis's angle below the
  horizontal (positive looking down), as ``--camera-height-m`` / ``--camera-pitch-deg``.
  :func:`mounting_transform` is the inverse (what ``simulate --out-bag`` writes).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from smallobstacle.frame import InputError

Pose = tuple[float, float, float]


class PoseHistory:
    """Stamped odometry-frame poses (module docstring); ``size`` of them are kept."""

    def __init__(self, max_age_s: float = 0.2, jump_m: float = 0.5, size: int = 200) -> None:
        if not (max_age_s > 0 and jump_m > 0 and size >= 1):
            raise InputError(f"odometry: need max_age_s > 0, jump_m > 0 and size >= 1, got "
                             f"{max_age_s}, {jump_m}, {size}")
        self.max_age_ns, self.jump_m = int(max_age_s * 1e9), float(jump_m)
        self.poses: deque[tuple[int, Pose]] = deque(maxlen=int(size))
        self.jumps = 0

    def reset(self) -> None:
        """Forget the poses (a new stream); the jumps stay counted."""
        self.poses.clear()

    def add(self, stamp_ns: int, x: float, y: float, yaw: float) -> bool:
        """Take one pose; True when it is a jump (the history restarts from it)."""
        jump = False
        if self.poses:
            last_ns, (lx, ly, _) = self.poses[-1]
            jump = stamp_ns < last_ns or math.hypot(x - lx, y - ly) > self.jump_m
        if jump:
            self.reset()
            self.jumps += 1
        self.poses.append((int(stamp_ns), (float(x), float(y), float(yaw))))
        return jump

    def at(self, stamp_ns: int) -> Pose | None:
        """The pose nearest ``stamp_ns`` if within ``max_age_s`` of it, else None."""
        if not self.poses:
            return None
        t, pose = min(self.poses, key=lambda item: abs(item[0] - stamp_ns))
        return pose if abs(t - stamp_ns) <= self.max_age_ns else None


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


def _frame(name: str) -> str:
    return name.lstrip("/")


def tf_poses(msg, parent: str, child: str) -> list[tuple[int, float, float, float]]:
    """``(stamp_ns, x, y, yaw)`` of each transform ``parent`` → ``child`` in a
    ``tf2_msgs/TFMessage`` (direct transforms only, leading ``/`` ignored)."""
    out = []
    for t in msg.transforms:
        if (_frame(t.header.frame_id), _frame(t.child_frame_id)) == (_frame(parent),
                                                                      _frame(child)):
            tr = t.transform
            out.append((stamp_ns_of(t), float(tr.translation.x), float(tr.translation.y),
                        yaw_of(tr.rotation)))
    return out


def _matrix(translation, quaternion_xyzw) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(np.asarray(quaternion_xyzw, np.float64)).as_matrix()
    m[:3, 3] = np.asarray(translation, np.float64)
    return m


class TransformTree:
    """The latest transform of each ``parent`` → ``child`` edge of a TF tree, as ``(4, 4)``
    float64 matrices taking child coordinates to parent ones."""

    def __init__(self) -> None:
        self.parent: dict[str, tuple[str, np.ndarray]] = {}  # child -> (parent, matrix)

    def add(self, msg) -> None:
        """Take the transforms of a ``tf2_msgs/TFMessage``."""
        for t in msg.transforms:
            tr, q = t.transform.translation, t.transform.rotation
            self.parent[_frame(t.child_frame_id)] = (
                _frame(t.header.frame_id),
                _matrix((tr.x, tr.y, tr.z), (q.x, q.y, q.z, q.w)))

    def lookup(self, parent: str, child: str) -> np.ndarray | None:
        """The ``(4, 4)`` transform ``parent`` → ``child`` (child coordinates to parent
        ones) through the tree, or None when ``child`` does not hang below ``parent``."""
        parent, frame, m = _frame(parent), _frame(child), np.eye(4)
        for _ in range(len(self.parent) + 1):
            if frame == parent:
                return m
            if frame not in self.parent:
                return None
            frame, edge = self.parent[frame]
            m = edge @ m
        return None


# the optical frame's axes (x right, y down, z forward) in the camera body frame (REP 103)
_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def mounting_of(robot_to_optical: np.ndarray) -> tuple[float, float]:
    """``(camera height m, pitch deg, positive looking down)`` of the ``(4, 4)`` transform
    from the robot frame to the camera's optical frame (module docstring)."""
    axis = robot_to_optical[:3, 2]  # the optical axis in the robot frame
    pitch = math.degrees(math.asin(float(np.clip(-axis[2] / np.linalg.norm(axis), -1, 1))))
    return float(robot_to_optical[2, 3]), pitch


def mounting_transform(height_m: float, pitch_deg: float) -> tuple[tuple, tuple]:
    """``(translation xyz, quaternion xyzw)`` from the robot frame to an optical frame
    ``height_m`` above its origin, pitched ``pitch_deg`` down (:func:`mounting_of`'s
    inverse)."""
    from scipy.spatial.transform import Rotation

    rotation = Rotation.from_euler("y", pitch_deg, degrees=True).as_matrix() @ _OPTICAL
    q = Rotation.from_matrix(rotation).as_quat()
    return (0.0, 0.0, float(height_m)), tuple(float(v) for v in q)
