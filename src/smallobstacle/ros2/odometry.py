"""The robot's pose over time, from ``nav_msgs/Odometry`` or the TF tree, for the node's
obstacle memory.

:class:`PoseHistory` keeps the last poses ``(x, y, yaw)`` (metres, radians, the odometry
frame) with their stamps and answers the pose at a camera frame's stamp: the nearest
one within ``max_age_s``, else None (the frame then plans without the memory, and the
node counts it). A pose that lies more than ``jump_m`` from the one before, or a stamp
earlier than the last one, is a **jump** (odometry reset, a bag replayed from the
start): :meth:`PoseHistory.add` says so, the history restarts from that pose, and the
node clears its memory (what it remembered is in a frame that no longer exists).
"""

from __future__ import annotations

import math
from collections import deque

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

    def add(self, stamp_ns: int, x: float, y: float, yaw: float) -> bool:
        """Take one pose; True when it is a jump (the history restarts from it)."""
        jump = False
        if self.poses:
            last_ns, (lx, ly, _) = self.poses[-1]
            jump = stamp_ns < last_ns or math.hypot(x - lx, y - ly) > self.jump_m
        if jump:
            self.poses.clear()
            self.jumps += 1
        self.poses.append((int(stamp_ns), (float(x), float(y), float(yaw))))
        return jump

    def at(self, stamp_ns: int) -> Pose | None:
        """The pose nearest ``stamp_ns`` if within ``max_age_s`` of it, else None."""
        if not self.poses:
            return None
        t, pose = min(self.poses, key=lambda item: abs(item[0] - stamp_ns))
        return pose if abs(t - stamp_ns) <= self.max_age_ns else None
