"""Local path planning by Artificial Potential Field (Sec. 3.4.2, Eqs. 13-15).

The paper (Khatib's APF on the refined binary road image): obstacles ``o_1 .. o_n``
repel the robot, the local destination attracts it::

    F_r = mu_r * sum_i 1 / d_i^2 * (sin theta_i, cos theta_i)      (Eq. 13)
    F_a = mu_a * 1 / d_g^2 * (sin theta_g, cos theta_g)            (Eq. 14)
    F   = F_a - F_r                                                (Eq. 15)

"In each step, the algorithm calculates the resultant force F that affects the
robot's forward direction, then steers the robot to the next position", until it
reaches the destination; "if the path planning module cannot find a collision-free
path to the destination, the robot will rotate itself by 15 degrees" and re-plans.

What the paper leaves open, fixed here:

* **Obstacles** ``o_i`` are the 8-connected components of non-road in the refined
  map; ``d_i``, ``theta_i`` go to each component's **nearest pixel** (exactly, ties
  to the first in row-major order). That pixel always has a road pixel among its
  4 neighbours inside the image (were the neighbour towards the robot part of
  ``o_i``, it would be nearer), so the force looks only at those *boundary pixels*
  of each component, found with one ``cv2.findContours`` (``RETR_CCOMP``: an outer
  boundary is one 8-connected component, exactly as ``cv2.connectedComponents``
  counts them, and each hole boundary belongs to its parent) and one erosion.
* **Angles**: ``theta`` is measured from the robot's forward direction, which is
  up the image (decreasing row), positive towards increasing column (the robot's
  right): ``sin theta`` is the column component and ``cos theta`` minus the row
  component of the unit vector from the robot to the obstacle or the destination.
  In code positions and forces are image vectors ``(row, col)`` (as the complex
  ``col + 1j * row`` in the loop), so Eq. 13's ``(sin theta_i, cos theta_i) / d_i^2``
  is ``(q_i - z) / |q_i - z|^3`` for the robot at ``z`` and the nearest pixel ``q_i``.
* **Distances** are in pixels of the image plane, where the paper plans. Only the
  direction of ``F`` is used: the robot moves a fixed ``step_px`` along ``F / |F|``.
  The paper's attraction (Eq. 14, kept literally) *weakens* with the distance to
  the destination, so an obstacle at ``d_i`` deflects the robot when
  ``d_i < d_g * sqrt(mu_r / mu_a)``: with ``mu_a / mu_r = 100`` that is 30 px at the
  start of a 300 px path, and near the destination the pull dominates. Ours:
  ``d_i`` and ``d_g`` are clamped to at least 1 px so that no force is infinite (the
  robot stops within a step of the destination and its centre never touches an
  obstacle, so the clamp guards, it does not change a plan).
* **Robot**: starts at the bottom row, centre column ``(h - 1, w // 2)``.
* **Collision check** (ours; the paper only says "collision-free"): the robot's
  footprint on row ``r`` is a rectangle of half-sides ``(k_rows[r], k_cols[r])``
  pixels, and the *inflated map* (:func:`inflate_obstacles`) marks every pixel whose
  footprint holds a non-road pixel. On the image plane the footprint is the robot's
  width across its row, ``(0, ceil(robot_width_fraction * w / 2))``: the image has
  no forward scale, and the paper measures passability the same way, as road
  breadth per row (Eq. 10); like ``T = alpha * w`` it scales with the image width.
  With a :class:`GroundModel` it is the ``robot_width_m`` square on the ground,
  ``ceil(robot_width_m / 2 / metres per column)`` and
  ``ceil(robot_width_m / 2 / metres per row)`` (0 at and above the horizon), so
  it shrinks with distance. A step is tested at samples at most 1 px apart with
  the footprint of the sample's and its neighbouring rows grown by 1 px, which
  guarantees that every point of the segment, rounded to the nearest pixel, is
  free in the inflated map. Leaving the image counts as a collision; beyond the
  border nothing is assumed (footprints are clipped to the image). Nothing
  full-resolution runs per step: a small footprint that is the same on every row
  (the image plane) is gathered pixel by pixel from the padded map, one that varies
  per row is four look-ups in one integral image per plan. Most steps need neither:
  Eq. 13 already gives the distance to the nearest obstacle pixel, and when that
  exceeds the step plus the half-diagonal of the largest footprint on the rows the
  step can reach the step is free; with a ground model, whose footprint is a wide
  rectangle (155 x 109 px at the bottom of a 640x480 image), one more box sum
  first, over a rectangle holding all the step's footprints, often frees it too.
  The footprint's tables depend only on the image shape, the config and the ground
  model, and are kept for the next plan.
* **Compiled**: the loop (:func:`_apf_steps`: Eq. 13's pass over the boundary points,
  Eq. 15, the collision tests and the sliding) is compiled by numba, ``cache=True``
  (compiled on a machine's first plan, then loaded). A plan makes 30-60 steps; in
  Python each cost 40-50 us of interpreter and numpy-call overhead, several times the
  arithmetic, so the loop in Python took most of the back half's time.
* **Sliding** (ours): when the step along ``F`` would collide, the step turns by
  the smallest multiple of 15 deg, up to 90 deg, that is free (of the two sides,
  the one ending nearer the destination). It is rare with the default gains
  (0.5 % of steps on the sample maps); without it a fixed-step APF stops at the
  first graze.
* **Status**: ``"reached"`` when the robot is within ``step_px`` of the
  destination (the destination is appended when that last segment is free);
  ``"blocked"`` when there is no destination, the start's footprint already holds
  an obstacle, or no step up to 90 deg off ``F`` is free; ``"oscillating"`` when
  the robot made less than one step of progress in the last ``window`` steps (a
  local minimum of the field, the classic APF failure), ``F`` vanishes, or
  ``max_iters`` steps pass without reaching.
* **Recovery** (the paper's): every plan that is not ``"reached"`` carries
  ``rotate_deg = ±cfg.rotate_deg``, towards the image half with more road:
  ``+`` = turn left, counter-clockwise seen from above (REP 103 yaw), when the
  left half (columns ``< w // 2``) holds at least as much road as the right half
  (ties, e.g. an all-obstacle map, turn left); ``0`` when reached. The caller
  rotates and plans again on the next image.
* ``"stop"`` (not the planner's): the plan of a frame that could not be read or
  segmented (:func:`stop_plan`); the robot stands still until the next frame.

``planning/reference.py`` has the same planner written literally (a Python loop
over the obstacles, each one's nearest pixel by a plain ``argmin`` over all its
pixels, the footprint tested by slicing the road image); the tests check that both
give the same path.

Gains (``PlanningConfig``): ``mu_r = 1, mu_a = 100``. Only the ratio matters; at 100 the
potential field does the avoiding (sliding is rare) and more sample maps are reached
than at 10 or 30; above it the repulsion acts only within a few pixels and the plans
lean on sliding. The sweep behind the choice is in docs/benchmarks.md.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numba
import numpy as np
from scipy.ndimage import maximum_filter1d

from smallobstacle.config import PlanningConfig
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.planning.destination import robot_position

STATUSES = ("reached", "blocked", "oscillating", "stop")

_CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)


@dataclass
class Plan:
    """One local plan. ``path_px``: ``(N, 2)`` float64 ``(row, col)`` pixels from the
    robot's position; ``path_m``: ``(N, 2)`` float64 robot-frame ``(x forward, y left)``
    metres (NaN above the horizon), or ``None`` without a ground model."""

    status: str
    destination: tuple[int, int] | None
    path_px: np.ndarray
    path_m: np.ndarray | None
    rotate_deg: float
    iterations: int

    def to_json(self) -> dict:
        """Plain-Python dict: pixels to 0.01 px, metres to 1 mm, NaN as ``None``."""
        def points(a: np.ndarray, digits: int) -> list:
            return [[None if math.isnan(v) else round(float(v), digits) for v in p] for p in a]

        return {
            "destination": None if self.destination is None else [int(v) for v in
                                                                    self.destination],
            "status": self.status,
            "rotate_deg": float(self.rotate_deg),
            "path_px": points(self.path_px, 2),
            "path_m": None if self.path_m is None else points(self.path_m, 3),
        }


def metric_path(plan: Plan) -> np.ndarray:
    """``(N, 2)`` float64 robot-frame ``(x, y)`` metres of the plan up to its first point
    above the horizon; ``(0, 2)`` without a metric path."""
    if plan.path_m is None or len(plan.path_m) == 0:
        return np.zeros((0, 2))
    finite = np.isfinite(plan.path_m).all(axis=1)
    n = len(finite) if finite.all() else int(np.argmin(finite))
    return np.asarray(plan.path_m[:n], np.float64)


def footprint_half_sides(shape: tuple[int, int], cfg: PlanningConfig,
                         ground: GroundModel | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The robot's footprint on each row of an ``(H, W)`` image: half-sides
    ``(k_rows, k_cols)``, ``(H,)`` int64 pixels (module docstring): on the image plane
    ``(0, ceil(robot_width_fraction * W / 2))``; with ``ground``, the ``robot_width_m``
    square's half-sides in rows and columns."""
    height, width = shape
    if ground is None:
        k_cols = np.full(height, cfg.robot_width_fraction * width / 2.0)
        k_rows = np.zeros(height)
    else:
        rows = np.arange(height)
        half = cfg.robot_width_m / 2.0
        k_cols = np.nan_to_num(half / ground.metres_per_pixel(rows), nan=0.0)
        k_rows = np.nan_to_num(half / ground.metres_per_row(rows), nan=0.0)
    return _whole_pixels(k_rows, height), _whole_pixels(k_cols, height)


