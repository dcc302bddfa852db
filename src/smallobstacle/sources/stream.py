"""What the recorded and live stream readers share: skipped frames and timestamp matching.

A stream never stops on one bad frame. A reader that cannot make a frame (a missing or
corrupt image, a colour image without a depth image close enough in time) records a
:class:`Skip` in its :class:`SkipLog`, warns once per frame, and goes on; ``run`` turns
each new skip into a ``stop`` plan record and reports the counts by reason
(``skip_log.counts``).
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from smallobstacle.geometry.camera import CameraFlags

log = logging.getLogger(__name__)

MAX_TIME_DIFF_S = 0.02  # the TUM benchmark's association limit


@dataclass(frozen=True)
class StreamOptions:
    """What the user may say about a recorded or live stream (``run`` flags): the camera
    (its intrinsics are used where the source has none), the bag topics and the
    colour-depth matching limit in seconds, and the depth units per metre of a TUM
    folder's PNGs (5000 in the benchmark; 1000 for recordings in millimetres); a bag's
    odometry (``odom_topic``: a ``nav_msgs/Odometry`` topic, default the bag's only one,
    else the ``odom_frame`` → ``robot_frame`` transforms on ``/tf``) and the robot frame
    its camera's mounting hangs below on ``/tf_static``."""

    camera: CameraFlags | None = None
    rgb_topic: str | None = None
    depth_topic: str | None = None
    info_topic: str | None = None
    max_time_diff_s: float = MAX_TIME_DIFF_S
    tum_depth_scale: float = 5000.0
    odom_topic: str | None = None
    odom_frame: str = "odom"
    robot_frame: str = "base_link"


@dataclass(frozen=True)
class Skip:
    """One frame a reader could not make: its name, a short ``reason`` (counted), details."""

    name: str
    reason: str
    detail: str = ""
    timestamp: float | None = None


@dataclass
class SkipLog:
    """The skips of one pass over a stream, in order (``clear`` at the start of a pass)."""

    source: str
    skips: list[Skip] = field(default_factory=list)

    def add(self, name: str, reason: str, detail: str = "",
            timestamp: float | None = None) -> None:
        self.skips.append(Skip(name, reason, detail, timestamp))
        log.warning("%s: skipped %s: %s%s", self.source, name, reason,
                    f" ({detail})" if detail else "")

    def clear(self) -> None:
        self.skips.clear()

    @property
    def counts(self) -> Counter[str]:
        """Skips by reason."""
        return Counter(s.reason for s in self.skips)


def associate(times_a: np.ndarray, times_b: np.ndarray,
              max_diff_s: float = MAX_TIME_DIFF_S) -> np.ndarray:
    """Match two timestamp lists one to one by nearest time, as the TUM benchmark's
    ``associate.py`` does: candidate pairs closer than ``max_diff_s`` are taken closest
    first, each time used at most once.

    ``times_a`` ``(N,)``, ``times_b`` ``(M,)`` seconds (any order). Returns ``(N,)`` int64:
    for each ``a`` the index of its ``b``, or -1 where none is close enough."""
    a, b = np.asarray(times_a, np.float64), np.asarray(times_b, np.float64)
    match = np.full(len(a), -1, np.int64)
    if len(a) == 0 or len(b) == 0:
        return match
    order = np.argsort(b, kind="stable")
    sorted_b = b[order]
    # Candidates: the two neighbours of each a in sorted b.
    right = np.clip(np.searchsorted(sorted_b, a), 0, len(b) - 1)
    left = np.clip(right - 1, 0, len(b) - 1)
    ia = np.concatenate([np.arange(len(a))] * 2)
    ib = np.concatenate([left, right])
    diff = np.abs(a[ia] - sorted_b[ib])
    keep = diff <= max_diff_s
    ia, ib, diff = ia[keep], ib[keep], diff[keep]
    used_b = np.zeros(len(b), bool)
    for k in np.argsort(diff, kind="stable"):  # closest pairs first (a list of pairs)
        if match[ia[k]] < 0 and not used_b[ib[k]]:
            match[ia[k]] = order[ib[k]]
            used_b[ib[k]] = True
    return match
