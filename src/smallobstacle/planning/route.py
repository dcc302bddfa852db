"""Ours (not in the paper): a minimum-cost route when the APF does not reach the destination.

The APF of Sec. 3.4.2 (Eqs. 13-15) stalls in front of an obstacle that stands on the
line to the local destination: the repulsion cancels the attraction (the classic
local minimum, status ``"oscillating"``), or no step up to 90 deg off ``F`` is free
(``"blocked"``). The paper then turns the robot by 15 deg and plans again; in the
closed loop (``smallobstacle simulate``) a robot in a corridor turns back and forth
in front of a brick it could have walked round, because the next frame puts the
brick on the line again. The destination itself is fine: the progressive scan
(Eqs. 9-12) found road wide enough for the robot all the way up to it.

So when the APF fails, :func:`route_plan` searches the same map the APF checks its
steps against: the **inflated map** of :func:`~smallobstacle.planning.apf.
inflate_obstacles` (every pixel whose robot footprint, ``robot_width_m`` square on the
ground with a ground model, else ``robot_width_fraction * w`` across, holds non-road)
for the least-cost 8-connected route from the robot's pixel to the destination
(``skimage.graph.MCP_Geometric``; a diagonal move costs ``sqrt 2`` times a straight
one). A pixel's cost is ``1 + clearance_weight * exp(-d / clearance_px)``, ``d`` the
distance in pixels to the nearest inflated pixel, so the route keeps off the obstacles'
edges where it can. The route is resampled to one point every ``step_px`` along it
(the APF's step). The route ends at the free pixel reachable from the robot that lies
nearest to the destination (the destination's own pixel can be inflated: the scan
asks for ``alpha * w`` of road breadth, the footprint for its own width): within
``step_px`` of the destination the plan is ``"reached"`` (the APF's rule); farther, the
route replaces the APF's path only if it ends nearer the destination, and keeps the
APF's status and its 15 deg recovery turn (a driver may follow its free steps). When
the robot's own footprint already collides, the APF's plan stands.

``PlanningConfig.fallback`` switches it: ``"route"`` (the compact config), ``"none"``
(the paper literally; ``configs/paper.yaml``).
"""

from __future__ import annotations

import cv2
import numpy as np
from skimage.graph import MCP_Geometric

from smallobstacle.config import PlanningConfig
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.planning.apf import Plan, footprint_half_sides, inflate_obstacles
from smallobstacle.planning.destination import robot_position

CLEARANCE_WEIGHT = 4.0  # extra cost of a pixel right at an inflated obstacle ...
CLEARANCE_PX = 4.0      # ... falling off with this length scale


def route_costs(free: np.ndarray) -> np.ndarray:
    """``(H, W)`` float64 costs for the search over ``free`` (``(H, W)`` bool): ``inf`` off
    ``free``, else ``1 + CLEARANCE_WEIGHT * exp(-d / CLEARANCE_PX)`` with ``d`` the L2
    distance (pixels) to the nearest pixel that is not free."""
    d = cv2.distanceTransform(free.view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    costs = 1.0 + CLEARANCE_WEIGHT * np.exp(-d.astype(np.float64) / CLEARANCE_PX)
    costs[~free] = np.inf
    return costs


def resample(points: np.ndarray, step: float) -> np.ndarray:
    """``(N, 2)`` points every ``step`` along the polyline ``points`` ``(M, 2)`` (its first
    and last point kept)."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    along = np.concatenate(([0.0], np.cumsum(seg)))
    if along[-1] == 0:
        return points[:1].astype(np.float64)
    at = np.append(np.arange(0.0, along[-1], step), along[-1])
    if len(at) > 2 and at[-1] - at[-2] < 1e-9:
        at = at[:-1]
    return np.stack([np.interp(at, along, points[:, k]) for k in range(2)], axis=1)


def route_plan(road: np.ndarray, destination: tuple[int, int], cfg: PlanningConfig,
               ground: GroundModel | None = None, apf: Plan | None = None) -> Plan | None:
    """The least-cost route from the robot's pixel towards ``destination`` ``(row, col)``
    on the refined ``road`` (``(H, W)`` uint8, 1 = road) among the pixels the robot's
    footprint fits (module docstring). It ends at the free pixel reachable from the
    robot nearest to the destination (the destination itself when it is free):
    ``"reached"`` when that lies within ``cfg.step_px`` of it (the APF's own rule);
    otherwise the route is returned with ``apf``'s status and recovery turn, and only
    when it ends nearer the destination than ``apf``'s path. None when no route is
    better than ``apf``'s plan, or the robot's footprint already collides.
    ``path_px`` ``(N, 2)`` ``(row, col)`` one ``cfg.step_px`` apart, ``path_m`` from
    ``ground`` as the APF's."""
    k_rows, k_cols = footprint_half_sides(road.shape, cfg, ground)
    free = ~inflate_obstacles(road, k_rows, k_cols)
    start = robot_position(road.shape)
    if not free[start]:
        return None
    mcp = MCP_Geometric(route_costs(free), fully_connected=True)
    cumulative, _ = mcp.find_costs([start])
    rows, cols = np.nonzero(np.isfinite(cumulative))
    gap = np.hypot(rows - destination[0], cols - destination[1])
    best = int(np.argmin(gap))  # row-major first on a tie
    end, miss = (int(rows[best]), int(cols[best])), float(gap[best])
    reached = miss <= cfg.step_px
    if not reached and apf is not None and len(apf.path_px):
        if miss >= float(np.hypot(*(apf.path_px[-1] - destination))):
            return None
    points = np.asarray(mcp.traceback(end), np.float64)
    if len(points) < 2:
        return None
    path_px = resample(points, float(cfg.step_px))
    path_m = None
    if ground is not None:
        x, y = ground.pixel_to_ground(path_px[:, 0], path_px[:, 1])
        path_m = np.stack([x, y], axis=1)
    dest = (int(destination[0]), int(destination[1]))
    if reached:
        return Plan("reached", dest, path_px, path_m, 0.0, len(path_px) - 1)
    status = apf.status if apf is not None else "blocked"
    rotate = apf.rotate_deg if apf is not None else float(cfg.rotate_deg)
    return Plan(status, dest, path_px, path_m, rotate, len(path_px) - 1)


def with_fallback(plan: Plan, road: np.ndarray, destination: tuple[int, int] | None,
                  cfg: PlanningConfig, ground: GroundModel | None = None) -> Plan:
    """``plan`` (the APF's on ``road`` towards ``destination``), or the route of
    :func:`route_plan` in its place when ``cfg.fallback == "route"``, the APF did not
    reach a destination it had and the route does better."""
    if cfg.fallback != "route" or plan.status == "reached" or destination is None:
        return plan
    return route_plan(road, destination, cfg, ground, plan) or plan
