"""Local destination by progressive scanning (Sec. 3.4.1, Eqs. 9-12).

The road image is scanned from the bottom row upwards. Row ``i`` holds disjoint
road intervals ``(l_ij, r_ij)``; its road breadth is the widest one (Eq. 9)::

    d_i = max_j |r_ij - l_ij|

and, with the breadth the robot needs ``T = alpha * w``, the destination row is the
highest row from which every row down to the bottom is wide enough (Eq. 10)::

    T = alpha * w,        g_r = min{ r | d_i >= T  for all i in [r, h) }

The destination column is the centre of the widest interval ``m`` of row ``g_r``
(Eqs. 11-12): ``g_c = (l_m + r_m) / 2``, ``m = argmax_j |r_j - l_j|``.

Choices the paper leaves open, made here and shared by ``planning/reference.py``:

* Endpoints are inclusive column indices and ``|r - l|`` counts **pixels**:
  an interval from ``l`` to ``r`` has breadth ``r - l + 1``, so one road pixel has
  breadth 1 and a full row has breadth ``w``. A row without road has ``d_i = 0``.
* Ties between equally wide intervals go to the **leftmost**; ``g_c`` is rounded
  down, ``(l + r) // 2``.
* ``T`` is rounded to 6 decimals before the comparison, so that a coefficient written
  in decimal (``0.0416666667``) behaves as the fraction (1/24), as in Eq. 8.
* When the bottom row is already narrower than ``T`` there is no destination
  (``None``): the robot is blocked and the caller rotates (Sec. 3.4.2).

Rules (``rule=``):

* ``"paper"``: Eqs. 9-12 literally, on all road in the image.
* ``"reachable"`` (the default, beyond the paper): only the road **4-connected** to
  the robot's position counts, so the destination can never lie on a road patch
  the robot cannot drive to (the paper's rule happily picks a wide road beyond a
  wall, as long as some road interval in every row below it is wide). 4-connected
  because a robot cannot squeeze through two road pixels that touch only at a
  corner. When the robot's own pixel is not road, the component nearest to it in
  its row is used (ties to the left); when that row has no road at all, ``None``.

The robot stands at :func:`robot_position`, the bottom row, centre column
``(h - 1, w // 2)`` (docs/architecture.md): the pipeline (``BackHalf``, ``plan_path``,
the simulator's routes) always plans from there. ``local_destination(robot=...)`` takes
another pixel for tests and tools only; nothing in the pipeline passes one.

Vectorisation: ``d_i >= T`` holds exactly when row ``i`` contains ``ceil(T)``
consecutive road pixels, i.e. when the erosion of row ``i`` by a ``1 x ceil(T)``
segment (with non-road outside the image) is not empty. One OpenCV erosion and a
row-wise maximum test every row at once (for the reachable rule only inside the
bounding box of the reachable road, which the flood fill reports; rows outside it
hold no reachable road); only the destination row's intervals are listed
explicitly.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from smallobstacle.config import DESTINATION_RULES
from smallobstacle.planning.morphology import binary

RULES = DESTINATION_RULES  # ("reachable", "paper"), checked by config.PlanningConfig too


def robot_position(shape: tuple[int, int]) -> tuple[int, int]:
    """The robot's pixel ``(row, col)`` in an ``(H, W)`` image: bottom row, centre column
    ``(H - 1, W // 2)``, where every planning step starts."""
    return shape[0] - 1, shape[1] // 2


def road_intervals(row: np.ndarray) -> np.ndarray:
    """The road intervals of one row: ``(n, 2)`` int ``[l, r]``, inclusive, left to right.

    ``row``: ``(W,)`` binary, nonzero = road.
    """
    padded = np.zeros(row.shape[0] + 2, np.int8)
    padded[1:-1] = row != 0
    change = np.diff(padded)
    return np.stack([np.flatnonzero(change == 1), np.flatnonzero(change == -1) - 1], axis=1)


def road_breadth(road: np.ndarray) -> np.ndarray:
    """Eq. 9 for every row: ``(H,)`` int64, the pixel count of the widest road interval.

    ``road``: ``(H, W)`` binary, nonzero = road. (Used by tests and tools; the
    destination itself only needs the threshold test of :func:`wide_rows`.)
    """
    h, w = road.shape
    padded = np.zeros((h, w + 2), np.int8)
    padded[:, 1:-1] = road != 0
    change = np.diff(padded, axis=1)
    rows, starts = np.nonzero(change == 1)
    _, ends = np.nonzero(change == -1)  # same row-major order as the starts
    breadth = np.zeros(h, np.int64)
    np.maximum.at(breadth, rows, ends - starts)
    return breadth


def wide_rows(road: np.ndarray, threshold: float) -> np.ndarray:
    """``(H,)`` bool: ``d_i >= threshold`` (Eq. 9 against ``T``) for every row.

    ``road``: ``(H, W)`` ``uint8`` 0/1.
    """
    need = max(1, math.ceil(round(threshold, 6)))
    if need > road.shape[1]:
        return np.zeros(road.shape[0], bool)
    core = cv2.erode(road, np.ones((1, need), np.uint8), borderType=cv2.BORDER_CONSTANT,
                     borderValue=0)
    return core.any(axis=1)


def reachable_road(road: np.ndarray, robot: tuple[int, int]) -> np.ndarray | None:
    """The road 4-connected to ``robot = (row, col)``: ``(H, W)`` ``uint8`` 0/1, or ``None``.

    If the robot's pixel is not road, the component of the nearest road pixel in
    the robot's row is taken (ties to the left); ``None`` when that row has no road.
    """
    found = _reachable_road(road, robot)
    return None if found is None else found[0]


def _reachable_road(road: np.ndarray, robot: tuple[int, int]):
    """:func:`reachable_road` and its bounding box ``(rows, cols)`` as two slices."""
    row, col = robot
    if not road[row, col]:
        cols = np.flatnonzero(road[row])
        if cols.size == 0:
            return None
        col = int(cols[np.argmin(np.abs(cols - col))])
    mask = np.zeros((road.shape[0] + 2, road.shape[1] + 2), np.uint8)
    _, _, _, (x, y, w, h) = cv2.floodFill(
        road, mask, (col, row), 1,
        flags=4 | cv2.FLOODFILL_MASK_ONLY | cv2.FLOODFILL_FIXED_RANGE | (1 << 8))
    return mask[1:-1, 1:-1], (slice(y, y + h), slice(x, x + w))


def local_destination(road: np.ndarray, alpha: float = 1 / 24, rule: str = "reachable",
                      robot: tuple[int, int] | None = None) -> tuple[int, int] | None:
    """The local destination ``(g_r, g_c)`` of Eqs. 9-12, or ``None`` when blocked.

    ``road``: ``(H, W)`` binary road image, nonzero = road (the refined one).
    ``alpha``: the breadth coefficient, ``T = alpha * w``. ``rule``: ``"reachable"``
    or ``"paper"`` (module docstring). ``robot``: ``(row, col)`` for the reachable rule,
    default :func:`robot_position` (the pipeline's; another one is for tests and tools).
    Returns integer pixel ``(row, col)``.
    """
    if rule not in RULES:
        raise ValueError(f"unknown destination rule {rule!r}; expected one of {RULES}")
    h, w = road.shape
    road = binary(road)  # read only below (the flood fill writes its mask only)
    box = (slice(0, h), slice(0, w))
    if rule == "reachable":
        robot = robot or robot_position(road.shape)
        if not (0 <= robot[0] < h and 0 <= robot[1] < w):
            raise ValueError(f"robot {robot} lies outside the {w}x{h} image")
        found = _reachable_road(road, robot)
        if found is None:
            return None
        road, box = found  # no road outside the reachable road's bounding box
    wide = np.zeros(h, bool)
    wide[box[0]] = wide_rows(road[box], alpha * w)  # Eq. 9, d_i >= T
    narrow = np.flatnonzero(~wide)
    if narrow.size and narrow[-1] == h - 1:
        return None
    g_r = int(narrow[-1]) + 1 if narrow.size else 0  # Eq. 10
    intervals = road_intervals(road[g_r])
    left, right = intervals[np.argmax(intervals[:, 1] - intervals[:, 0])]  # Eq. 12, leftmost tie
    return g_r, int(left + right) // 2  # Eq. 11
