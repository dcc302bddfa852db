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
  map; ``d_i``, ``theta_i`` go to each component's **nearest point**. Components
  come from one ``cv2.findContours`` (``RETR_CCOMP``: an outer boundary is one
  8-connected component, exactly as ``cv2.connectedComponents`` counts them, and
  each hole boundary belongs to its parent). A component's nearest point is
  on its boundary, so the force looks only at boundary points, every
  ``boundary_stride``-th along each contour (at most ``stride`` px apart).
* **Angles**: ``theta`` is measured from the robot's forward direction, which is
  up the image (decreasing row), positive towards increasing column (the robot's
  right). ``sin theta`` is the lateral (column) component and ``cos theta`` the
  forward (minus row) component of the unit vector from the robot to the obstacle
  or the destination. In code a 2-D vector is the complex number
  ``lateral + 1j * forward = col - 1j * row``, so ``(sin theta, cos theta) / d^2``
  is ``(q - z) / |q - z|^3``.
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
  width across its row, ``(0, ceil(robot_width_px / 2))``: the image has no
  forward scale, and the paper measures passability the same way, as road breadth
  per row (Eq. 10). With a :class:`GroundModel` it is the ``robot_width_m`` square
  on the ground, ``ceil(robot_width_m / 2 / metres per column)`` and
  ``ceil(robot_width_m / 2 / metres per row)`` (0 at and above the horizon), so
  it shrinks with distance. One integral image per plan answers every footprint
  test in four look-ups, whatever size each row's footprint has: nothing
  full-resolution runs per step. A step is tested at samples at most 1 px apart
  with the footprint of the sample's and its neighbouring rows grown by 1 px,
  which guarantees that every point of the segment, rounded to the nearest pixel,
  is free in the inflated map. Leaving the image counts as a collision; beyond the
  border nothing is assumed (footprints are clipped to the image).
* **Sliding** (ours): when the step along ``F`` would collide, the step turns by
  the smallest multiple of 15 deg, up to 90 deg, that is free (of the two sides,
  the one ending nearer the destination). It is rare with the default gains
  (0.6 % of steps on the sample maps); without it a fixed-step APF stops at the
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

Gains (``PlanningConfig``): on 120 refined sample maps with a destination
(``samples.road_mask`` corridor / scattered / sidewalk, seeds 100-139,
``robot_width_px = 20``, ``step_px = 8``), ``mu_a / mu_r`` = 10, 30, 100, 300, 1000,
3000 reached 62, 88, 88, 86, 92, 89 %; the failures are local minima in front of
wide obstacles (``"oscillating"``). Above 100 the repulsion acts only within a
few pixels and the plans lean on sliding (2-5 % of steps), so the default is
``mu_r = 1, mu_a = 100``: the potential field does the avoiding. A wider robot,
24 px, reached 86 %: the footprint no longer fits rows just ``T`` wide.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from smallobstacle.config import PlanningConfig
from smallobstacle.planning.ground import GroundModel

STATUSES = ("reached", "blocked", "oscillating")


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


def robot_position(shape: tuple[int, int]) -> tuple[int, int]:
    """The robot's pixel ``(row, col)``: bottom row, centre column."""
    return shape[0] - 1, shape[1] // 2


def footprint_half_sides(height: int, cfg: PlanningConfig,
                         ground: GroundModel | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The robot's footprint on each row: half-sides ``(k_rows, k_cols)``, ``(height,)``
    int64 pixels (module docstring): ``(0, ceil(robot_width_px / 2))`` on the image plane;
    with ``ground``, the ``robot_width_m`` square's half-sides in rows and columns."""
    if ground is None:
        k_cols = np.full(height, cfg.robot_width_px / 2.0)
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
                 ground: GroundModel | None = None) -> Plan:
    """The plan when there is no destination: blocked, rotate towards more road."""
    path_m = None if ground is None else np.zeros((0, 2))
    return Plan("blocked", None, np.zeros((0, 2)), path_m, rotation_towards_more_road(road, cfg), 0)


