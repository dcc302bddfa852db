"""A ROS camera's messages as :class:`Frame`\\ s and a robot's messages as poses: what the
bag reader (:mod:`smallobstacle.sources.rosbag`) and the ROS 2 node
(:mod:`smallobstacle.ros2.node`) share, one rule for both.

:class:`CameraFrames` builds each frame from the decoded colour and depth images:

* the colour image resized to the depth image's size when they differ (notice once);
* the intrinsics: the latest calibrated ``CameraInfo`` (``info``), scaled to the image,
  else the ``--fx ...`` flags, else the TUM defaults
  (:func:`~smallobstacle.geometry.camera.resolve_intrinsics`, notice once);
* the mounting off the TF tree (``tree``) at the frame's stamp,
  :func:`~smallobstacle.geometry.transforms.camera_mounting`: ``camera_height_m`` /
  ``camera_pitch_deg`` and ``extras["camera_offset"]`` ``[x, y, yaw]`` (the camera's
  ground point in ``robot_frame``; :func:`~smallobstacle.geometry.poses.camera_offset`).
  Which optical frame gave it is logged once per ``frame_id``; a mounting the tree gives
  but that is refused (optical axis not forward, height not positive) is one warning per
  ``frame_id`` naming the frame and what was expected, and the frame carries none.

The user's ``--camera-height-m`` / ``--camera-pitch-deg`` win over the tree's values:
:meth:`CameraGeometry.mount <smallobstacle.geometry.camera.CameraGeometry.mount>`
applies them to the frame, per value, as for every source (flags > source > ground-plane
estimate); the tree's offset stays.

:func:`stamp_ns_of`, :func:`odometry_pose` and :func:`tf_poses` read the stamps and
planar poses ``(stamp_ns, x, y, yaw)`` of ``nav_msgs/Odometry`` and ``tf2_msgs/TFMessage``
messages (z, roll and pitch dropped).
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

from smallobstacle.frame import CameraIntrinsics, Frame
from smallobstacle.geometry.camera import CameraFlags, intrinsics_notice, resolve_intrinsics
from smallobstacle.geometry.transforms import (
    TransformTree,
    camera_mounting,
    frame_name,
    valid_transform,
    yaw_of,
)

log = logging.getLogger(__name__)


def stamp_ns_of(msg) -> int:
    """A stamped message's ``header.stamp`` in nanoseconds."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def odometry_pose(msg) -> tuple[int, float, float, float]:
    """``(stamp_ns, x, y, yaw)`` of a ``nav_msgs/Odometry`` (its pose in its own frame)."""
    p = msg.pose.pose
    return stamp_ns_of(msg), float(p.position.x), float(p.position.y), yaw_of(p.orientation)


def tf_poses(msg, parent: str, child: str) -> list[tuple[int, float, float, float]]:
    """``(stamp_ns, x, y, yaw)`` of each transform ``parent`` → ``child`` in a
    ``tf2_msgs/TFMessage`` (direct transforms only, leading ``/`` ignored; a transform
    that is not finite or has a zero quaternion is left out, as the tree does)."""
    out = []
    for t in msg.transforms:
        if (frame_name(t.header.frame_id), frame_name(t.child_frame_id)) == (
                frame_name(parent), frame_name(child)):
            tr, q = t.transform.translation, t.transform.rotation
            if valid_transform((tr.x, tr.y, tr.z), (q.x, q.y, q.z, q.w)):
                out.append((stamp_ns_of(t), float(tr.x), float(tr.y), yaw_of(q)))
    return out


class CameraFrames:
    """Frames of one ROS camera stream (module docstring).

    Args:
        name: the stream's name in notices.
        camera: the user's camera flags (intrinsics when ``info`` has none).
        robot_frame: the TF frame the mounting is read in (``base_link``).
        tree: the TF tree (the caller feeds it); a new empty one by default.
    """

    def __init__(self, name: str, camera: CameraFlags | None = None,
                 robot_frame: str = "base_link", tree: TransformTree | None = None) -> None:
        self.name, self.camera, self.robot_frame = name, camera, robot_frame
        self.tree = TransformTree() if tree is None else tree
        self.info: tuple[CameraIntrinsics, int, int] | None = None  # a CameraInfo's
        self._noticed = False
        self._mountings: set[str] = set()  # frame ids whose mounting was told

    def mounting(self, frame_id: str, stamp_ns: int | None = None):
        """The :class:`~smallobstacle.geometry.transforms.Mounting` of the camera
        ``frame_id`` at ``stamp_ns``, or None (told once per frame id)."""
        mounting, how = camera_mounting(self.tree, self.robot_frame, frame_id, stamp_ns)
        if how and frame_id not in self._mountings:
            self._mountings.add(frame_id)
            if mounting is None:
                log.warning("%s: camera mounting from TF refused: %s -> %s; the flags or "
                            "the ground-plane estimate are used", self.name,
                            frame_name(self.robot_frame), how)
            else:
                log.warning("%s: camera mounting from TF %s -> %s: %.3f m, pitch %.2f deg, "
                            "ground point (%.3f, %.3f) m, yaw %.1f deg", self.name,
                            frame_name(self.robot_frame), how, mounting.height_m,
                            mounting.pitch_deg, mounting.offset[0], mounting.offset[1],
                            np.degrees(mounting.offset[2]))
        return mounting

    def frame(self, rgb: np.ndarray, depth: np.ndarray, stamp_ns: int, frame_id: str,
              name: str, extras: dict | None = None) -> Frame:
        """The :class:`Frame` of a decoded colour ``(H', W', 3)`` uint8 and depth ``(H, W)``
        float32 metres pair stamped ``stamp_ns`` in the camera frame ``frame_id``;
        ``extras`` go with it (``stamp_ns`` always)."""
        h, w = depth.shape
        if rgb.shape[:2] != (h, w):
            if not self._noticed:
                log.warning("%s: colour %dx%d resized to the depth image's %dx%d (are they "
                            "registered?)", self.name, rgb.shape[1], rgb.shape[0], w, h)
            rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
        found = None
        if self.info is not None:
            found, iw, ih = self.info
            if (iw, ih) != (w, h) and iw > 0 and ih > 0:
                found = found.scaled(w / iw, h / ih)
        intrinsics, origin = resolve_intrinsics(found, self.camera, w, h)
        if not self._noticed:
            intrinsics_notice(self.name, origin, intrinsics, self.camera)
            self._noticed = True
        extras = {"stamp_ns": stamp_ns, **(extras or {})}
        mounting = self.mounting(frame_id, stamp_ns)
        height = pitch = None
        if mounting is not None:
            height, pitch = mounting.height_m, mounting.pitch_deg
            extras["camera_offset"] = [float(v) for v in mounting.offset]
        return Frame(rgb, depth, intrinsics, timestamp=stamp_ns * 1e-9, name=name,
                     camera_height_m=height, camera_pitch_deg=pitch, extras=extras)
