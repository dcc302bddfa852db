"""Ours (not in the paper): a minimum-cost route when the APF does not reach the destination.

The APF of Sec. 3.4.2 (Eqs. 13-15) stalls in front of an obstacle that stands on the
line to the local destination: the repulsion cancels the attraction (the classic
local minimum, status ``"oscillating"``), or no step up to 90 deg off ``F`` is free
(``"blocked"``). The paper then turns the robot by 15 deg and plans again; in the
closed loop (``smallobstacle simulate``) a robot in a corridor turns back and forth
in front of a brick it could have walked round, because the next frame puts the
brick on the line again. The destination itself is fine: the progressive scan
(Eqs. 9-12) found road wide enough for the robot all the way up to it.

So when the APF fails, :func:`route_plan` searches the same map the APF checks its steps
against: the **inflated map** of :func:`~smallobstacle.planning.apf.inflate_obstacles`
(every pixel whose robot footprint, ``robot_width_m`` square on the ground with a ground
model, else ``robot_width_fraction * w`` across, holds non-road) for the least-cost
8-connected route from the robot's pixel to the destination
(``skimage.graph.MCP_Geometric``, set up once per grid shape: planning/search.py; a
diagonal move costs ``sqrt 2`` times a straight one). A pixel's cost is ``1 +
clearance_weight * exp(-d / clearance_px)``, ``d`` the distance in pixels to the nearest
inflated pixel, so the route keeps off the obstacles' edges where it can. The route is
resampled to one point every ``step_px`` along it (the APF's step). The route ends at
the free pixel reachable from the robot that lies nearest to the destination (the
destination's own pixel can be inflated: the scan asks for ``alpha * w`` of road
breadth, the footprint for its own width): within ``step_px`` of the destination the
plan is ``"reached"`` (the APF's rule); farther, the route replaces the APF's path only
if it ends nearer the destination, and keeps the APF's status and its 15 deg recovery
turn (a driver may follow its free steps). When the robot's own footprint already
collides, the APF's plan stands.

The search runs on a coarse grid (``PlanningConfig.route_cell_px``, 4: 160x120 cells at
640x480, a sixteenth of the pixels), made straight from the road image's integral image
(:func:`free_cells`; the full-resolution inflated map is never built): a cell is free
when its centre pixel is free on the inflated map, the map subsampled every
``route_cell_px`` pixels (the APF itself checks its steps every ``step_px``, 8 px); the
route runs through cell centres (clipped to the image: a plan 181 rows high has a last
row of cells one pixel high), its first point is the robot's pixel itself and its
last the free pixel within a cell of the last centre that lies nearest the destination
(so "reached" is judged on pixels, as the full search does). ``route_cell_px: 1``
searches every pixel; ``bench planning`` reports the cost of both
and how often their plans' statuses agree.

``PlanningConfig.fallback`` switches it: ``"route"`` (the compact config), ``"none"``
(the paper literally; ``configs/paper.yaml``).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import cv2
import numpy as np

from smallobstacle.config import PlanningConfig
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.planning.apf import Plan, footprint_half_sides
from smallobstacle.planning.destination import robot_position
from smallobstacle.planning.search import least_costs

CLEARANCE_WEIGHT = 4.0  # extra cost of a pixel right at an inflated obstacle ...
CLEARANCE_PX = 4.0      # ... falling off with this length scale


def route_costs(free: np.ndarray, cell_px: int = 1) -> np.ndarray:
    """``(H, W)`` float64 costs for the search over ``free`` (``(H, W)`` bool, one entry
    per ``cell_px`` pixels a side): ``inf`` off ``free``, else ``1 + CLEARANCE_WEIGHT *
    exp(-d / CLEARANCE_PX)`` with ``d`` the L2 distance in image pixels to the nearest
    entry that is not free."""
    d = cv2.distanceTransform(free.view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    costs = np.full(free.shape, np.inf)
    costs[free] = 1.0 + CLEARANCE_WEIGHT * np.exp(
        -d[free].astype(np.float64) * cell_px / CLEARANCE_PX)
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


def box_corners(shape: tuple[int, int], k_rows: np.ndarray, k_cols: np.ndarray,
                rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """``(4, ...)`` int64: for pixels ``(rows, cols)`` of an ``(H, W)`` image (int arrays,
    broadcast together), the flat indices into its integral image (``(H + 1, W + 1)``,
    row-major) of the corners of the robot's footprint there, the box of half-sides
    ``(k_rows[row], k_cols[row])`` (``(H,)`` per row, :func:`~smallobstacle.planning.apf.
    footprint_half_sides`) clipped to the image: the box's sum is ``t[c[0]] - t[c[1]] -
    t[c[2]] + t[c[3]]`` on the flat table ``t`` (:func:`box_free`)."""
    h, w = shape
    kr, kc = k_rows[rows], k_cols[rows]
    r0, r1 = np.maximum(rows - kr, 0), np.minimum(rows + kr, h - 1) + 1
    c0, c1 = np.maximum(cols - kc, 0), np.minimum(cols + kc, w - 1) + 1
    r0, r1 = r0 * (w + 1), r1 * (w + 1)
    return np.stack(np.broadcast_arrays(r1 + c1, r0 + c1, r1 + c0, r0 + c0))


def box_free(table: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Whether the boxes of :func:`box_corners` ``corners`` hold no non-road pixel:
    their sums on ``table``, the integral image of non-road (``cv2.integral``)."""
    t = table.ravel()
    return (t[corners[0]] - t[corners[1]] - t[corners[2]] + t[corners[3]]) == 0


