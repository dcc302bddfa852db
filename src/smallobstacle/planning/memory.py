"""Obstacle memory for the camera's blind zone (beyond the paper).

The paper plans on one frame. A camera 1.2 m up and pitched 15 deg down (the simulated
robot's, 320x240) first sees the ground 1.46 m ahead of the robot's centre, so an
obstacle the robot is passing leaves the view while it is still in front of the
footprint; in closed-loop runs
(``smallobstacle simulate``) every collision was with an obstacle the last frame did not
show. :class:`ObstacleMemory` keeps what the planner avoided and checks the motion the
robot is about to make against it, as a robot's local costmap does:

* **update** (each frame): the non-road pixels of the segmenter's binary road image
  (before the morphology, which thins small obstacles) below the horizon (every
  ``stride``-th pixel): with ``borders`` (the default) all of them, the walls, furniture,
  grass and kerbs that bound the road too, since the robot passing a cabinet or turning
  beside a wall has them in the blind zone as much as a brick; without, only
  :func:`smallobstacle.roi.predicted_obstacles` (non-road inside the road's Eq. 3 ROI,
  the rule ``eval`` uses). Each becomes a point on the ground where the thing it shows
  stands, stored in the odometry frame (the robot's pose ``(x, y, yaw)``): with the
  frame's ``depth``, the 3-D point under the pixel (:meth:`~smallobstacle.geometry.ground.
  GroundModel.pixel_to_robot`; only points lower than ``max_height_m``, the robot's
  height, so not the ceiling), which is exact for any shape. The pixel's ray projected
  onto the ground with the camera model
  (:class:`~smallobstacle.geometry.ground.GroundModel`) puts a pixel above the ground
  (the top of an obstacle, a wall) *behind* the thing it belongs to (a ball's bulge or
  a table's edge stands in front of its projection), so a pixel without a reading
  takes the nearest reading within ``window_px`` (stereo leaves holes on small
  obstacles; their own face is the nearest surface around), and its ray's ground point
  only where there is none or it lies below the ground. A
  non-road pixel without a reading whose run of such pixels reaches the image's left or
  right edge (:func:`unread_edges`) is neither stored nor counts as seeing a stored
  point: that is the sensor's blind band, not a thing seen (an active-stereo camera
  such as Intel's D400 reads nothing in its leftmost ``f b / z`` columns, which the
  second imager does not see; a registered Kinect's depth has empty borders); placed at
  their rays' ground points, or at the floor reading beside them, those columns drew a
  wall along the left edge of every view, and the robot turning left beside a cabinet
  in the shift world walled itself in. Only as many columns from the edge as a stereo
  band can cover count: ``f b / z`` with the row's first reading from that edge at
  ``z``, for a baseline up to :data:`BAND_BASELINE_M`, plus :data:`BAND_SLACK_PX` (a lamp
  post nearer than the minimum range reads nothing, fills the left of the view with the
  floor read beyond it, and stays an obstacle past that width). What such a run cuts
  off elsewhere is a depth edge's sliver or a dark surface's dropouts, whose readings
  around them are stored. A
  non-road pixel the depth puts within ``flat_m`` of the ground (2.5 cm: half the
  smallest obstacle, about 4 sigma of the structured-light sensor's height noise 2 m
  ahead), with all non-road within the window as flat, lies flat on it: a marking or a
  stain the segmenter took for an obstacle, a patch of floor it did not call road,
  grass beside the walkway (the low rim of an obstacle, next to its raised top, does
  not). Nothing stands there
  to touch, so it is kept apart (``flat_points``): the detour avoids it where it can but
  may cross it (a costmap's minimum obstacle height, with the semantics as a cost);
  everything higher stays an obstacle, and so does any pixel, road or not, the depth
  puts more than ``drop_m`` below the ground (a drop: the kerb down to the car road,
  which the segmenter may call road; up to ``drop_range_m``, 3 m of depth: farther, that
  is the sensor's noise as often, the costmap cloud's rule). A
  stored point the current frame sees again (it projects inside the image, below the
  horizon, and the pixel's depth reading, if any, reaches the point's range: one that
  stands more than ``FLAT_M`` above the ground there lies on something nearer, which
  hides the point, and a hidden point is unseen and kept like one out of view, its
  ``hold_s`` clock not renewed) is replaced by what the frame shows there, except
  that one last seen as an obstacle less than ``hold_s`` ago is kept (a detection that
  flickers from frame to frame, or that the morphology thins, is not forgotten at
  once); points farther than ``keep_m`` from the robot are dropped, and of the points
  in one 2 cm cell only the newest is kept (:func:`thin`: a wall seen in many frames
  is not stored many times over; the guard's 3 cm margin covers the cell).
* **volumes**: the camera sees an obstacle's faces, not its back, so each point placed
  by a reading also blocks ``behind_m`` (0.3 m by default, a brick's or a carton's
  depth; 0: faces only) behind it along the viewing direction (from the robot's
  position when it was seen), one point per ``CELL_M``: a detour round a remembered box
  cannot cut into the side the camera never saw. While the face stands in front of
  them they are hidden (kept); a later frame that sees road there replaces them like any
  stored point.
* **hits** (each command): whether the robot's footprint rectangle, grown by
  ``margin_m``, covers a stored point at any of the poses of a motion
  (:func:`footprint_hits`; :meth:`ObstacleMemory.near` narrows the points to those a
  motion can reach first).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from smallobstacle.frame import InputError
from smallobstacle.geometry.cloud import DROP_M, DROP_RANGE_M, FLAT_M
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.roi import predicted_obstacles

CELL_M = 0.02   # one remembered point per cell of this size (the newest)
# FLAT_M: non-road measured within this of the ground lies flat: crossed at a cost;
# DROP_M: any pixel measured this far below the ground, up to DROP_RANGE_M of depth, is a
# drop: an obstacle (one rule with the costmap cloud, smallobstacle.geometry.cloud)
WINDOW_PX = 9   # a pixel without depth takes the nearest reading this close; flat needs all flat
BEHIND_M = 0.3  # a measured face point blocks this much behind it (the unseen volume)
BAND_BASELINE_M = 0.1  # the widest stereo baseline whose band unread_edges allows (D455: 95 mm)
BAND_SLACK_PX = 8.0    # and this many columns more (the depth edge's own dropouts beside it)


def robot_frame(points: np.ndarray, states) -> tuple[np.ndarray, np.ndarray]:
    """Odometry-frame ``points`` ``(P, 2)`` seen from each robot pose of ``states``
    ``(N, 3)`` (x, y, yaw; one pose as ``(3,)``): ``(along, across)``, each ``(N, P)``
    metres, x forward and y left."""
    states = np.asarray(states, np.float64).reshape(-1, 3)
    dx = points[None, :, 0] - states[:, None, 0]
    dy = points[None, :, 1] - states[:, None, 1]
    c, s = np.cos(states[:, None, 2]), np.sin(states[:, None, 2])
    return c * dx + s * dy, -s * dx + c * dy


def odometry_frame(xy: np.ndarray, state) -> np.ndarray:
    """Robot-frame points ``xy`` ``(P, 2)`` (x forward, y left, metres) seen from the pose
    ``state`` ``(x, y, yaw)``, in the odometry frame: ``(P, 2)`` (the inverse of
    :func:`robot_frame`)."""
    x0, y0, yaw = (float(v) for v in state)
    c, s = math.cos(yaw), math.sin(yaw)
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    return np.column_stack([x0 + c * xy[:, 0] - s * xy[:, 1], y0 + s * xy[:, 0] + c * xy[:, 1]])


def in_footprint(points: np.ndarray, states, length_m: float, width_m: float,
                 margin_m: float = 0.0) -> np.ndarray:
    """``(N, P)`` bool: which of ``points`` ``(P, 2)`` (odometry frame) the ``length_m x
    width_m`` footprint centred on the robot, grown by ``margin_m`` on every side, covers
    at each pose of ``states`` ``(N, 3)`` (x, y, yaw; one pose as ``(3,)``)."""
    along, across = robot_frame(points, states)
    return (np.abs(along) <= length_m / 2 + margin_m) & (np.abs(across) <= width_m / 2 + margin_m)


def footprint_hits(points: np.ndarray, states, length_m: float, width_m: float,
                   margin_m: float = 0.0) -> bool:
    """Whether the footprint of :func:`in_footprint` covers one of ``points`` at any pose
    of ``states``."""
    if not len(points):
        return False
    return bool(in_footprint(points, states, length_m, width_m, margin_m).any())


def unread_edges(depth: np.ndarray, obstacle: np.ndarray, focal_px: float,
                 baseline_m: float = BAND_BASELINE_M, slack_px: float = BAND_SLACK_PX
                 ) -> np.ndarray:
    """``(H, W)`` bool: the sensor's blind band (module docstring). The ``obstacle``
    ``(H, W)`` (non-road) pixels without a reading in ``depth`` ``(H, W)`` (metres; 0 or
    NaN: none) that are 4-connected, through such pixels, to the image's left or right
    column, and no farther from that column than a stereo pair's band can be: a pair of
    baseline ``b`` misses the ``f b / z`` columns next to the edge, ``z`` the depth beside
    the band, so in each row at most ``focal_px baseline_m / z + slack_px``, with ``z`` the
    row's first reading from that edge (a row without any: the whole row). Unread road
    between them and the edge (the far floor outdoors) keeps an obstacle the segmenter saw
    on it; a thing nearer than the sensor's minimum range, unread and reaching the edge
    with the floor read behind it, stays an obstacle beyond the band's width."""
    d = np.asarray(depth, np.float32)
    read = np.isfinite(d) & (d > 0)
    unread = (~read & obstacle).astype(np.uint8)
    _, ids = cv2.connectedComponents(unread, connectivity=4)

    def left_band(ids: np.ndarray, read: np.ndarray, d: np.ndarray) -> np.ndarray:
        """The band at the left edge (the right one: the same on the mirrored arrays)."""
        h, w = d.shape
        touching = np.zeros(int(ids.max()) + 1, bool)
        touching[ids[:, 0]] = True
        touching[0] = False  # the read pixels and the road
        z = d[np.arange(h), np.argmax(read, axis=1)]  # the row's first reading
        width = np.where(read.any(axis=1), focal_px * baseline_m / np.maximum(z, 1e-6)
                         + slack_px, w)
        return touching[ids] & (np.arange(w)[None, :] < width[:, None])

    return left_band(ids, read, d) | left_band(ids[:, ::-1], read[:, ::-1], d[:, ::-1])[:, ::-1]