def obstacle_boundaries(road: np.ndarray,
                        boundary_stride: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Boundary points of the obstacles ``o_i`` (8-connected components of non-road).

    Returns ``points``: ``(P,)`` complex128 ``col - 1j * row``, grouped by component,
    and ``starts``: ``(n,)`` int64, the index of each component's first point.
    """
    contours, hierarchy = cv2.findContours((road == 0).view(np.uint8), cv2.RETR_CCOMP,
                                           cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros(0, np.complex128), np.zeros(0, np.int64)
    parent = hierarchy[0, :, 3]
    component = np.where(parent < 0, np.arange(len(contours)), parent)  # hole -> its outer
    order = np.argsort(component, kind="stable")
    # A loop over contours (a few), not points: every stride-th point of each.
    sampled = [contours[i][::boundary_stride, 0, :] for i in order]
    xy = np.concatenate(sampled).astype(np.float64)
    label = np.repeat(component[order], [len(c) for c in sampled])
    starts = np.flatnonzero(np.diff(label, prepend=-1))
    return xy[:, 0] - 1j * xy[:, 1], starts


def attractive_force(z: complex, goal: complex, mu_a: float) -> complex:
    """Eq. 14: ``F_a = mu_a / d_g^2 * (sin theta_g, cos theta_g)``, ``d_g`` clamped to >= 1 px.

    Positions and forces are complex ``lateral + 1j * forward`` (``col - 1j * row``).
    """
    to_goal = goal - z
    return mu_a * to_goal / max(abs(to_goal), 1.0) ** 3


def repulsive_force(z: complex, points: np.ndarray, starts: np.ndarray, mu_r: float) -> complex:
    """Eq. 13: ``F_r = mu_r * sum_i 1 / d_i^2 * (sin theta_i, cos theta_i)`` over the
    obstacles ``o_i`` of :func:`obstacle_boundaries`, each at its nearest point;
    ``d_i`` clamped to >= 1 px. Complex ``lateral + 1j * forward``, like ``z``.

    The nearest point of every obstacle at once: non-negative IEEE doubles order like
    their bit patterns, so each point's index is written into the lowest mantissa bits
    of its distance (a relative change below 1e-11) and one ``np.minimum.reduceat``
    returns each obstacle's smallest distance together with its index.
    """
    if starts.size == 0:
        return 0j
    to_obstacle = points - z
    d = np.abs(to_obstacle)
    low = (1 << max(1, int(d.size - 1).bit_length())) - 1
    keys = (d.view(np.int64) & ~low) | np.arange(d.size)
    nearest = np.minimum.reduceat(keys, starts) & low
    d_i = np.maximum(d[nearest], 1.0)
    return mu_r * complex(np.sum(to_obstacle[nearest] / d_i**3))


_DEFLECTIONS_DEG = np.array([15.0, -15.0, 30.0, -30.0, 45.0, -45.0, 60.0, -60.0,
                             75.0, -75.0, 90.0, -90.0])


def _footprint_test(road: np.ndarray, k_rows: np.ndarray, k_cols: np.ndarray):
    """``collides(samples, margin=1) -> (m,) bool`` for complex pixel positions
    ``col - 1j * row`` inside the image: does the footprint around the sample's nearest
    pixel hold a non-road pixel?

    With ``margin=1`` the footprint is the largest of the sample's and its neighbouring
    rows', grown by one pixel, so a free sample guarantees free pixels (in the inflated
    map) for every point within 0.5 px of it (module docstring). One integral image,
    padded so that no query needs clipping and flattened so that a query is one gather
    of its four corners.
    """
    h, w = road.shape

    def grown(k: np.ndarray) -> np.ndarray:
        g = k.copy()
        np.maximum(g[1:], k[:-1], out=g[1:])
        np.maximum(g[:-1], k[1:], out=g[:-1])
        return g + 1

    pad = int(max(grown(k_rows).max(), grown(k_cols).max())) + 1
    obstacle = cv2.copyMakeBorder((road == 0).view(np.uint8), pad, pad, pad, pad,
                                  cv2.BORDER_CONSTANT, value=0)
    table = cv2.integral(obstacle).ravel()
    width = w + 2 * pad + 1

    def corners(kr: np.ndarray, kc: np.ndarray) -> np.ndarray:
        """``(h, 4)`` flat offsets of the four corners from a row's padded pixel."""
        top, bottom, left, right = pad - kr, pad + kr + 1, pad - kc, pad + kc + 1
        return np.stack([bottom * width + right, top * width + right,
                         bottom * width + left, top * width + left], axis=1)

    offsets = {0: corners(k_rows, k_cols), 1: corners(grown(k_rows), grown(k_cols))}
    sign = np.array([1, -1, -1, 1])

    def collides(samples: np.ndarray, margin: int = 1) -> np.ndarray:
        rows = np.rint(-samples.imag).astype(np.intp)
        centre = rows * width + np.rint(samples.real).astype(np.intp)
        return table[centre[:, None] + offsets[margin][rows]] @ sign > 0

    return collides