def free_pixels(table: np.ndarray, k_rows: np.ndarray, k_cols: np.ndarray,
                rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Whether the robot's footprint fits at pixels ``(rows, cols)`` (int arrays, broadcast
    together): the box of half-sides ``(k_rows[row], k_cols[row])`` (``(H,)`` per row,
    :func:`~smallobstacle.planning.apf.footprint_half_sides`) holds no non-road pixel, read
    from ``table``, the integral image of non-road (``cv2.integral``, ``(H + 1, W + 1)``).
    On every pixel this is ``~inflate_obstacles``; on a few it costs a few box sums."""
    shape = (table.shape[0] - 1, table.shape[1] - 1)
    return box_free(table, box_corners(shape, k_rows, k_cols, rows, cols))


def robot_collides(road: np.ndarray, k_rows: np.ndarray, k_cols: np.ndarray) -> bool:
    """Whether the robot's footprint at its own pixel (:func:`~smallobstacle.planning.
    destination.robot_position`; half-sides ``k_rows``, ``k_cols`` ``(H,)`` per row) holds
    a non-road pixel of ``road``: then no route starts."""
    r, c = robot_position(road.shape)
    kr, kc = int(k_rows[r]), int(k_cols[r])
    return not road[max(r - kr, 0):r + kr + 1, max(c - kc, 0):c + kc + 1].all()


def _cell_centres(shape: tuple[int, int], cell_px: int) -> tuple[np.ndarray, np.ndarray]:
    """``(rows (hc, 1), cols (1, wc))``: the centre pixels (``c // 2`` into each cell of
    ``cell_px`` pixels a side, clipped to the image) of an ``(H, W)`` image's cells."""
    h, w = shape
    rows = np.minimum(np.arange(0, h, cell_px) + cell_px // 2, h - 1)[:, None]
    cols = np.minimum(np.arange(0, w, cell_px) + cell_px // 2, w - 1)[None, :]
    return rows, cols


def free_cells(table: np.ndarray, k_rows: np.ndarray, k_cols: np.ndarray,
               cell_px: int) -> np.ndarray:
    """``(ceil(H / c), ceil(W / c))`` bool: the cells of ``cell_px`` pixels a side whose
    centre pixel (``c // 2`` into the cell, clipped to the image) is free
    (:func:`free_pixels`); ``cell_px = 1`` is exactly ``~inflate_obstacles``."""
    shape = (table.shape[0] - 1, table.shape[1] - 1)
    return free_pixels(table, k_rows, k_cols, *_cell_centres(shape, cell_px))


class _Cells(NamedTuple):
    """The footprint's tables for the route on one image shape, config and ground model."""

    k_rows: np.ndarray   # (H,) int64 half-sides, footprint_half_sides (read-only)
    k_cols: np.ndarray
    corners: np.ndarray  # (4, hc, wc) box_corners of the cell centres (read-only)


@functools.lru_cache(maxsize=16)
def _cells(shape: tuple[int, int], cfg: PlanningConfig, ground: GroundModel | None,
           cell_px: int) -> _Cells:
    """The :class:`_Cells` of ``(H, W)`` road images; cached, as the pipeline plans frame
    after frame with the same ones (``free_cells`` is ``box_free(table, corners)``)."""
    k_rows, k_cols = footprint_half_sides(shape, cfg, ground)
    corners = box_corners(shape, k_rows, k_cols, *_cell_centres(shape, cell_px))
    for table in (k_rows, k_cols, corners):
        table.setflags(write=False)
    return _Cells(k_rows, k_cols, corners)


def _search(grid: np.ndarray, start: tuple[int, int], destination: tuple[int, int],
            cell_px: int, shape: tuple[int, int]) -> tuple[np.ndarray, float]:
    """The least-cost route on ``grid`` (free cells of ``cell_px`` of an ``(H, W)``
    ``shape`` image, :func:`free_cells`; the cell holding the pixel ``start`` free) from
    that cell to the reachable cell whose centre lies nearest ``destination``: ``(points,
    miss)``, the route's cell centres ``(N, 2)`` in image pixels (clipped to the image, as
    :func:`free_cells` tests them; the first is ``start`` itself) and the end's distance
    to ``destination`` in pixels."""
    cumulative, mcp = least_costs(route_costs(grid, cell_px),
                                  [(start[0] // cell_px, start[1] // cell_px)])
    centre_rows, centre_cols = (c.ravel() for c in _cell_centres(shape, cell_px))
    dr = centre_rows.astype(np.float64) - destination[0]
    dc = centre_cols.astype(np.float64) - destination[1]
    gap2 = np.add.outer(dr * dr, dc * dc)  # squared distances, exact on whole pixels
    gap2[cumulative == np.inf] = np.inf  # unreached (the start's cell is reached)
    row, col = divmod(int(np.argmin(gap2)), grid.shape[1])  # row-major first on a tie
    cells = np.asarray(mcp.traceback((row, col)), np.int64)
    points = np.column_stack([centre_rows[cells[:, 0]], centre_cols[cells[:, 1]]])
    points = points.astype(np.float64)
    points[0] = start
    return points, float(np.hypot(dr[row], dc[col]))


def _nearer_end(table: np.ndarray, k_rows: np.ndarray, k_cols: np.ndarray,
                end: np.ndarray, destination: tuple[int, int], cell_px: int
                ) -> tuple[np.ndarray, float] | None:
    """The free pixel within one cell of the coarse route's ``end`` (a cell centre) that
    lies nearest ``destination``, with its distance, if nearer than ``end``: the end as
    the full-resolution search would find it, on ``(2 c + 1)^2`` box sums."""
    h, w = table.shape[0] - 1, table.shape[1] - 1
    r, c = int(end[0]), int(end[1])
    rows = np.arange(max(r - cell_px, 0), min(r + cell_px, h - 1) + 1)[:, None]
    cols = np.arange(max(c - cell_px, 0), min(c + cell_px, w - 1) + 1)[None, :]
    free = free_pixels(table, k_rows, k_cols, rows, cols)
    gap = np.where(free, np.hypot(rows - destination[0], cols - destination[1]), np.inf)
    i, j = np.unravel_index(int(np.argmin(gap)), gap.shape)
    if not np.isfinite(gap[i, j]):
        return None
    return np.array([rows[i, 0], cols[0, j]], np.float64), float(gap[i, j])


def route_plan(road: np.ndarray, destination: tuple[int, int], cfg: PlanningConfig,
               ground: GroundModel | None = None, apf: Plan | None = None) -> Plan | None:
    """The least-cost route from the robot's pixel towards ``destination`` ``(row, col)``
    on the refined ``road`` (``(H, W)`` uint8, 1 = road) among the pixels the robot's
    footprint fits (module docstring). It ends at the free pixel reachable from the
    robot nearest to the destination (the destination itself when it is free; on cells,
    the nearest free pixel within a cell of the nearest cell):
    ``"reached"`` when that lies within ``cfg.step_px`` of it (the APF's own rule);
    otherwise the route is returned with ``apf``'s status and recovery turn, and only
    when it ends nearer the destination than ``apf``'s path. None when no route is
    better than ``apf``'s plan, or the robot's footprint already collides.
    ``path_px`` ``(N, 2)`` ``(row, col)`` one ``cfg.step_px`` apart, ``path_m`` from
    ``ground`` as the APF's. The search runs on cells of ``cfg.route_cell_px``."""
    cell = cfg.route_cell_px
    cells = _cells(road.shape, cfg, ground, cell)
    k_rows, k_cols = cells.k_rows, cells.k_cols
    table = cv2.integral((road == 0).view(np.uint8))
    start = robot_position(road.shape)
    grid = box_free(table, cells.corners)  # free_cells(table, k_rows, k_cols, cell)
    if robot_collides(road, k_rows, k_cols) or not grid[start[0] // cell, start[1] // cell]:
        return None  # the robot's footprint already collides (or its cell does)
    points, miss = _search(grid, start, destination, cell, road.shape)
    if cell > 1:
        nearer = _nearer_end(table, k_rows, k_cols, points[-1], destination, cell)
        if nearer is not None and nearer[1] < miss:
            points, miss = np.vstack([points, nearer[0]]), nearer[1]
    reached = miss <= cfg.step_px
    if not reached and apf is not None and len(apf.path_px):
        if miss >= float(np.hypot(*(apf.path_px[-1] - destination))):
            return None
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
