"""Straightforward reference implementations of the back half, for tests and ``bench planning``.

* :func:`local_destination_reference` — the progressive scan of Sec. 3.4.1 written
  literally: rows from the bottom up, pixels left to right, intervals collected in
  a list, ``d_i`` as their maximum (Eq. 9), the scan stopping at the first row
  narrower than ``T`` (Eq. 10), the centre of the widest interval (Eqs. 11-12). It
  makes the same open choices as ``planning/destination.py`` (inclusive endpoints,
  breadth = pixel count, leftmost on ties, ``g_c`` rounded down, ``T`` rounded to
  6 decimals). For ``rule="reachable"`` the road connected to the robot comes from
  ``scipy.ndimage.label`` (4-connectivity), an implementation independent of the
  OpenCV flood fill used in the fast path.
* :func:`refine_road_reference` — Sec. 3.3's closing, erosion and dilation with
  ``scipy.ndimage`` grey morphology, ``mode="nearest"`` being the same border rule
  (edge pixels replicated outwards) as ``postprocess.py``.

These are honest implementations, not deliberately slowed: they are what one
would write first, and their speed is the baseline ``bench planning`` reports.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from smallobstacle.config import PostprocessConfig
from smallobstacle.postprocess import element_sizes

_FOUR_CONNECTED = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], bool)


def refine_road_reference(road: np.ndarray, cfg: PostprocessConfig | None = None) -> np.ndarray:
    """Sec. 3.3 with scipy.ndimage: closing a1, erosion a2, dilation a3; ``(H, W)`` uint8 0/1."""
    a1, a2, a3 = element_sizes(road.shape[1], road.shape[0], cfg)
    road = (np.asarray(road) != 0).astype(np.uint8)
    road = ndimage.grey_closing(road, size=(a1, a1), mode="nearest")
    road = ndimage.grey_erosion(road, size=(a2, a2), mode="nearest")
    return ndimage.grey_dilation(road, size=(a3, a3), mode="nearest")


def row_intervals_reference(row) -> list[tuple[int, int]]:
    """Walk one row pixel by pixel; return its road intervals ``[(l, r), ...]``, inclusive."""
    intervals = []
    start = None
    for col, value in enumerate(row):
        if value and start is None:
            start = col
        elif not value and start is not None:
            intervals.append((start, col - 1))
            start = None
    if start is not None:
        intervals.append((start, len(row) - 1))
    return intervals


def reachable_road_reference(road: np.ndarray, robot: tuple[int, int]) -> np.ndarray | None:
    """The road 4-connected to ``robot`` (or to the nearest road pixel in its row), via scipy."""
    row, col = robot
    if not road[row, col]:
        cols = [c for c, value in enumerate(road[row]) if value]
        if not cols:
            return None
        col = min(cols, key=lambda c: abs(c - col))  # first = leftmost on ties
    labels, _ = ndimage.label(road, structure=_FOUR_CONNECTED)
    return (labels == labels[row, col]).astype(np.uint8)


def local_destination_reference(road: np.ndarray, alpha: float = 1 / 24,
                                rule: str = "reachable",
                                robot: tuple[int, int] | None = None) -> tuple[int, int] | None:
    """Eqs. 9-12 row by row; same contract as ``planning.destination.local_destination``."""
    road = (np.asarray(road) != 0).astype(np.uint8)
    h, w = road.shape
    if rule == "reachable":
        road = reachable_road_reference(road, robot or (h - 1, w // 2))
        if road is None:
            return None
    elif rule != "paper":
        raise ValueError(f"unknown destination rule {rule!r}")
    threshold = round(alpha * w, 6)
    destination = None
    for i in range(h - 1, -1, -1):  # progressive scan, bottom to top
        intervals = row_intervals_reference(road[i].tolist())
        breadth = max((right - left + 1 for left, right in intervals), default=0)  # Eq. 9
        if breadth < threshold:  # Eq. 10: every row from g_r down must be wide enough
            break
        widest = next(iv for iv in intervals if iv[1] - iv[0] + 1 == breadth)  # Eq. 12
        destination = (i, (widest[0] + widest[1]) // 2)  # Eq. 11
    return destination