def _whole_pixels(k: np.ndarray, height: int) -> np.ndarray:
    """Round half-sides up to whole pixels (never more than ``4 * height``)."""
    return np.ceil(np.minimum(k, 4 * height) - 1e-9).astype(np.int64)


def grown_half_sides(k: np.ndarray) -> np.ndarray:
    """The half-sides a step's samples are tested with: on each row the largest of the
    row's and its two neighbours' ``k``, plus 1 px (module docstring)."""
    g = k.copy()
    np.maximum(g[1:], k[:-1], out=g[1:])
    np.maximum(g[:-1], k[1:], out=g[:-1])
    return g + 1


def _box_sums(table: np.ndarray, rows: np.ndarray, cols: np.ndarray,
              k_rows: np.ndarray, k_cols: np.ndarray) -> np.ndarray:
    """Sums of the image behind the integral ``table`` over the rectangles of half-sides
    ``(k_rows, k_cols)`` centred at integer ``(rows, cols)``, clipped to the image."""
    h, w = table.shape[0] - 1, table.shape[1] - 1
    r0, r1 = np.maximum(rows - k_rows, 0), np.minimum(rows + k_rows, h - 1) + 1
    c0, c1 = np.maximum(cols - k_cols, 0), np.minimum(cols + k_cols, w - 1) + 1
    return table[r1, c1] - table[r0, c1] - table[r1, c0] + table[r0, c0]


