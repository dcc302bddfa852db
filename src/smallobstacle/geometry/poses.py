"""Planar robot poses ``(x, y, yaw)`` (metres, radians) over time, and their composition.

* :class:`PoseHistory` keeps stamped odometry-frame poses and answers the pose at a
  camera frame's stamp: the nearest one within ``max_age_s``, else None (the frame then
  plans without the memory, and the caller counts it). Fed message by message
  (:meth:`PoseHistory.add`, the node and ``run``'s driver), a pose farther from the one
  before than ``jump_m`` plus ``max_speed_mps`` times the time between them (no robot
  drives faster: a camera frame 1 s after the last at walking speed is no jump), or a
  stamp earlier than the last one, is a **jump** (odometry reset, a bag replayed from
  the start): ``add`` says so, the history restarts from that
  pose, and the caller clears its memory (what it remembered is in a frame that no
  longer exists). :meth:`PoseHistory.recorded` holds a whole recording's poses (a bag's
  first pass) by stamp, none dropped.
* :func:`compose_pose`: a pose given relative to another (the camera's ground point
  relative to ``base_link``, :class:`~smallobstacle.geometry.transforms.Mounting`'s
  ``offset``) in that one's parent frame; :func:`transform_points` the same for points.
  :func:`camera_offset` reads a frame's offset (``extras["camera_offset"]``, set by the
  readers of a robot's TF tree; none: the camera's ground point is the robot frame's
  origin).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from smallobstacle.frame import Frame, InputError

Pose = tuple[float, float, float]


JUMP_M = 0.5          # a jump: a move farther than this ...
MAX_SPEED_MPS = 2.0   # ... plus this speed times the time between the two poses


def outruns(change: float, dt_s: float, floor: float, rate: float) -> bool:
    """Whether ``change`` (metres, or radians) over ``dt_s`` seconds exceeds ``floor + rate
    * dt_s``: the one jump rule of odometry (:class:`PoseHistory`) and of labels carried
    back (:mod:`smallobstacle.labelling.carry`)."""
    return change > floor + rate * dt_s


def nearest(stamps: Sequence[int], stamp_ns: int, max_age_ns: int) -> int | None:
    """The index of the stamp nearest ``stamp_ns`` in ascending ``stamps`` (the earlier on
    a tie) when within ``max_age_ns`` of it, else None."""
    k = bisect.bisect_left(stamps, stamp_ns)
    near = [j for j in (k - 1, k) if 0 <= j < len(stamps)]
    if not near:
        return None
    j = min(near, key=lambda j: abs(stamps[j] - stamp_ns))
    return j if abs(stamps[j] - stamp_ns) <= max_age_ns else None


class PoseHistory:
    """Stamped odometry-frame poses (module docstring); ``size`` of them are kept (None:
    all)."""

    def __init__(self, max_age_s: float = 0.2, jump_m: float = JUMP_M,
                 size: int | None = 200, max_speed_mps: float = MAX_SPEED_MPS) -> None:
        if not (max_age_s > 0 and jump_m > 0 and (size is None or size >= 1)
                and max_speed_mps >= 0):
            raise InputError(f"odometry: need max_age_s > 0, jump_m > 0, size >= 1 and "
                             f"max_speed_mps >= 0, got {max_age_s}, {jump_m}, {size}, "
                             f"{max_speed_mps}")
        self.max_age_ns, self.jump_m = int(max_age_s * 1e9), float(jump_m)
        self.max_speed_mps = float(max_speed_mps)
        self.stamps: deque[int] = deque(maxlen=size)
        self.poses: deque[Pose] = deque(maxlen=size)
        self.jumps = 0

    @classmethod
    def recorded(cls, poses: Sequence[tuple[int, float, float, float]],
                 max_age_s: float = 0.2) -> PoseHistory:
        """Every ``(stamp_ns, x, y, yaw)`` of a recording, by stamp (no jump test)."""
        history = cls(max_age_s, size=None)
        for stamp, x, y, yaw in sorted(poses, key=lambda p: p[0]):
            history.stamps.append(int(stamp))
            history.poses.append((float(x), float(y), float(yaw)))
        return history

    def __len__(self) -> int:
        return len(self.stamps)

    def reset(self) -> None:
        """Forget the poses (a new stream); the jumps stay counted."""
        self.stamps.clear()
        self.poses.clear()

    def add(self, stamp_ns: int, x: float, y: float, yaw: float) -> bool:
        """Take one pose; True when it is a jump (the history restarts from it)."""
        jump = False
        if self.stamps:
            lx, ly, _ = self.poses[-1]
            dt = (stamp_ns - self.stamps[-1]) * 1e-9
            jump = dt < 0 or outruns(math.hypot(x - lx, y - ly), dt, self.jump_m,
                                     self.max_speed_mps)
        if jump:
            self.reset()
            self.jumps += 1
        self.stamps.append(int(stamp_ns))
        self.poses.append((float(x), float(y), float(yaw)))
        return jump

    def at(self, stamp_ns: int) -> Pose | None:
        """The pose nearest ``stamp_ns`` if within ``max_age_s`` of it, else None."""
        j = nearest(self.stamps, int(stamp_ns), self.max_age_ns)
        return None if j is None else self.poses[j]


def compose_pose(base: Sequence[float], offset: Sequence[float]) -> Pose:
    """The pose ``offset`` ``(x, y, yaw)``, given in the frame of the pose ``base``
    ``(x, y, yaw)``, in ``base``'s parent frame (yaw wrapped to ``[-pi, pi]``)."""
    x, y, yaw = (float(v) for v in base)
    dx, dy, dyaw = (float(v) for v in offset)
    c, s = math.cos(yaw), math.sin(yaw)
    return (x + c * dx - s * dy, y + s * dx + c * dy, math.remainder(yaw + dyaw, 2 * math.pi))


def transform_points(points: np.ndarray, pose: Sequence[float]) -> np.ndarray:
    """``points`` ``(P, 2)`` or ``(P, 3)`` ``(x, y[, z])`` in the frame at ``pose``
    ``(x, y, yaw)`` of a parent frame, in the parent frame (same shape and dtype; z kept)."""
    x, y, yaw = (float(v) for v in pose)
    out = np.array(points, copy=True)
    if (x, y, yaw) == (0.0, 0.0, 0.0):
        return out
    c, s = math.cos(yaw), math.sin(yaw)
    px, py = np.asarray(points[:, 0], np.float64), np.asarray(points[:, 1], np.float64)
    out[:, 0] = x + c * px - s * py
    out[:, 1] = y + s * px + c * py
    return out


def camera_offset(frame: Frame) -> Pose:
    """The frame's camera offset (module docstring), ``(0, 0, 0)`` when it has none."""
    offset = frame.extras.get("camera_offset")
    return (0.0, 0.0, 0.0) if offset is None else tuple(float(v) for v in offset)
