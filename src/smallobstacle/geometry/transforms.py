"""Rigid transforms of a robot's TF tree and the camera's mounting read off them.

Frames (REP 103): the robot frame (``base_link``: x forward, y left, z up), a camera's
body frame (``camera_link``: the same axes) and its optical frame (``*_optical_frame``:
z forward along the optical axis, x right, y down, as OpenCV). Matrices are ``(4, 4)``
float64 and take child coordinates to parent ones.

* :class:`TransformTree` keeps the transforms of ``/tf_static`` (fixed: the latest of
  each edge) and ``/tf`` (stamped: :meth:`TransformTree.lookup` at a stamp takes the
  latest transform of each edge at or before it, else the edge's first) and composes a
  chain ``parent`` → ... → ``child`` (:mod:`scipy.spatial.transform`). A transform whose
  rotation is not a finite, non-zero quaternion (ROS 1's default ``(0, 0, 0, 0)``) or
  whose translation is not finite is skipped and counted (``skipped``; one warning per
  tree), so one bad edge never breaks the others.
* :func:`camera_mounting` finds the camera's optical frame for an image's ``frame_id``
  (REP 103's convention: a ``frame_id`` naming a body frame, ``camera_link``, has its
  optical frame beside it in the tree as ``camera_link_optical_frame``,
  ``camera_optical_frame`` or ``camera_color_optical_frame``, the first found; without
  one, a ``*_link`` frame's optical frame is the fixed REP 103 rotation of it) and reads
  the :class:`Mounting` off the transform from the robot frame to it
  (:func:`mounting_of`); a mounting whose optical axis does not point within
  :data:`FORWARD_DEG` of the robot's x axis, or whose height is not positive, is refused
  (None and the reason).
* :func:`mounting_of`: height = the optical origin's z, pitch = the optical axis's angle
  below the horizontal (positive looking down, as ``--camera-pitch-deg``), offset = the
  pose ``(x, y, yaw)`` in the robot frame of the ground point under the camera, x along
  the optical axis's heading: the frame of :class:`~smallobstacle.geometry.ground.GroundModel`,
  in which plans and clouds are made. :func:`mounting_transform` is the inverse (what
  ``simulate --out-bag`` writes).
"""

from __future__ import annotations

import bisect
import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

log = logging.getLogger(__name__)

