"""The ground-truth walking route: five simulated annotators and their mean (Sec. 4).

The paper's small obstacle dataset has, "for each image, walking routes ... labeled
by five people. The reasonable ground truth of path plan is obtained by their mean."
Here each person is a planner on the **true** obstacle map:

* free space is ``road = (label == 0)``; obstacles, others and ignore are blocked;
* the route runs from the robot's pixel (bottom row, centre column, ``(h - 1, w // 2)``)
  to the local destination of Eqs. 9-12 (``planning.destination.local_destination``,
  ``rule="reachable"``) computed on the true road;
* annotator ``k`` walks the least-cost 8-connected route (``skimage.graph.MCP_Geometric``)
  through the cost ::

      c_k(p) = (1 + w_k / (D(p) + eps)) * exp(sigma * n_k(p))

  with ``D`` the distance to the nearest blocked cell (``cv2.distanceTransform`` on the
  coarse planning grid below, so in cells of ``cell_px`` pixels), ``w_k`` the
  annotator's clearance preference in the same cells (``CLEARANCE_CELLS``: from "cut
  close" to "keep well clear"), ``eps`` = ``EPS`` cells, and ``n_k`` a smooth
  unit-variance noise field of its own (hand tremor and taste), so the five routes
  differ a little and none touches an obstacle;
* each route is resampled to ``n_points`` points equally spaced in arc length, from the
  robot to the destination, and the ground truth is their point-wise mean (equal
  arc-length fractions).

Where annotators pass an obstacle on different sides, the point-wise mean of all five
would cut through it; as people would agree on the side, the mean is then taken over
the largest majority (at least three, the earliest annotators on ties) whose mean stays
on the road. ``annotators`` always lists all five routes.

For speed the planning runs on a grid reduced by an integer factor (``cell_px``, about
``w / 160``); a coarse cell is blocked if any of its pixels is, so coarse routes stay on
full-resolution road. The first and last points are the exact robot and destination
pixels; the robot's and the destination's own cells are always free, so within one cell
of either end a route can graze a blocked pixel (1 of 300 generated routes at 640x480,
by 2 pixels next to its destination).

Without a destination (the robot is blocked, Eq. 10 gives none) or when the
destination cannot be reached, there is no route: :func:`walking_route` returns ``None``
and the generator writes no ``path/`` file for that frame.
"""

from __future__ import annotations

from itertools import combinations

import cv2
import numpy as np
from skimage.graph import MCP_Geometric

from smallobstacle.evaluation.metrics import polyline_touches
from smallobstacle.labels import ROAD
from smallobstacle.planning.destination import local_destination, robot_position

CLEARANCE_CELLS = (2.0, 4.0, 8.0, 14.0, 24.0)  # w_k, in coarse cells of cell_px (~w/160) px
NOISE_SIGMA = 0.25    # sigma: strength of each annotator's smooth cost noise
NOISE_SCALE = 0.06    # correlation length of that noise, as a fraction of the width
EPS = 0.5             # eps of the clearance cost, cells


def smooth_noise(shape: tuple[int, int], scale_px: float, rng: np.random.Generator) -> np.ndarray:
    """``(H, W)`` float32 Gaussian-smoothed white noise normalised to unit std."""
    field = rng.standard_normal(shape).astype(np.float32)
    field = cv2.GaussianBlur(field, (0, 0), max(scale_px, 0.5), borderType=cv2.BORDER_REFLECT)
    return field / max(float(field.std()), 1e-6)


def resample(route: np.ndarray, n_points: int) -> np.ndarray:
    """``(N, 2)`` polyline -> ``(n_points, 2)`` points equally spaced in arc length."""
    route = np.asarray(route, np.float64)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(route, axis=0), axis=1))])
    if s[-1] == 0:
        return np.repeat(route[:1], n_points, axis=0)
    t = np.linspace(0.0, s[-1], n_points)
    return np.stack([np.interp(t, s, route[:, 0]), np.interp(t, s, route[:, 1])], axis=1)


def majority_mean(routes: list[np.ndarray], road: np.ndarray) -> np.ndarray:
    """Point-wise mean of ``routes`` (each ``(n, 2)``), or of the largest majority whose
    mean stays on ``road`` (module docstring); all of them when no subset does."""
    k = len(routes)
    stack = np.stack(routes)
    for size in range(k, k // 2, -1):
        for subset in combinations(range(k), size):
            mean = stack[list(subset)].mean(axis=0)
            if not polyline_touches(road == 0, mean):  # the mean stays on the road
                return mean
    return stack.mean(axis=0)


def walking_route(label: np.ndarray, seed: int = 0, alpha: float = 1 / 24,
                  n_points: int = 32, destination: tuple[int, int] | None = None,
                  clearance: tuple[float, ...] = CLEARANCE_CELLS,
                  cell_px: int | None = None) -> dict | None:
    """The ground-truth walking route of one frame, as ``path/NNNNNN.json`` content.

    ``label``: ``(H, W)`` uint8 stage-2 labels (0 road). ``seed`` fixes the annotators'
    noise. ``alpha``: T = alpha * w of Eq. 10. ``destination``: ``(row, col)``, default the
    reachable local destination of the true road. ``clearance``: the annotators' ``w_k``,
    in coarse cells; ``cell_px``: the coarse cell's side in pixels (default
    ``round(w / 160)``, at least 1). Returns ``{"annotators": [route_k],
    "mean": route}`` with routes as lists of ``[row, col]`` floats (rounded to 0.01 px),
    ``n_points`` each from the robot ``(h - 1, w // 2)`` to the destination, or ``None``
    when there is no destination or it cannot be reached.
    """
    road = (np.asarray(label) == ROAD).view(np.uint8)
    h, w = road.shape
    robot = robot_position(road.shape)
    if destination is None:
        destination = local_destination(road, alpha, rule="reachable")  # from `robot`
    if destination is None:
        return None
    cell = cell_px or max(1, round(w / 160))
    hc, wc = -(-h // cell), -(-w // cell)
    padded = np.zeros((hc * cell, wc * cell), np.uint8)
    padded[:h, :w] = road
    free = padded.reshape(hc, cell, wc, cell).min(axis=(1, 3))  # blocked if any pixel is
    start = (robot[0] // cell, robot[1] // cell)
    end = (destination[0] // cell, destination[1] // cell)
    free[start], free[end] = 1, 1
    clearance_map = cv2.distanceTransform(free, cv2.DIST_L2, 5)
    rng = np.random.default_rng(seed)
    routes = []
    for w_k in clearance:
        noise = smooth_noise((hc, wc), NOISE_SCALE * wc, rng)
        cost = (1.0 + w_k / (clearance_map + EPS)) * np.exp(NOISE_SIGMA * noise)
        cost[free == 0] = np.inf
        mcp = MCP_Geometric(cost, fully_connected=True)
        total, _ = mcp.find_costs([start], [end], find_all_ends=False)
        if not np.isfinite(total[end]):
            return None
        cells = np.asarray(mcp.traceback(end), np.float64)
        points = cells * cell + (cell - 1) / 2.0
        points[0], points[-1] = robot, destination
        routes.append(resample(points, n_points))
    mean = majority_mean(routes, road)

    def as_list(route: np.ndarray) -> list[list[float]]:
        return np.round(route, 2).tolist()

    return {"annotators": [as_list(r) for r in routes], "mean": as_list(mean)}