def plan_path(road: np.ndarray, destination: tuple[int, int] | None, cfg: PlanningConfig,
              ground: GroundModel | None = None, *, boundary_stride: int = 3,
              window: int = 6) -> Plan:
    """APF path from the robot's position to ``destination`` on the refined road map.

    ``road``: ``(H, W)`` ``uint8``, 1 = road. ``destination``: ``(row, col)`` or ``None``
    (then :func:`blocked_plan`). ``cfg``: gains ``mu_r``, ``mu_a``, ``step_px``,
    ``max_iters``, robot width, ``rotate_deg``. ``ground``: for the robot's footprint in
    metres and for ``path_m``. See the module docstring for every rule.
    """
    if destination is None:
        return blocked_plan(road, cfg, ground)
    h, w = road.shape
    collides = _footprint_test(road, *footprint_half_sides(h, cfg, ground))
    r0, c0 = robot_position(road.shape)
    z = complex(c0, -r0)
    if collides(np.array([z]), margin=0)[0]:  # the robot's own footprint holds an obstacle
        path_m = None if ground is None else np.zeros((0, 2))
        return Plan("blocked", (int(destination[0]), int(destination[1])), np.zeros((0, 2)),
                    path_m, rotation_towards_more_road(road, cfg), 0)
    points, starts = obstacle_boundaries(road, boundary_stride)
    step = float(cfg.step_px)
    t = np.linspace(0.0, 1.0, int(math.ceil(step)) + 1)  # samples <= 1 px apart

    def inside(z: complex) -> bool:
        return 0 <= -z.imag <= h - 1 and 0 <= z.real <= w - 1

    def free(z: complex, z_next: complex) -> bool:
        """Is the step ``z -> z_next`` collision-free (module docstring)?"""
        return inside(z_next) and not collides(z + (z_next - z) * t).any()

    goal = complex(destination[1], -destination[0])
    path = [z]
    status = "oscillating"  # unless reached or blocked within max_iters
    iterations = 0
    while iterations < cfg.max_iters:
        d_g = abs(goal - z)
        if d_g <= step:
            if d_g > 0 and free(z, goal):
                path.append(goal)
            status = "reached"
            break
        iterations += 1
        force_a = attractive_force(z, goal, cfg.mu_a)  # Eq. 14
        force_r = repulsive_force(z, points, starts, cfg.mu_r)  # Eq. 13
        force = force_a - force_r  # Eq. 15
        if force == 0:
            break
        z_next = z + step * force / abs(force)
        if not free(z, z_next):
            z_next = _deflected_step(z, z_next, goal, h, w, t, collides)
            if z_next is None:
                status = "blocked"
                break
        z = z_next
        path.append(z)
        if len(path) > window and abs(z - path[-1 - window]) < step:
            break  # oscillating: less than one step of progress in `window` steps
    path_c = np.asarray(path, np.complex128)
    path_px = np.stack([-path_c.imag, path_c.real], axis=1)
    path_m = None
    if ground is not None:
        x, y = ground.pixel_to_ground(path_px[:, 0], path_px[:, 1])
        path_m = np.stack([x, y], axis=1)
    rotate = 0.0 if status == "reached" else rotation_towards_more_road(road, cfg)
    dest = (int(destination[0]), int(destination[1]))
    return Plan(status, dest, path_px, path_m, rotate, iterations)


def _deflected_step(z: complex, z_next: complex, goal: complex, h: int, w: int,
                    t: np.ndarray, collides) -> complex | None:
    """Ours (not in the paper): when the step along ``F`` collides, slide along the
    obstacle: turn the step by the smallest multiple of 15 deg (up to 90) that is free,
    of the two sides the one ending nearer the goal. ``None`` when no turn is free."""
    ends = z + (z_next - z) * np.exp(1j * np.radians(_DEFLECTIONS_DEG))
    ok = (-ends.imag >= 0) & (-ends.imag <= h - 1) & (ends.real >= 0) & (ends.real <= w - 1)
    samples = z + (np.where(ok, ends, z) - z)[:, None] * t  # outside ends: not tested
    ok &= ~collides(samples.ravel()).reshape(samples.shape).any(axis=1)
    if not ok.any():
        return None
    turn = np.abs(_DEFLECTIONS_DEG)
    smallest = ok & (turn == turn[ok].min())
    return complex(ends[np.flatnonzero(smallest)[np.argmin(np.abs(goal - ends[smallest]))]])