def thin(points: np.ndarray, seen_s: np.ndarray, cell_m: float = CELL_M):
    """``(points, seen_s)`` with one point left in each ``cell_m`` square cell of the
    plane: the last one in the arrays (the newest), in their order."""
    if not len(points):
        return points, seen_s
    cells = np.floor(points / cell_m).astype(np.int64)
    key = cells[:, 0] * (1 << 32) + cells[:, 1]
    _, last = np.unique(key[::-1], return_index=True)
    keep = np.sort(len(key) - 1 - last)
    return points[keep], seen_s[keep]


class ObstacleMemory:
    """Ground points (metres, odometry frame) of the obstacles seen in past frames.

    ``ground``: the camera model of the frames; ``keep_m``: points farther than this from
    the robot are forgotten; ``hold_s``: a point seen as an obstacle is kept this long
    even where later frames see road; ``stride``: every ``stride``-th pixel row and
    column is used; ``borders``: all non-road, not only the obstacles inside the ROI;
    ``max_height_m``: points measured higher than this (with depth) are not obstacles;
    ``flat_m``: a non-road pixel measured within this of the ground lies flat on it and
    goes to ``flat_points`` (0: all are obstacles); ``window_px`` (odd; an even one is
    rounded up): a pixel without a reading takes the nearest one this close, and a flat
    pixel needs all non-road this close flat too; ``drop_m``: any pixel measured more
    than this below the ground, up to ``drop_range_m`` of depth (beyond, the sensor's
    noise: :mod:`smallobstacle.geometry.cloud`), is a drop, an obstacle, whatever the
    segmenter says;
    ``behind_m``: how far behind each measured face point the obstacle is taken to extend
    (module docstring, volumes).
    """

    def __init__(self, ground: GroundModel, keep_m: float = 2.0, hold_s: float = 1.0,
                 stride: int = 2, borders: bool = True, max_height_m: float = 1.3,
                 flat_m: float = FLAT_M, window_px: int = WINDOW_PX,
                 drop_m: float = DROP_M, behind_m: float = BEHIND_M,
                 drop_range_m: float = DROP_RANGE_M) -> None:
        if not (keep_m > 0 and hold_s >= 0 and int(stride) >= 1
                and 0 <= flat_m < max_height_m and int(window_px) >= 1 and drop_m > 0
                and behind_m >= 0 and drop_range_m > 0):
            raise InputError(f"obstacle memory: need keep_m > 0, hold_s >= 0, stride >= 1, "
                             f"0 <= flat_m < max_height_m, window_px >= 1, drop_m > 0, "
                             f"behind_m >= 0 and drop_range_m > 0, got {keep_m}, {hold_s}, "
                             f"{stride}, {flat_m}, {max_height_m}, {window_px}, {drop_m}, "
                             f"{behind_m}, {drop_range_m}")
        self.behind_m, self.drop_range_m = float(behind_m), float(drop_range_m)
        self.ground, self.keep_m, self.stride = ground, float(keep_m), int(stride)
        self.hold_s, self.borders = float(hold_s), bool(borders)
        self.max_height_m, self.flat_m = float(max_height_m), float(flat_m)
        self.window_px, self.drop_m = int(window_px) | 1, float(drop_m)
        self._cache: dict[tuple[int, int], tuple] = {}
        self.reset()

    def set_ground(self, ground: GroundModel) -> None:
        """Use the camera model ``ground`` from now on (a live camera's mounting is
        re-estimated every frame); the stored points, in the odometry frame, stay."""
        if ground != self.ground:
            self.ground = ground
            self._cache.clear()

    def reset(self) -> None:
        """Forget everything (a new stream or episode)."""
        self.points = np.zeros((0, 2), np.float64)       # obstacles: no motion may touch
        self.seen_s = np.zeros(0, np.float64)  # when each point was last seen as an obstacle
        self.flat_points = np.zeros((0, 2), np.float64)  # flat non-road: crossed at a cost
        self.flat_seen_s = np.zeros(0, np.float64)
        self.shape: tuple[int, int] | None = None  # the last frame's image (H, W)

    def _grid(self, shape: tuple[int, int]):
        """Every ``stride``-th pixel ``(rows, cols)`` of the image, the ground point
        ``(x, y)`` of its ray (NaN on and above the horizon) and the grid's own shape,
        computed once per size."""
        if shape not in self._cache:
            h, w = shape
            grid = np.mgrid[0:h:self.stride, 0:w:self.stride]
            rows, cols = grid[0].ravel(), grid[1].ravel()
            x, y = self.ground.pixel_to_ground(rows, cols)
            self._cache[shape] = (rows, cols, x, y, grid.shape[1:])
        return self._cache[shape]

    def _measure(self, depth: np.ndarray, hit: np.ndarray, rows: np.ndarray,
                 cols: np.ndarray, gx: np.ndarray, gy: np.ndarray,
                 grid_shape: tuple[int, int]):
        """The grid pixels ``(rows, cols)`` (of :meth:`_grid`, shaped ``grid_shape``, robot-
        frame ground points ``(gx, gy)``, ``hit``: which are non-road) placed with the
        frame's ``depth`` ``(H, W)``: ``(x, y, flat, low, drop, placed)``, each ``(G,)``. A
        pixel with a reading is its 3-D point; one without takes the nearest reading within
        ``window_px`` (a stereo hole on an obstacle gets its own face, not the ground behind
        it that its ray meets), unless that lies below the ground, where it keeps the ground
        point. ``flat``: measured within ``flat_m`` of the ground, and so is every non-road
        pixel of the grid within the window (the low rim of an obstacle stays one); ``low``:
        not above ``max_height_m``; ``drop``: its own reading more than ``drop_m`` below the
        ground (up to ``drop_range_m`` of depth), whatever the segmenter called it (a
        kerb's edge, a stair: no footprint goes there); ``placed``: the point comes from a
        reading (its own or the window's), not the ray."""
        d = np.asarray(depth, np.float32)
        valid = np.isfinite(d) & (d > 0)
        kernel = np.ones((self.window_px, self.window_px), np.uint8)
        nearest = cv2.erode(np.where(valid, d, np.float32(np.inf)), kernel,
                            borderType=cv2.BORDER_CONSTANT, borderValue=float("inf"))
        own = valid[rows, cols]
        at = np.where(own, d[rows, cols], nearest[rows, cols]).astype(np.float64)
        px, py, pz = self.ground.pixel_to_robot(rows, cols, np.where(np.isfinite(at), at, 0.0))
        use = own | (np.isfinite(at) & (pz >= 0))  # a fill below the ground: the ground point
        x, y = np.where(use, px, gx), np.where(use, py, gy)
        level = own & (np.abs(pz) < self.flat_m)
        raised = (hit & ~level).reshape(grid_shape).view(np.uint8)
        k = max(1, self.window_px // self.stride) | 1
        raised = cv2.dilate(raised, np.ones((k, k), np.uint8)).ravel() > 0
        drop = own & (pz < -self.drop_m) & (at <= self.drop_range_m)
        return x, y, level & ~raised, ~use | (pz < self.max_height_m), drop, use

    def update(self, road: np.ndarray, pose, t: float = 0.0,
               depth: np.ndarray | None = None) -> None:
        """Take in one frame: ``road`` ``(H, W)`` (nonzero = road), ``pose`` the robot's
        ``(x, y, yaw)`` (metres, radians), ``t`` the time (seconds) when it was taken and
        its ``depth`` ``(H, W)`` (metres; 0 or NaN: no reading), if any."""
        x0, y0, yaw = (float(v) for v in pose)
        h, w = self.shape = road.shape
        obstacle = np.equal(road, 0) if self.borders else predicted_obstacles(road)
        blind = None if depth is None else unread_edges(depth, obstacle,
                                                         self.ground.intrinsics.fx)
        if blind is not None:
            obstacle = obstacle & ~blind  # the sensor's blind band: nothing seen there
        stored = np.concatenate([self.points, self.flat_points])
        was_flat = np.arange(len(stored)) >= len(self.points)
        seen_s = np.concatenate([self.seen_s, self.flat_seen_s])
        keep = np.zeros(len(stored), bool)
        if len(stored):  # into the robot frame: drop the re-observed and the far
            fx, fy = (a[0] for a in robot_frame(stored, (x0, y0, yaw)))
            seen, again = self._seen(fx, fy, obstacle, depth, blind)
            held = t - seen_s < self.hold_s
            keep = (~seen | (held & ~again)) & (np.hypot(fx, fy) <= self.keep_m)
        rows, cols, gx, gy, grid_shape = self._grid((h, w))
        hit = obstacle[rows, cols]
        flat = placed = np.zeros(len(gx), bool)
        if depth is not None:
            gx, gy, flat, low, drop, placed = self._measure(depth, hit, rows, cols, gx, gy,
                                                              grid_shape)
            hit = (hit & low) | drop
        gx, gy, flat, placed = gx[hit], gy[hit], flat[hit], placed[hit]
        near = np.isfinite(gx) & (np.hypot(gx, gy) <= self.keep_m)
        gx, gy, flat, placed = gx[near], gy[near], flat[near], placed[near]
        gx, gy, flat = self._volumes(gx, gy, flat, placed)
        new = odometry_frame(np.column_stack([gx, gy]), (x0, y0, yaw))
        now = np.full(len(new), float(t))
        hard, soft = keep & ~was_flat, keep & was_flat
        self.points, self.seen_s = thin(np.concatenate([stored[hard], new[~flat]]),
                                        np.concatenate([seen_s[hard], now[~flat]]))
        self.flat_points, self.flat_seen_s = thin(np.concatenate([stored[soft], new[flat]]),
                                                  np.concatenate([seen_s[soft], now[flat]]))

    def _seen(self, x: np.ndarray, y: np.ndarray, obstacle: np.ndarray,
              depth: np.ndarray | None, blind: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """Which stored points, at robot-frame ``(x, y)`` ``(G,)``, this frame sees:
        ``(seen, again)`` ``(G,)`` bool. ``seen``: the point projects onto a pixel below the
        horizon, and that pixel's reading, where ``depth`` has one, reaches the point's
        own range: a reading standing more than :data:`FLAT_M` above the ground there
        (the memory's noise rule) stops short of it on something nearer that hides it
        (module docstring), and the point is unseen; ``again``: seen, and the pixel is
        non-``obstacle`` ``(H, W)`` bool's (the frame shows it again). A point on a
        ``blind`` ``(H, W)`` pixel (:func:`unread_edges`) is unseen."""
        h, w = obstacle.shape
        r, q = self.ground.ground_to_pixel(x, y)
        seen = self._on_pixel(r, q, (h, w))
        ri = np.clip(np.nan_to_num(r), 0, h - 1).round().astype(int)
        qi = np.clip(np.nan_to_num(q), 0, w - 1).round().astype(int)
        if depth is not None:
            d = np.asarray(depth, np.float64)[ri, qi]
            read = seen & np.isfinite(d) & (d > 0)
            _, _, z = self.ground.pixel_to_robot(ri, qi, np.where(read, d, 0.0))
            seen &= ~(read & (z > FLAT_M))  # hidden behind a nearer reading
        if blind is not None:
            seen &= ~blind[ri, qi]
        return seen, seen & obstacle[ri, qi]

    def _volumes(self, x: np.ndarray, y: np.ndarray, flat: np.ndarray, placed: np.ndarray):
        """The robot-frame points ``(x, y)`` with, behind each ``placed`` one that is not
        ``flat``, points every :data:`CELL_M` up to ``behind_m`` farther along its
        direction from the robot (module docstring, volumes)."""
        face = placed & ~flat
        if self.behind_m <= 0 or not face.any():
            return x, y, flat
        steps = np.arange(1, int(self.behind_m / CELL_M + 1e-9) + 1) * CELL_M  # (K,)
        fx, fy = x[face], y[face]
        r = np.maximum(np.hypot(fx, fy), 1e-9)
        bx = (fx + fx / r * steps[:, None]).ravel()  # (K * F,)
        by = (fy + fy / r * steps[:, None]).ravel()
        return (np.concatenate([x, bx]), np.concatenate([y, by]),
                np.concatenate([flat, np.zeros(len(bx), bool)]))

    def _on_pixel(self, r: np.ndarray, q: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """Whether image points ``(r, q)`` (rows, columns, any shape) fall on a pixel of a
        ``shape`` ``(H, W)`` image below the horizon."""
        h, w = shape
        return (np.isfinite(r) & (r > self.ground.horizon_row) & (r > -0.5)
                & (r < h - 0.5) & (q > -0.5) & (q < w - 0.5))

    def in_view(self, points: np.ndarray, state) -> np.ndarray:
        """``(P,)`` bool: which odometry-frame ``points`` ``(P, 2)`` the camera sees from
        the robot at ``state`` ``(x, y, yaw)``: their ground points project onto a pixel
        of the last frame's image below the horizon (none before the first frame)."""
        if self.shape is None or not len(points):
            return np.zeros(len(points), bool)
        along, across = (a[0] for a in robot_frame(points, state))
        return self._on_pixel(*self.ground.ground_to_pixel(along, across), self.shape)

    def near(self, state, radius_m: float, flat: bool = False) -> np.ndarray:
        """The stored obstacle points ``(P, 2)`` (with ``flat``, the flat ones) within
        ``radius_m`` of the robot at ``state``."""
        points = self.flat_points if flat else self.points
        d = np.hypot(points[:, 0] - float(state[0]), points[:, 1] - float(state[1]))
        return points[d <= radius_m]

    def hits(self, states: np.ndarray, length_m: float, width_m: float,
             margin_m: float = 0.0) -> bool:
        """Whether the ``length_m x width_m`` footprint centred on the robot, grown by
        ``margin_m`` on every side, covers a stored point at any pose of ``states``
        ``(N, 3)`` (x, y, yaw)."""
        return footprint_hits(self.points, states, length_m, width_m, margin_m)