def inflate_obstacles(road: np.ndarray, k_rows, k_cols) -> np.ndarray:
    """The inflated map: ``(H, W)`` bool, True where the footprint of half-sides
    ``(k_rows[row], k_cols[row])`` (arrays ``(H,)`` or scalars) around the pixel holds a
    non-road pixel of ``road`` (``uint8``, 1 = road).

    For constant half-sides this is ``cv2.dilate`` of non-road with a
    ``(2 k_rows + 1) x (2 k_cols + 1)`` rectangle and a non-obstacle border. Not in the
    planner's hot path (for tests and overlays).
    """
    h, w = road.shape
    table = cv2.integral((road == 0).view(np.uint8))
    k_rows = np.broadcast_to(np.asarray(k_rows, np.int64), (h,))[:, None]
    k_cols = np.broadcast_to(np.asarray(k_cols, np.int64), (h,))[:, None]
    rows, cols = np.arange(h)[:, None], np.arange(w)[None, :]
    return _box_sums(table, rows, cols, k_rows, k_cols) > 0


def rotation_towards_more_road(road: np.ndarray, cfg: PlanningConfig) -> float:
    """``+cfg.rotate_deg`` (left, counter-clockwise) if the left image half holds at least
    as much road as the right half, else ``-cfg.rotate_deg``."""
    w = road.shape[1]
    left = np.count_nonzero(road[:, : w // 2])
    right = np.count_nonzero(road[:, w - w // 2:])
    return float(cfg.rotate_deg if left >= right else -cfg.rotate_deg)


def blocked_plan(road: np.ndarray, cfg: PlanningConfig,
                 ground: GroundModel | None = None,
                 destination: tuple[int, int] | None = None) -> Plan:
    """A blocked plan (no destination, or the start already collides): an empty path,
    rotate towards more road."""
    path_m = None if ground is None else np.zeros((0, 2))
    dest = None if destination is None else (int(destination[0]), int(destination[1]))
    return Plan("blocked", dest, np.zeros((0, 2)), path_m, rotation_towards_more_road(road, cfg),
                0)


def stop_plan() -> Plan:
    """The plan of a frame that could not be read or segmented: status ``"stop"``, no
    destination, an empty path, no rotation."""
    return Plan("stop", None, np.zeros((0, 2)), None, 0.0, 0)


def obstacle_boundaries(road: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The boundary pixels of the obstacles ``o_i`` (8-connected components of non-road):
    the pixels of each ``o_i`` with a road 4-neighbour inside the image, which hold its
    nearest pixel from any road position (module docstring).

    ``road``: ``(H, W)``, nonzero = road. Returns ``points``: ``(P, 2)`` float64
    ``(row, col)``, grouped by component and in row-major order within each, and
    ``starts``: ``(n,)`` int64, the index of each component's first point.
    """
    return _boundaries(np.equal(road, 0).view(np.uint8))


def _boundaries(obstacle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`obstacle_boundaries` of the ``(H, W)`` uint8 map ``obstacle`` (1 = non-road)."""
    h, w = obstacle.shape
    contours, hierarchy = cv2.findContours(obstacle, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2)), np.zeros(0, np.int64)
    parent = hierarchy[0, :, 3]
    component = np.where(parent < 0, np.arange(parent.size), parent)  # hole -> its outer
    pixel = np.concatenate(contours).reshape(-1, 2) @ np.array([1, w])  # row * w + col
    # A contour pixel has a non-obstacle 4-neighbour, counting the outside of the image;
    # keep those with road there: the erosion is 0 there (outside counts as obstacle).
    inner = cv2.erode(obstacle, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=1)
    touches_road = inner.ravel().take(pixel) == 0
    # Sort by component, then row-major, and drop the pixels a contour visits twice.
    key = np.repeat(component * (h * w), [len(c) for c in contours])
    key += pixel
    key = key[touches_road]
    key.sort()
    key = key[np.concatenate(([True], key[1:] != key[:-1]))]
    label, pixel = np.divmod(key, h * w)
    starts = np.concatenate(([True], label[1:] != label[:-1])).nonzero()[0]
    points = np.empty((key.size, 2))
    points[:, 0], points[:, 1] = np.divmod(pixel, w)
    return points, starts


def attractive_force(position: tuple[float, float], destination: tuple[float, float],
                     mu_a: float) -> tuple[float, float]:
    """Eq. 14: ``F_a = mu_a / d_g^2 * (sin theta_g, cos theta_g)``, ``d_g`` clamped to >= 1 px,
    as an image vector ``(row, col)`` (module docstring) from ``position`` ``(row, col)``."""
    dr, dc = destination[0] - position[0], destination[1] - position[1]
    scale = mu_a / max(math.hypot(dr, dc), 1.0) ** 3
    return scale * dr, scale * dc


@numba.njit(cache=True, nogil=True)
def _nearest_points_force(q_row: np.ndarray, q_col: np.ndarray, starts: np.ndarray,
                          z_row: float, z_col: float) -> tuple[float, float, float]:
    """Eq. 13's sum without ``mu_r``, compiled: for each obstacle (its boundary points
    ``q_row[starts[i]:starts[i + 1]]``, ``q_col[...]``, row-major) the nearest point
    to ``(z_row, z_col)`` (the first on ties), ``(q - z) / max(d, 1)^3`` summed over the
    obstacles as ``(f_row, f_col)``, and the smallest squared distance of all."""
    size, n = q_row.size, starts.size
    f_row = f_col = 0.0
    nearest2 = np.inf
    for i in range(n):
        end = starts[i + 1] if i + 1 < n else size
        best, k = np.inf, starts[i]
        for j in range(starts[i], end):
            dr, dc = q_row[j] - z_row, q_col[j] - z_col
            d2 = dc * dc + dr * dr
            if d2 < best:  # strictly: the first in row-major order on ties
                best, k = d2, j
        weight = max(best, 1.0) ** -1.5  # 1 / d_i^3, d_i clamped to >= 1 px
        f_row += weight * (q_row[k] - z_row)
        f_col += weight * (q_col[k] - z_col)
        nearest2 = min(nearest2, best)
    return f_row, f_col, nearest2


def _repulsion(points: np.ndarray, starts: np.ndarray, mu_r: float):
    """``force(z) -> (F_r, clearance2)``: Eq. 13 at ``z = col + 1j * row`` as the complex
    ``F_col + 1j * F_row``, over the obstacles of :func:`obstacle_boundaries` (``points``,
    ``starts``), and the squared distance to the nearest obstacle pixel of all.

    Per call one pass over the boundary points (:func:`_nearest_points_force`, compiled
    by numba: a plan makes some 30-60 calls over a thousand points, where a dozen numpy
    calls each cost more than the arithmetic).
    """
    if starts.size == 0:
        return lambda z: (0j, math.inf)
    q_row, q_col = points.T.copy()
    starts = np.ascontiguousarray(starts, np.int64)

    def force(z: complex) -> tuple[complex, float]:
        f_row, f_col, clearance2 = _nearest_points_force(q_row, q_col, starts, z.imag, z.real)
        return complex(mu_r * f_col, mu_r * f_row), clearance2

    return force


def repulsive_force(position: tuple[float, float], points: np.ndarray, starts: np.ndarray,
                    mu_r: float) -> tuple[float, float]:
    """Eq. 13: ``F_r = mu_r * sum_i 1 / d_i^2 * (sin theta_i, cos theta_i)`` over the
    obstacles ``o_i`` of :func:`obstacle_boundaries`, each at its nearest pixel; ``d_i``
    clamped to >= 1 px. An image vector ``(row, col)`` at ``position`` ``(row, col)``."""
    f, _ = _repulsion(points, starts, mu_r)(complex(position[1], position[0]))
    return f.imag, f.real


_DEFLECTIONS_DEG = np.array([15.0, -15.0, 30.0, -30.0, 45.0, -45.0, 60.0, -60.0,
                             75.0, -75.0, 90.0, -90.0])
# The turns of _DEFLECTIONS_DEG on complex col + 1j * row steps: +15 turns left (towards
# decreasing column when moving up the image), which is clockwise in these coordinates.
_TURNS = np.exp(-1j * np.radians(_DEFLECTIONS_DEG))
_TURN_PAIRS = _TURNS.reshape(-1, 2)  # (+15, -15), (+30, -30), ...
# The tables a collision test does not use (numba wants arrays of one type throughout).
_NO_WINDOW = np.zeros(0, np.int64)
_NO_CORNERS = np.zeros((1, 4), np.int64)
_NO_ROWS = np.zeros(1, np.int64)


class _Layout(NamedTuple):
    """Where :func:`_collision_tests` looks (:func:`_layout`; the arrays are read-only)."""

    pad: int            # the obstacle map's padding, pixels on every side
    width: int          # row length of the flattened table (padded map or integral image)
    window: np.ndarray | None   # image plane: flat offsets of the footprint's pixels
    corners: np.ndarray | None  # otherwise: (H, 4) flat offsets of each row's corners
    m_rows: np.ndarray  # and (H,) the largest grown half-sides within span rows (box_free;
    m_cols: np.ndarray  # (1,) zeros on the image plane)


def _layout(width: int, g_rows: np.ndarray, g_cols: np.ndarray, span: int) -> _Layout:
    """The :class:`_Layout` for images ``width`` wide and the grown half-sides ``(H,)``."""
    pad = int(max(g_rows.max(), g_cols.max())) + 1
    kr, kc = int(g_rows[0]), int(g_cols[0])
    if (g_rows == kr).all() and (g_cols == kc).all() and (2 * kr + 1) * (2 * kc + 1) <= 1024:
        width += 2 * pad
        window = (np.arange(-kr, kr + 1)[:, None] * width + np.arange(-kc, kc + 1)).ravel()
        window.setflags(write=False)
        return _Layout(pad, width, window, None, _NO_ROWS, _NO_ROWS)
    width += 2 * pad + 1
    top, bottom = pad - g_rows, pad + g_rows + 1
    left, right = pad - g_cols, pad + g_cols + 1
    corners = np.stack([bottom * width + right, top * width + right,
                        bottom * width + left, top * width + left], axis=1)  # (h, 4)
    corners.setflags(write=False)
    m_rows = maximum_filter1d(g_rows, 2 * span + 1, mode="nearest")
    m_cols = maximum_filter1d(g_cols, 2 * span + 1, mode="nearest")
    m_rows.setflags(write=False)
    m_cols.setflags(write=False)
    return _Layout(pad, width, None, corners, m_rows, m_cols)


class _Footprint(NamedTuple):
    """The footprint's tables for one image shape, config and ground model."""

    k_rows: np.ndarray  # (H,) int64, footprint_half_sides (read-only)
    k_cols: np.ndarray
    reach2: np.ndarray  # (H,) float64, _reach2 of the grown half-sides (read-only)
    layout: _Layout


@functools.lru_cache(maxsize=16)
def _footprint(shape: tuple[int, int], cfg: PlanningConfig, ground: GroundModel | None,
               span: int) -> _Footprint:
    """The :class:`_Footprint` of ``(H, W)`` images; cached, as the pipeline plans frame
    after frame with the same ones (``span``: see :func:`_collision_tests`)."""
    k_rows, k_cols = footprint_half_sides(shape, cfg, ground)
    g_rows, g_cols = grown_half_sides(k_rows), grown_half_sides(k_cols)
    reach2 = _reach2(g_rows, g_cols, float(cfg.step_px))
    for table in (k_rows, k_cols, reach2):
        table.setflags(write=False)
    return _Footprint(k_rows, k_cols, reach2, _layout(shape[1], g_rows, g_cols, span))


@numba.njit(cache=True, nogil=True)
def _hits(table: np.ndarray, window: np.ndarray, corners: np.ndarray, origin: int,
          width: int, sample: complex) -> bool:
    """Compiled: does the grown footprint of the complex ``sample``'s row around its nearest
    pixel hold an obstacle pixel? ``table``, ``window``, ``corners``, ``origin``: see
    :func:`_collision_table` (``width`` per row of the flattened ``table``)."""
    row = np.rint(sample.imag)
    centre = int(np.rint(sample.real) + row * width) + origin
    if window.size:  # the padded map, gathered pixel by pixel
        for offset in window:
            if table[centre + offset]:
                return True
        return False
    c = corners[int(row)]  # the integral image, four look-ups
    return (table[centre + c[0]] - table[centre + c[1]] - table[centre + c[2]]
            + table[centre + c[3]]) > 0


@numba.njit(cache=True, nogil=True)
def _samples_hit(table, window, corners, origin, width, samples: np.ndarray) -> np.ndarray:
    """``(m,)`` bool: :func:`_hits` of each of the ``(m,)`` complex ``samples``."""
    out = np.empty(samples.size, np.bool_)
    for m in range(samples.size):
        out[m] = _hits(table, window, corners, origin, width, samples[m])
    return out


@numba.njit(cache=True, nogil=True)
def _box_free(table: np.ndarray, width: int, pad: int, m_rows: np.ndarray,
              m_cols: np.ndarray, z: complex, z_next: complex) -> bool:
    """Compiled ``box_free`` of :func:`_collision_tests` (``table``: the flattened integral
    image of the padded map, ``width`` per row)."""
    # Samples round to rows floor(min) .. ceil(max), likewise columns.
    row = int(z.imag)
    kr, kc = m_rows[row], m_cols[row]
    r0 = math.floor(min(z.imag, z_next.imag)) - kr + pad
    r1 = math.ceil(max(z.imag, z_next.imag)) + kr + pad + 1
    c0 = math.floor(min(z.real, z_next.real)) - kc + pad
    c1 = math.ceil(max(z.real, z_next.real)) + kc + pad + 1
    return (table[r1 * width + c1] - table[r0 * width + c1] - table[r1 * width + c0]
            + table[r0 * width + c0]) == 0


@numba.njit(cache=True, nogil=True)
def _segment_hits(table, window, corners, origin, width, z: complex, z_next: complex,
                  t: np.ndarray) -> bool:
    """Does any sample ``z + (z_next - z) * t`` of the step hit (:func:`_hits`)?"""
    d = z_next - z
    for k in range(t.size):
        if _hits(table, window, corners, origin, width, z + d * t[k]):
            return True
    return False


def _collision_table(obstacle: np.ndarray, layout: _Layout):
    """``(table, window, corners, origin)`` for :func:`_hits` on the ``(H, W)`` uint8 map
    ``obstacle`` (1 = non-road): padded with non-obstacle so that no query needs clipping,
    and flattened. A small footprint that is the same on every row (the image plane,
    ``layout.window``) is gathered whole from the padded map (``corners`` empty); any
    other is summed from its integral image, four look-ups per sample (``window``
    empty)."""
    pad, width, window, corners, _, _ = layout
    padded = cv2.copyMakeBorder(obstacle, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    if window is not None:
        return padded.ravel(), window, _NO_CORNERS, pad * width + pad
    return cv2.integral(padded).ravel(), _NO_WINDOW, corners, 0


def _collision_test(obstacle: np.ndarray, g_rows: np.ndarray, g_cols: np.ndarray):
    """``collides`` of :func:`_collision_tests` for the grown half-sides ``(H,)``."""
    return _collision_tests(obstacle, _layout(obstacle.shape[1], g_rows, g_cols, 1))[0]


def _collision_tests(obstacle: np.ndarray, layout: _Layout):
    """``(collides, box_free)``, the planner's collision tests as Python functions (the
    loop calls their compiled kernels). ``collides(samples) -> (m,) bool`` for ``(m,)``
    complex pixel positions ``col + 1j * row`` inside the image: does the footprint of
    the grown half-sides (:func:`grown_half_sides`) of the sample's row around its
    nearest pixel hold a pixel of ``obstacle`` (``(H, W)`` uint8, 1 = non-road)?
    ``box_free(z, z_next) -> bool``, for a step whose rows lie within ``span`` rows of
    ``int(z.imag)`` (:func:`_layout`): True when no obstacle pixel lies in one
    rectangle that holds every footprint ``collides`` would test on the step's samples
    (then none collides); always False on the image plane.
    """
    table, window, corners, origin = _collision_table(obstacle, layout)
    width = layout.width

    def collides(samples: np.ndarray) -> np.ndarray:
        return _samples_hit(table, window, corners, origin, width,
                            np.ascontiguousarray(samples, np.complex128).ravel())

    if layout.window is not None:
        return collides, lambda z, z_next: False
    return collides, lambda z, z_next: bool(
        _box_free(table, width, layout.pad, layout.m_rows, layout.m_cols, z, z_next))


_REACHED, _BLOCKED, _OSCILLATING = 0, 1, 2


@numba.njit(cache=True, nogil=True)
def _apf_steps(q_row, q_col, starts, table, window, corners, origin, width, pad, m_rows,
               m_cols, reach2, h: int, w: int, z: complex, goal: complex, mu_a: float,
               mu_r: float, step: float, max_iters: int, window_steps: int,
               t: np.ndarray, turn_pairs: np.ndarray):
    """The APF loop of :func:`plan_path`, compiled (every rule in the module docstring):
    ``(path, n, status, iterations, slides)``, the first ``n`` entries of the complex
    ``path`` (``col + 1j * row``) from ``z``, ``_REACHED`` / ``_BLOCKED`` /
    ``_OSCILLATING``, the steps taken and how many of them slid."""
    box = window.size == 0

    def free(z, z_next, clearance2):
        """Is the step ``z -> z_next`` collision-free, the nearest obstacle pixel
        ``sqrt(clearance2)`` px from ``z``?"""
        if not (0 <= z_next.imag <= h - 1 and 0 <= z_next.real <= w - 1):
            return False
        if clearance2 > reach2[int(z.imag)]:
            return True
        if box and _box_free(table, width, pad, m_rows, m_cols, z, z_next):
            return True
        return not _segment_hits(table, window, corners, origin, width, z, z_next, t)

    path = np.empty(max_iters + 2, np.complex128)
    path[0] = z
    n, status, iterations, slides = 1, _OSCILLATING, 0, 0
    while iterations < max_iters:
        to_goal = goal - z
        d_g = abs(to_goal)
        if d_g <= step:
            if d_g > 0 and free(z, goal, 0.0):
                path[n] = goal
                n += 1
            status = _REACHED
            break
        iterations += 1
        f_row, f_col, clearance2 = _nearest_points_force(q_row, q_col, starts, z.imag, z.real)
        force_r = complex(mu_r * f_col, mu_r * f_row)  # Eq. 13
        force = mu_a / max(d_g, 1.0) ** 3.0 * to_goal - force_r  # Eq. 15, F_a of Eq. 14
        if force == 0:
            break
        z_next = z + step / abs(force) * force
        if not free(z, z_next, clearance2):
            # Sliding: the smallest turn first, both sides of it, then the next.
            slides += 1
            d, found = z_next - z, False
            for p in range(turn_pairs.shape[0]):
                ends = (z + d * turn_pairs[p, 0], z + d * turn_pairs[p, 1])
                ok = [0 <= e.imag <= h - 1 and 0 <= e.real <= w - 1
                      and not _segment_hits(table, window, corners, origin, width, z, e, t)
                      for e in ends]
                if ok[0] or ok[1]:
                    z_next = ends[1] if ok[1] and (
                        not ok[0] or abs(goal - ends[1]) < abs(goal - ends[0])) else ends[0]
                    found = True
                    break
            if not found:
                status = _BLOCKED
                break
        z = z_next
        path[n] = z
        n += 1
        if n > window_steps and abs(z - path[n - 1 - window_steps]) < step:
            break  # oscillating: less than one step of progress in `window` steps
    return path, n, status, iterations, slides


def plan_path(road: np.ndarray, destination: tuple[int, int] | None, cfg: PlanningConfig,
              ground: GroundModel | None = None, *, window: int = 6) -> Plan:
    """APF path from the robot's position to ``destination`` on the refined road map.

    ``road``: ``(H, W)`` ``uint8``, 1 = road. ``destination``: ``(row, col)`` or ``None``
    (then :func:`blocked_plan`). ``cfg``: gains ``mu_r``, ``mu_a``, ``step_px``,
    ``max_iters``, robot width, ``rotate_deg``. ``ground``: for the robot's footprint in
    metres and for ``path_m``. See the module docstring for every rule; the loop itself
    is :func:`_apf_steps`, compiled.
    """
    if destination is None:
        return blocked_plan(road, cfg, ground)
    h, w = road.shape
    step = float(cfg.step_px)
    span = int(math.ceil(step)) + 1  # a step's samples round to rows within span of z's
    footprint = _footprint(road.shape, cfg, ground, span)
    k_rows, k_cols = footprint.k_rows, footprint.k_cols
    r0, c0 = robot_position(road.shape)
    kr, kc = int(k_rows[r0]), int(k_cols[r0])
    if not road[max(r0 - kr, 0):r0 + kr + 1, max(c0 - kc, 0):c0 + kc + 1].all():
        return blocked_plan(road, cfg, ground, destination)  # the start's footprint collides
    obstacle = np.equal(road, 0).view(np.uint8)
    points, starts = _boundaries(obstacle)
    table, offsets, corners, origin = _collision_table(obstacle, footprint.layout)
    samples = int(math.ceil(step))
    t = np.arange(samples + 1) * (1.0 / samples)  # samples <= 1 px apart (np.linspace)
    t[-1] = 1.0
    layout = footprint.layout
    path, n, code, iterations, _ = _apf_steps(
        np.ascontiguousarray(points[:, 0]), np.ascontiguousarray(points[:, 1]), starts,
        table, offsets, corners, origin, layout.width, layout.pad, layout.m_rows,
        layout.m_cols, footprint.reach2, h, w, complex(c0, r0),
        complex(destination[1], destination[0]), float(cfg.mu_a), float(cfg.mu_r), step,
        int(cfg.max_iters), window, t, _TURN_PAIRS)
    status = ("reached", "blocked", "oscillating")[code]
    path_c = path[:n]
    path_px = np.stack([path_c.imag, path_c.real], axis=1)
    path_m = None
    if ground is not None:
        x, y = ground.pixel_to_ground(path_px[:, 0], path_px[:, 1])
        path_m = np.stack([x, y], axis=1)
    rotate = 0.0 if status == "reached" else rotation_towards_more_road(road, cfg)
    dest = (int(destination[0]), int(destination[1]))
    return Plan(status, dest, path_px, path_m, rotate, iterations)


def _reach2(g_rows: np.ndarray, g_cols: np.ndarray, step: float) -> np.ndarray:
    """``(H,)`` float64: a step of length ``step`` from a position on row ``r`` (floored)
    is free without testing its samples when the nearest obstacle pixel lies farther
    than ``sqrt(reach2[r])``: the step plus the half-diagonal of the largest grown
    footprint (+0.5 px rounding) on the rows its samples can round to, ``r - s .. r + s``
    with ``s = ceil(step) + 1``. Per row because a metric footprint is several times
    larger at the bottom of the image than ahead."""
    size = 2 * (int(math.ceil(step)) + 1) + 1
    reach = step + np.hypot(maximum_filter1d(g_rows, size, mode="nearest") + 0.5,
                            maximum_filter1d(g_cols, size, mode="nearest") + 0.5)
    return reach * reach
