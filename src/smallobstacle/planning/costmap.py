"""Cost-to-go on a bird's-eye grid round remembered obstacles (beyond the paper).

The paper plans on the image, and the image does not show the ground in front of the
robot's feet (the camera's blind zone, :mod:`smallobstacle.planning.memory`): an
obstacle the robot is passing has left the view, so the image's plan keeps heading
straight through it, and a driver that only vetoes that plan stops in front of it or
rocks back and forth. :func:`cost_to_go` gives the navigation function a robot's local
planner scores its candidate motions with (the dynamic-window approach on a costmap;
:meth:`smallobstacle.sim.drive.Driver.guard` does the scoring):

* **grid** in the robot frame (x forward, y left, metres): ``cell_m`` cells over
  ``x in [-extent_m / 2, extent_m]``, ``y in [-extent_m, extent_m]``. A cell holding one
  of the obstacle ``points`` (the memory's, robot frame) cannot be crossed; a cell
  within ``radius_m`` of one (the robot's half width and a margin, from
  ``cv2.distanceTransform``) costs :data:`NEAR_COST` per cell, so a way past the
  obstacles is always preferred but a robot already that close can still leave; any
  other cell costs :func:`smallobstacle.planning.route.route_costs` (1, rising near
  the inflated cells), and at least :data:`FLAT_COST` where it holds one of the ``flat``
  points (non-road lying flat on the ground: crossed only where that saves more than
  that many times the way round).
* **goal**: ``goal_xy`` clipped into the grid (a point on the image plan's path about
  ``extent_m`` ahead); when that cell is not clear of the robot's radius, the clear
  cell nearest to it.
* **field**: the least cumulative cost from every cell to the goal over 8-connected
  moves (``skimage.graph.MCP_Geometric``, started at the goal, set up once per grid
  shape: planning/search.py), in metres of travel
  (cost x ``cell_m``); ``inf`` where no way leads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from smallobstacle.planning.route import route_costs
from smallobstacle.planning.search import least_costs

NEAR_COST = 20.0  # per cell within the robot's radius of an obstacle point
FLAT_COST = 5.0   # per cell holding a flat non-road point


@dataclass(frozen=True)
class CostToGo:
    """The field ``(ny, nx)`` (metres of travel to the goal, ``inf`` where no way leads)
    of a grid whose cell ``(0, 0)`` has its corner at ``(x0, y0)`` (robot frame)."""

    field: np.ndarray
    x0: float
    y0: float
    cell_m: float

    def at(self, xy: np.ndarray) -> np.ndarray:
        """``(N,)`` cost-to-go at the robot-frame points ``xy`` ``(N, 2)`` (their cells;
        ``inf`` outside the grid)."""
        rows, cols, inside = _cells(xy, self.x0, self.y0, self.cell_m, self.field.shape)
        out = np.full(len(rows), np.inf)
        out[inside] = self.field[rows[inside], cols[inside]]
        return out


def _cells(xy, x0: float, y0: float, cell_m: float, shape: tuple[int, int]):
    """``(rows, cols, inside)`` of the robot-frame points ``xy`` ``(N, 2)`` on the grid."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    rows = np.floor((xy[:, 1] - y0) / cell_m + 1e-9).astype(int)
    cols = np.floor((xy[:, 0] - x0) / cell_m + 1e-9).astype(int)
    inside = (rows >= 0) & (rows < shape[0]) & (cols >= 0) & (cols < shape[1])
    return rows, cols, inside


def cost_to_go(points: np.ndarray, goal_xy, radius_m: float, extent_m: float = 2.0,
               cell_m: float = 0.05, flat: np.ndarray | None = None) -> CostToGo:
    """The :class:`CostToGo` towards ``goal_xy`` round the obstacle ``points`` ``(P, 2)``
    (robot frame, metres), keeping ``radius_m`` from them where it can and off the
    ``flat`` points ``(F, 2)`` where that is not dear (module docstring)."""
    x0, y0 = -extent_m / 2, -extent_m
    nx = int(math.ceil(1.5 * extent_m / cell_m))
    ny = int(math.ceil(2 * extent_m / cell_m))
    occupied = np.zeros((ny, nx), np.uint8)
    rows, cols, inside = _cells(points, x0, y0, cell_m, (ny, nx))
    occupied[rows[inside], cols[inside]] = 1
    distance = cv2.distanceTransform(1 - occupied, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    clear = distance * cell_m > radius_m
    costs = route_costs(clear)
    costs[~clear] = NEAR_COST
    if flat is not None and len(flat):
        f_rows, f_cols, f_inside = _cells(flat, x0, y0, cell_m, (ny, nx))
        f_rows, f_cols = f_rows[f_inside], f_cols[f_inside]
        costs[f_rows, f_cols] = np.maximum(costs[f_rows, f_cols], FLAT_COST)
    costs[occupied == 1] = np.inf
    gx = float(np.clip(goal_xy[0], x0, x0 + nx * cell_m - 1e-6))
    gy = float(np.clip(goal_xy[1], y0, y0 + ny * cell_m - 1e-6))
    g_rows, g_cols, _ = _cells([gx, gy], x0, y0, cell_m, (ny, nx))
    goal = (int(min(g_rows[0], ny - 1)), int(min(g_cols[0], nx - 1)))
    if not clear[goal] and clear.any():
        r, c = np.nonzero(clear)
        k = int(np.argmin(np.hypot(r - goal[0], c - goal[1])))
        goal = (int(r[k]), int(c[k]))
    if not np.isfinite(costs[goal]):
        return CostToGo(np.full((ny, nx), np.inf), x0, y0, cell_m)
    field, _ = least_costs(costs, [goal])
    return CostToGo(field * cell_m, x0, y0, cell_m)
