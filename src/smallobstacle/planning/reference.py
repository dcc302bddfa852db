"""Straightforward reference implementations of the back half, for tests and ``bench planning``.

Each is the algorithm written the way one would first write it, row by row and
obstacle by obstacle, making the same open choices as the fast path, so that the
tests can demand equal outputs:

* :func:`refine_road_reference` — Sec. 3.3's closing a1, erosion a2 and dilation a3,
  each a square min/max filter done literally as two 1-D passes, a Python loop over
  the rows then over the columns, every row's window minimum (maximum) taken offset
  by offset with ``np.minimum`` (``np.maximum``) on the row; the image is padded
  with its edge pixels, the border rule of ``planning/morphology.py``.
  :func:`refine_road_scipy` is the same with ``scipy.ndimage`` grey morphology
  (``mode="nearest"``), a second, independent oracle for the tests.
* :func:`local_destination_reference` — the progressive scan of Sec. 3.4.1 written
  literally: rows from the bottom up, pixels left to right, intervals collected in
  a list, ``d_i`` as their maximum (Eq. 9), the scan stopping at the first row
  narrower than ``T`` (Eq. 10), the centre of the widest interval (Eqs. 11-12). It
  makes the same open choices as ``planning/destination.py`` (inclusive endpoints,
  breadth = pixel count, leftmost on ties, ``g_c`` rounded down, ``T`` rounded to
  6 decimals). For ``rule="reachable"`` the road connected to the robot comes from
  ``scipy.ndimage.label`` (4-connectivity), an implementation independent of the
  OpenCV flood fill used in the fast path.
* :func:`plan_path_reference` — Sec. 3.4.2's APF (Eqs. 13-15) transcribed like
  PythonRobotics' ``potential_field_planning``: the obstacles ``o_i`` are
  ``scipy.ndimage.label``'s 8-connected components of non-road, each kept as the
  list of all its pixels; every step loops over the obstacles in Python, takes each
  one's nearest pixel by ``argmin`` over all its pixels (the first in row-major order
  on ties), computes ``d_i`` and ``theta_i`` and sums Eq. 13's terms one by one. The
  collision check slices the road image around every sample of a step. Same rules
  as ``planning/apf.py`` (its module docstring): step, clamps, footprints, sliding,
  statuses, recovery; not its data structures (boundary pixels from contours, one
  ``reduceat`` per step, an inflated map per plan).

These are honest implementations, not deliberately slowed: their speed is the
baseline ``bench planning`` reports.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from smallobstacle.config import PlanningConfig, PostprocessConfig
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.planning.apf import Plan, footprint_half_sides
from smallobstacle.planning.destination import robot_position
from smallobstacle.planning.morphology import element_sizes

_FOUR_CONNECTED = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], bool)


def square_filter_reference(image: np.ndarray, size: int, reduce) -> np.ndarray:
    """Min (``reduce=np.minimum``, erosion) or max (``np.maximum``, dilation) over
    ``size x size`` squares, edge pixels replicated: a Python loop over the rows, each
    row's window extremum taken offset by offset, then the same over the columns.
    ``image``: ``(H, W)``; returns the same shape and dtype."""
    def rows_pass(image: np.ndarray) -> np.ndarray:
        width = image.shape[1]
        padded = np.pad(image, ((0, 0), (size // 2, size // 2)), mode="edge")
        out = np.empty_like(image)
        for i in range(image.shape[0]):
            row = out[i]
            row[:] = padded[i, :width]
            for k in range(1, size):
                reduce(row, padded[i, k:k + width], out=row)
        return out

    return rows_pass(rows_pass(image).T).T


def refine_road_reference(road: np.ndarray, cfg: PostprocessConfig | None = None) -> np.ndarray:
    """Sec. 3.3 row by row: closing a1, erosion a2, dilation a3; ``(H, W)`` uint8 0/1."""
    a1, a2, a3 = element_sizes(road.shape[1], road.shape[0], cfg)
    road = (np.asarray(road) != 0).astype(np.uint8)
    road = square_filter_reference(square_filter_reference(road, a1, np.maximum), a1,
                                   np.minimum)
    road = square_filter_reference(road, a2, np.minimum)
    return square_filter_reference(road, a3, np.maximum)


def refine_road_scipy(road: np.ndarray, cfg: PostprocessConfig | None = None) -> np.ndarray:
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
        road = reachable_road_reference(road, robot or robot_position(road.shape))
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


_TURNS_DEG = (15, 30, 45, 60, 75, 90)


def plan_path_reference(road: np.ndarray, destination: tuple[int, int] | None,
                        cfg: PlanningConfig, ground: GroundModel | None = None,
                        window: int = 6) -> Plan:
    """Eqs. 13-15 step by step; same contract and path as ``planning.apf.plan_path``.

    Vectors are ``(lateral, forward)`` = ``(col, -row)`` offsets, so a unit vector
    towards a point at angle ``theta`` from forward is ``(sin theta, cos theta)``.
    """
    road = np.asarray(road) != 0
    h, w = road.shape
    left, right = np.count_nonzero(road[:, : w // 2]), np.count_nonzero(road[:, w - w // 2:])
    rotate = float(cfg.rotate_deg if left >= right else -cfg.rotate_deg)
    no_path = np.zeros((0, 2))
    if destination is None:
        return Plan("blocked", None, no_path, None if ground is None else no_path, rotate, 0)
    destination = (int(destination[0]), int(destination[1]))
    k_rows, k_cols = footprint_half_sides(road.shape, cfg, ground)

    def footprint_free(row: int, col: int, k_row: int, k_col: int) -> bool:
        return bool(road[max(row - k_row, 0):row + k_row + 1,
                         max(col - k_col, 0):col + k_col + 1].all())

    r0, c0 = robot_position(road.shape)  # bottom row, centre column
    row, col = float(r0), float(c0)
    if not footprint_free(r0, c0, int(k_rows[r0]), int(k_cols[r0])):
        return Plan("blocked", destination, no_path, None if ground is None else no_path,
                    rotate, 0)
    # A step's samples use the footprint of their row and its two neighbours, plus 1 px.
    grown_rows = [int(max(k_rows[max(i - 1, 0):i + 2])) + 1 for i in range(h)]
    grown_cols = [int(max(k_cols[max(i - 1, 0):i + 2])) + 1 for i in range(h)]
    labels, n = ndimage.label(~road, structure=np.ones((3, 3), bool))
    obstacles = [np.argwhere(labels == i).astype(np.float64) for i in range(1, n + 1)]
    step = float(cfg.step_px)
    t = np.linspace(0.0, 1.0, int(math.ceil(step)) + 1)  # samples <= 1 px apart

    def segment_free(r0: float, c0: float, r1: float, c1: float) -> bool:
        if not (0 <= r1 <= h - 1 and 0 <= c1 <= w - 1):
            return False  # leaving the image is a collision
        for s in t:
            r, c = round(r0 + (r1 - r0) * s), round(c0 + (c1 - c0) * s)
            if not footprint_free(r, c, grown_rows[r], grown_cols[r]):
                return False
        return True

    def repulsive_force(row: float, col: float) -> tuple[float, float]:
        """Eq. 13: mu_r * sum_i 1 / d_i^2 * (sin theta_i, cos theta_i)."""
        f_lat = f_fwd = 0.0
        for pixels in obstacles:
            d2 = (pixels[:, 0] - row) ** 2 + (pixels[:, 1] - col) ** 2
            nearest = int(np.argmin(d2))  # o_i's nearest pixel, the first on ties
            d_i = max(math.sqrt(d2[nearest]), 1.0)
            sin_i = (pixels[nearest, 1] - col) / d_i
            cos_i = -(pixels[nearest, 0] - row) / d_i
            f_lat += sin_i / d_i ** 2
            f_fwd += cos_i / d_i ** 2
        return cfg.mu_r * f_lat, cfg.mu_r * f_fwd

    def attractive_force(row: float, col: float) -> tuple[float, float]:
        """Eq. 14: mu_a * 1 / d_g^2 * (sin theta_g, cos theta_g)."""
        d_g = max(math.hypot(destination[0] - row, destination[1] - col), 1.0)
        sin_g, cos_g = (destination[1] - col) / d_g, -(destination[0] - row) / d_g
        return cfg.mu_a * sin_g / d_g ** 2, cfg.mu_a * cos_g / d_g ** 2

    path = [(row, col)]
    status, iterations = "oscillating", 0
    while iterations < cfg.max_iters:
        d_g = math.hypot(destination[0] - row, destination[1] - col)
        if d_g <= step:
            if d_g > 0 and segment_free(row, col, *destination):
                path.append((float(destination[0]), float(destination[1])))
            status = "reached"
            break
        iterations += 1
        a_lat, a_fwd = attractive_force(row, col)
        r_lat, r_fwd = repulsive_force(row, col)
        f_lat, f_fwd = a_lat - r_lat, a_fwd - r_fwd  # Eq. 15
        norm = math.hypot(f_lat, f_fwd)
        if norm == 0:
            break
        d_lat, d_fwd = step * f_lat / norm, step * f_fwd / norm
        next_row, next_col = row - d_fwd, col + d_lat
        if not segment_free(row, col, next_row, next_col):
            # Slide: the smallest turn (left first) that is free, nearer the goal on a tie.
            options = []
            for turn in _TURNS_DEG:
                for signed in (turn, -turn):  # + = towards the left
                    a = math.radians(signed)
                    lat = d_lat * math.cos(a) - d_fwd * math.sin(a)
                    fwd = d_lat * math.sin(a) + d_fwd * math.cos(a)
                    if segment_free(row, col, row - fwd, col + lat):
                        options.append((row - fwd, col + lat))
                if options:
                    break
            if not options:
                status = "blocked"
                break
            next_row, next_col = min(options, key=lambda p: math.hypot(destination[0] - p[0],
                                                                       destination[1] - p[1]))
        row, col = next_row, next_col
        path.append((row, col))
        if len(path) > window and math.hypot(row - path[-1 - window][0],
                                             col - path[-1 - window][1]) < step:
            break  # oscillating
    path_px = np.array(path, np.float64)
    path_m = None
    if ground is not None:
        path_m = np.stack(ground.pixel_to_ground(path_px[:, 0], path_px[:, 1]), axis=1)
    return Plan(status, destination, path_px, path_m, 0.0 if status == "reached" else rotate,
                iterations)