FORWARD_DEG = 80.0  # a mounting's optical axis lies within this of the robot's x axis
# the optical frame's axes (x right, y down, z forward) in the camera body frame (REP 103)
OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def yaw_of(q) -> float:
    """The yaw (rad, about z) of a ``geometry_msgs/Quaternion``."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def valid_transform(translation, quaternion_xyzw) -> bool:
    """Whether a transform is usable: finite, with a quaternion of non-zero norm."""
    t, q = np.asarray(translation, np.float64), np.asarray(quaternion_xyzw, np.float64)
    return bool(np.isfinite(t).all() and np.isfinite(q).all() and np.linalg.norm(q) > 1e-9)


def frame_name(name: str) -> str:
    """A TF frame id without its leading ``/`` (ROS 1 names)."""
    return name.lstrip("/")


def matrix_of(translation, quaternion_xyzw) -> np.ndarray:
    """The ``(4, 4)`` matrix of a translation ``(3,)`` and a quaternion ``(x, y, z, w)``
    (normalised by scipy)."""
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(np.asarray(quaternion_xyzw, np.float64)).as_matrix()
    m[:3, 3] = np.asarray(translation, np.float64)
    return m


class TransformTree:
    """The edges of a TF tree (module docstring); ``size``: the most ``/tf`` transforms
    kept per edge (None: all, a bag's first pass)."""

    def __init__(self, size: int | None = None) -> None:
        self.size = size
        # child -> (parent, stamps ns ascending, matrices); static edges hold one, stamp 0
        self.edges: dict[str, tuple[str, list[int], list[np.ndarray]]] = {}
        self.static: set[str] = set()
        self.skipped = 0

    def add(self, msg, static: bool = False) -> None:
        """Take the transforms of a ``tf2_msgs/TFMessage`` (``static``: from
        ``/tf_static``)."""
        for t in msg.transforms:
            tr, q = t.transform.translation, t.transform.rotation
            parent, child = frame_name(t.header.frame_id), frame_name(t.child_frame_id)
            xyz, xyzw = (tr.x, tr.y, tr.z), (q.x, q.y, q.z, q.w)
            if not valid_transform(xyz, xyzw):
                if not self.skipped:
                    log.warning("TF: transform %s -> %s skipped: rotation (%s) is not a "
                                "finite non-zero quaternion or translation (%s) not finite "
                                "(such transforms are skipped and counted)", parent, child,
                                ", ".join(f"{v:g}" for v in xyzw),
                                ", ".join(f"{v:g}" for v in xyz))
                self.skipped += 1
                continue
            m = matrix_of(xyz, xyzw)
            if static or child in self.static:
                if static:
                    self.static.add(child)
                    self.edges[child] = (parent, [0], [m])
                continue
            stamp = int(t.header.stamp.sec) * 1_000_000_000 + int(t.header.stamp.nanosec)
            edge = self.edges.get(child)
            if edge is None or edge[0] != parent:
                edge = self.edges[child] = (parent, [], [])
            k = bisect.bisect_right(edge[1], stamp)
            edge[1].insert(k, stamp)
            edge[2].insert(k, m)
            if self.size is not None and len(edge[1]) > self.size:
                del edge[1][0], edge[2][0]

    def _edge(self, child: str, stamp_ns: int | None) -> tuple[str, np.ndarray]:
        parent, stamps, matrices = self.edges[child]
        if stamp_ns is None or len(stamps) == 1:
            return parent, matrices[-1]
        return parent, matrices[max(bisect.bisect_right(stamps, stamp_ns) - 1, 0)]

    def lookup(self, parent: str, child: str, stamp_ns: int | None = None
               ) -> np.ndarray | None:
        """The ``(4, 4)`` transform ``parent`` → ``child`` (child coordinates to parent
        ones) through the tree at ``stamp_ns`` (None: the latest), or None when ``child``
        does not hang below ``parent``."""
        parent, frame, m = frame_name(parent), frame_name(child), np.eye(4)
        for _ in range(len(self.edges) + 1):
            if frame == parent:
                return m
            if frame not in self.edges:
                return None
            frame, edge = self._edge(frame, stamp_ns)
            m = edge @ m
        return None


@dataclass(frozen=True)
class Mounting:
    """The camera on the robot: ``height_m`` above the robot frame's ground, pitched
    ``pitch_deg`` down, and ``offset`` ``(x m, y m, yaw rad)``: the pose in the robot
    frame of the ground point under the camera facing the optical axis's heading (the
    frame plans and clouds are made in; module docstring)."""

    height_m: float
    pitch_deg: float
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


def mounting_of(robot_to_optical: np.ndarray) -> Mounting:
    """The :class:`Mounting` of the ``(4, 4)`` transform from the robot frame to the
    camera's optical frame (module docstring)."""
    axis = robot_to_optical[:3, 2] / np.linalg.norm(robot_to_optical[:3, 2])  # optical axis
    pitch = math.degrees(math.asin(float(np.clip(-axis[2], -1, 1))))
    yaw = math.atan2(float(axis[1]), float(axis[0])) if np.hypot(axis[0], axis[1]) > 1e-12 \
        else 0.0
    x, y, z = (float(v) for v in robot_to_optical[:3, 3])
    return Mounting(z, pitch, (x, y, yaw))


def mounting_transform(height_m: float, pitch_deg: float,
                       offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
                       ) -> tuple[tuple, tuple]:
    """``(translation xyz, quaternion xyzw)`` from the robot frame to an optical frame
    ``height_m`` above the ground point ``offset`` ``(x, y, yaw)``, pitched ``pitch_deg``
    down (:func:`mounting_of`'s inverse)."""
    x, y, yaw = (float(v) for v in offset)
    rotation = (Rotation.from_euler("z", yaw).as_matrix()
                @ Rotation.from_euler("y", pitch_deg, degrees=True).as_matrix() @ OPTICAL)
    q = Rotation.from_matrix(rotation).as_quat()
    return (x, y, float(height_m)), tuple(float(v) for v in q)


def optical_candidates(frame_id: str) -> list[str]:
    """The optical frames REP 103's naming puts beside a body frame ``frame_id``
    (``camera_link`` → ``camera_link_optical_frame``, ``camera_optical_frame``,
    ``camera_color_optical_frame``); none for a frame already named optical."""
    name = frame_name(frame_id)
    if "optical" in name:
        return []
    stem = name[:-len("_link")] if name.endswith("_link") else name
    return list(dict.fromkeys([f"{name}_optical_frame", f"{stem}_optical_frame",
                               f"{stem}_color_optical_frame"]))


def camera_mounting(tree: TransformTree, robot_frame: str, frame_id: str,
                    stamp_ns: int | None = None) -> tuple[Mounting | None, str]:
    """The mounting of the camera whose images are stamped ``frame_id``, at ``stamp_ns``
    (module docstring), and how it was found: the optical frame used, or why there is
    none (``""``: ``frame_id`` is not below ``robot_frame`` in the tree)."""
    name = frame_name(frame_id)
    if not name:
        return None, ""
    found = name
    m = None
    for candidate in optical_candidates(name):
        m = tree.lookup(robot_frame, candidate, stamp_ns)
        if m is not None:
            found = candidate
            break
    if m is None:
        m = tree.lookup(robot_frame, name, stamp_ns)
        if m is None:
            return None, ""
        if name.endswith("_link"):  # a body frame: its optical frame by REP 103's rotation
            m = m.copy()
            m[:3, :3] = m[:3, :3] @ OPTICAL
            found = f"{name} (a body frame: x forward, z up, turned to its optical axes)"
    mounting = mounting_of(m)
    axis = m[:3, 2] / np.linalg.norm(m[:3, 2])
    off = math.degrees(math.acos(float(np.clip(axis[0], -1, 1))))
    if not off < FORWARD_DEG:
        return None, (f"{found}: its optical axis (z) points {off:.0f} deg from "
                      f"{frame_name(robot_frame)}'s x axis, expected within {FORWARD_DEG:.0f} "
                      f"deg (forward; an optical frame has z forward, x right, y down)")
    if not (math.isfinite(mounting.height_m) and mounting.height_m > 0):
        return None, (f"{found}: {mounting.height_m:.3f} m above {frame_name(robot_frame)}, "
                      f"expected a positive height")
    return mounting, found
