"""Labels carried back from nearer views (issue 34, item 2).

Geometry labels an obstacle only within the sensor's reliable range; a few seconds later
the robot is near the obstacle that an earlier frame saw from afar. Where the frames have
poses, each frame's confident road and obstacle pixels (its own geometry labels, 0 and 1)
are lifted to 3-D points in the odometry (world) frame and projected into the **earlier**
frames of the same sequence within ``horizon_s``:

* **Splat to the footprint.** A source point stands for the patch between it and its
  sampled neighbours (``stride`` pixels at its depth); projected into an earlier frame it
  covers a square of half-width ``w = footprint * stride / 2 * (z_src / z) * (f / f_src)``
  pixels (at most ``max_footprint_px``) around where it lands, and labels the pixels
  whose centres it covers: a near object seen from afar lands on many points per pixel
  (``w`` well under half a pixel: only the pixel whose centre lies within ``w`` is hit,
  so a silhouette is not fattened by rounding), an object that was nearer in the earlier
  frame is filled, not speckled.
* **Agreement with the frame's own reading.** A point labels a pixel with a reading ``d``
  only where ``|z - d| <= sigmas * sqrt(sigma(d)^2 + sigma(z_src)^2)`` (at least
  ``min_tolerance_m``): the sensor's axial noise ``sigma(z)`` in both views.
* **A z-buffer where there is no reading** (stereo's bare far floor, structured light's
  edges): the nearest carried point at the pixel wins and points farther behind it than
  the tolerance are hidden; the pixel is left alone when a reading of the frame's own
  within ``window_px`` differs from the carried surface by more than the tolerance:
  nearer (a nearer occluder's edge: nothing is labelled through it) or farther (the
  carried surface's own silhouette, where sensors drop readings at the depth edge and a
  splat would spill onto the background).
* **Conflicts become ignore.** Road and obstacle carried to one pixel (from one view or
  several), or a carried label that contradicts the frame's own confident label (0, 1 or
  2), make the pixel 255. A pixel the frame left at 255 takes the carried label; one that
  agrees keeps its own.
* **Obstacles inside the road's contour.** A stage-2 obstacle is non-road inside the
  road's ROI (Eq. 3): an object enclosed by the road seen from near may stand outside
  it seen from afar (at the road's edge, the far view's road does not close round it).
  A carried obstacle label is kept only inside the ROI of the view's road after carrying
  (its own and the carried road, :func:`smallobstacle.roi.road_roi`), else 255
  (``outside_roi``): that road is part of the true road, so its ROI lies inside the true
  ROI and a kept label is a true obstacle.

Poses are camera → odometry (world) ``(4, 4)`` matrices, OpenCV optical axes
(:func:`smallobstacle.geometry.camera_pose.camera_poses` reads them off what each source
carries). A pose that is not a finite rigid transform counts as none (``bad_poses``); a
view without a pose is left as it was and neither gives nor takes labels (``unposed``).
Between consecutive posed views of a sequence, a motion faster than a robot moves (farther
than ``jump_m + max_speed_mps * dt``, turned more than ``jump_rad + max_turn_rad_s * dt``)
or a stamp that goes back is a **jump** (odometry reset, a bag replayed from its start):
carrying stops at it, nothing crosses it, and :class:`CarryStats` counts it. Only the
views' own labels are carried (no chaining: a carried label is never carried again). numpy
and OpenCV, vectorised over pixels; loops over view pairs.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from smallobstacle.frame import CameraIntrinsics, InputError
from smallobstacle.geometry.camera_pose import JUMP_RAD, MAX_TURN_RAD_S, pose_jumps, rigid
from smallobstacle.geometry.poses import JUMP_M, MAX_SPEED_MPS
from smallobstacle.labels import IGNORE, OBSTACLE, ROAD
from smallobstacle.roi import road_roi
from smallobstacle.sim.sensor import DepthSensor

log = logging.getLogger(__name__)

# The sensor's sigma(z) when none is named: structured light (Nguyen, Izadi & Lovell 2012,
# sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2 m), the fused segmenter's and the sim's indoor rule.
DEFAULT_SENSOR = DepthSensor.structured_light()
MIN_Z_M = 0.1  # points nearer the target camera than this (or behind it) are dropped


@dataclass
class LabelledView:
    """One frame with its geometry labels.

    ``depth``: ``(H, W)`` float32 metres, 0/NaN = no reading; ``pose``: ``(4, 4)`` camera
    (OpenCV optical: x right, y down, z forward) → odometry / world frame, None = no pose;
    ``stamp_s``: seconds; ``label``: ``(H, W)`` uint8, the view's own labels (0 road /
    1 obstacle / 2 others / 255 ignore); ``sequence``: views carry labels only within one.
    """

    depth: np.ndarray
    intrinsics: CameraIntrinsics
    pose: np.ndarray | None
    stamp_s: float
    label: np.ndarray
    sequence: str = ""


@dataclass
class CarryStats:
    """What :func:`carry_back` did (pixels summed over the views)."""

    views: int = 0
    unposed: int = 0           # views without a pose: left as they were
    bad_poses: int = 0         # poses that are not finite rigid transforms (taken as none)
    jumps: int = 0             # pose jumps: carrying stops at each
    runs: int = 0              # stretches of posed views without a jump
    pairs: int = 0             # (nearer view, earlier view) pairs carried
    carried_road: int = 0      # pixels at 255 that took a carried road label
    carried_obstacle: int = 0  # pixels at 255 that took a carried obstacle label
    outside_roi: int = 0       # carried obstacle pixels outside the road's ROI: left 255
    confirmed: int = 0         # pixels whose own label a carried one matched
    conflicts: int = 0         # pixels made 255: carried road and obstacle meet there
    contradicted: int = 0      # pixels made 255: a carried label against the view's own

    def to_json(self) -> dict:
        return asdict(self)


# ---------------------------------------------------------------------------- poses


def _is_jump(a: LabelledView, b: LabelledView, jump_m: float, max_speed_mps: float,
             jump_rad: float, max_turn_rad_s: float) -> bool:
    """Whether the motion from view ``a`` to the next posed view ``b`` is a jump."""
    return pose_jumps(a.pose, b.pose, b.stamp_s - a.stamp_s, jump_m, max_speed_mps,
                      jump_rad, max_turn_rad_s)


# ---------------------------------------------------------------------------- points


@dataclass
class _Points:
    """A view's confident labels as camera-frame points: ``xyz`` ``(N, 3)`` float64
    metres, ``label`` ``(N,)`` uint8 (0 road / 1 obstacle), ``spacing`` ``(N,)`` the
    sampled neighbours' distance, metres (``stride`` pixels at the point's depth)."""

    xyz: np.ndarray
    label: np.ndarray
    spacing: np.ndarray
    sigma: np.ndarray


def _points(view: LabelledView, stride: int, sigma: Callable) -> _Points:
    depth = view.depth[::stride, ::stride].astype(np.float64)
    label = view.label[::stride, ::stride]
    keep = np.isfinite(depth) & (depth > 0) & ((label == ROAD) | (label == OBSTACLE))
    rows, cols = np.nonzero(keep)
    z = depth[rows, cols]
    k = view.intrinsics
    xyz = np.stack([(cols * stride - k.cx) * z / k.fx, (rows * stride - k.cy) * z / k.fy, z],
                   axis=1)
    return _Points(xyz, label[rows, cols], stride * z / k.fx,
                   np.asarray(sigma(z), np.float64))


def _splat(u: np.ndarray, v: np.ndarray, w: np.ndarray, shape: tuple[int, int]
           ) -> tuple[np.ndarray, np.ndarray]:
    """The pixels whose centres lie in each point's square ``[u - w, u + w] x [v - w,
    v + w]``: ``(point index (M,), flat pixel index (M,))``."""
    h, wd = shape
    c0, c1 = np.ceil(u - w).astype(np.int64), np.floor(u + w).astype(np.int64)
    r0, r1 = np.ceil(v - w).astype(np.int64), np.floor(v + w).astype(np.int64)
    c0, r0 = np.maximum(c0, 0), np.maximum(r0, 0)
    c1, r1 = np.minimum(c1, wd - 1), np.minimum(r1, h - 1)
    nc, nr = c1 - c0 + 1, r1 - r0 + 1
    hit = (nc > 0) & (nr > 0)
    one = hit & (nc == 1) & (nr == 1)
    index = [np.nonzero(one)[0]]
    pixel = [r0[one] * wd + c0[one]]
    many = np.nonzero(hit & ~one)[0]
    if len(many):
        for dr in range(int(nr[many].max())):
            for dc in range(int(nc[many].max())):
                sel = many[(dr < nr[many]) & (dc < nc[many])]
                index.append(sel)
                pixel.append((r0[sel] + dr) * wd + c0[sel] + dc)
    return np.concatenate(index), np.concatenate(pixel)


def _tolerance(z: np.ndarray, sigma_src: np.ndarray, sigma: Callable, sigmas: float,
               min_tolerance_m: float) -> np.ndarray:
    s = np.asarray(sigma(z), np.float64)
    return np.maximum(sigmas * np.sqrt(s * s + sigma_src * sigma_src), min_tolerance_m)


# ---------------------------------------------------------------------------- carrying


def _carried(target: LabelledView, sources: list[tuple[LabelledView, _Points]], *,
             sigma: Callable, sigmas: float, min_tolerance_m: float, footprint: float,
             max_footprint_px: float, window_px: int) -> tuple[np.ndarray, np.ndarray]:
    """The labels ``sources`` carry into ``target``: ``(road votes (H*W,), obstacle votes
    (H*W,))`` int64 (module docstring)."""
    h, w = target.depth.shape
    k = target.intrinsics
    to_target = np.linalg.inv(target.pose)
    pix, z, label, sig_src = [], [], [], []
    for view, pts in sources:
        m = to_target @ view.pose
        p = pts.xyz @ m[:3, :3].T + m[:3, 3]
        front = p[:, 2] > MIN_Z_M
        p = p[front]
        zz = p[:, 2]
        u, v = k.fx * p[:, 0] / zz + k.cx, k.fy * p[:, 1] / zz + k.cy
        half = np.minimum(0.5 * footprint * pts.spacing[front] * k.fx / zz, max_footprint_px)
        index, flat = _splat(u, v, half, (h, w))
        pix.append(flat)
        z.append(zz[index])
        label.append(pts.label[front][index])
        sig_src.append(pts.sigma[front][index])
    pix, z = np.concatenate(pix), np.concatenate(z)
    label, sig_src = np.concatenate(label), np.concatenate(sig_src)

    depth = target.depth.astype(np.float64).ravel()
    reading = np.isfinite(depth) & (depth > 0)
    d = depth[pix]
    has = reading[pix]
    agree = np.zeros(len(pix), bool)
    agree[has] = np.abs(z[has] - d[has]) <= _tolerance(d[has], sig_src[has], sigma, sigmas,
                                                       min_tolerance_m)
    # no reading: a z-buffer of the carried points and of the frame's own depth around
    none = ~has
    zbuf = np.full(h * w, np.inf)
    np.minimum.at(zbuf, pix[none], z[none])
    near = zbuf[pix[none]]
    tol = _tolerance(near, sig_src[none], sigma, sigmas, min_tolerance_m)
    box = np.ones((2 * window_px + 1, 2 * window_px + 1), np.uint8)
    own = depth.reshape(h, w).astype(np.float32)
    valid = reading.reshape(h, w)
    own_near = cv2.erode(np.where(valid, own, np.inf), box,
                         borderType=cv2.BORDER_REPLICATE).ravel()[pix[none]]
    own_far = cv2.dilate(np.where(valid, own, -np.inf), box,
                         borderType=cv2.BORDER_REPLICATE).ravel()[pix[none]]
    agree[none] = (z[none] <= near + tol) & ~(own_near < near - tol) & ~(own_far > near + tol)
    road = np.bincount(pix[agree & (label == ROAD)], minlength=h * w)
    obstacle = np.bincount(pix[agree & (label == OBSTACLE)], minlength=h * w)
    return road, obstacle


def _runs(views: Sequence[LabelledView], stats: CarryStats, **jump) -> list[list[int]]:
    """Stretches of consecutive posed views of one sequence without a jump (indices)."""
    runs: list[list[int]] = []
    last: int | None = None
    for i, view in enumerate(views):
        if view.pose is None:
            stats.unposed += 1
            continue
        if not rigid(view.pose):
            stats.bad_poses += 1
            continue
        if last is None or views[last].sequence != view.sequence:
            runs.append([i])
        elif _is_jump(views[last], view, **jump):
            stats.jumps += 1
            log.warning("carry back: the pose jumps between %s s and %s s (sequence %r): "
                        "carrying stops there", views[last].stamp_s, view.stamp_s,
                        view.sequence)
            runs.append([i])
        else:
            runs[-1].append(i)
        last = i
    return runs


def _check(views: Sequence[LabelledView]) -> None:
    for i, view in enumerate(views):
        if view.depth.ndim != 2 or view.label.shape != view.depth.shape:
            raise InputError(f"carry back: view {i}: label {view.label.shape} and depth "
                             f"{view.depth.shape} must be the same (H, W)")
        if view.label.dtype != np.uint8:
            raise InputError(f"carry back: view {i}: label must be uint8, got "
                             f"{view.label.dtype}")


def carry_back(views: Sequence[LabelledView], horizon_s: float = 5.0,
               sigma: Callable[[np.ndarray], np.ndarray] = DEFAULT_SENSOR.sigma, *,
               sigmas: float = 3.0, min_tolerance_m: float = 0.02, stride: int = 2,
               footprint: float = 1.0, max_footprint_px: float = 3.0, window_px: int = 2,
               jump_m: float = JUMP_M, max_speed_mps: float = MAX_SPEED_MPS,
               jump_rad: float = JUMP_RAD, max_turn_rad_s: float = MAX_TURN_RAD_S,
               inside_roi: bool = True
               ) -> tuple[list[np.ndarray], CarryStats]:
    """Each view's labels with the road and obstacle labels of its nearer, later views
    carried back into it (module docstring).

    Args:
        views: the frames in time order (several sequences may follow one another).
        horizon_s: a view takes labels from the views at most this much later.
        sigma: the sensor's axial noise ``sigma(z)`` (metres, of metres; e.g.
            :meth:`DepthSensor.sigma <smallobstacle.sim.sensor.DepthSensor.sigma>`).
        sigmas: how many sigma a reading may differ from a carried point.
        min_tolerance_m: the least tolerance (quantisation, pixel footprint).
        stride: every ``stride``-th row and column of a view is carried.
        footprint: a point's square is this times its sampled spacing.
        max_footprint_px: the largest half-width of a point's square, pixels.
        window_px: where there is no reading, the frame's own readings this far around
            (pixels) must agree with the carried surface.
        jump_m, max_speed_mps, jump_rad, max_turn_rad_s: a jump (module docstring).
        inside_roi: carried obstacles only inside the road's ROI (module docstring).

    Returns:
        ``(labels, stats)``: one ``(H, W)`` uint8 label map per view (a new array; views
        without a pose unchanged) and :class:`CarryStats`.
    """
    if not horizon_s > 0 or stride < 1 or not footprint > 0 or window_px < 0:
        raise InputError(f"carry back: need horizon_s > 0, stride >= 1, footprint > 0 and "
                         f"window_px >= 0, got {horizon_s}, {stride}, {footprint}, "
                         f"{window_px}")
    _check(views)
    stats = CarryStats(views=len(views))
    out = [np.array(v.label, copy=True) for v in views]
    runs = _runs(views, stats, jump_m=jump_m, max_speed_mps=max_speed_mps,
                 jump_rad=jump_rad, max_turn_rad_s=max_turn_rad_s)
    stats.runs = len(runs)
    for run in runs:
        points: dict[int, _Points] = {}
        for a, j in enumerate(run):
            target = views[j]
            later = [i for i in run[a + 1:] if views[i].stamp_s - target.stamp_s <= horizon_s]
            if not later:
                continue
            for i in later:
                if i not in points:
                    points[i] = _points(views[i], stride, sigma)
            sources = [(views[i], points[i]) for i in later if len(points[i].label)]
            stats.pairs += len(later)
            if not sources:
                continue
            road, obstacle = _carried(target, sources, sigma=sigma, sigmas=sigmas,
                                      min_tolerance_m=min_tolerance_m, footprint=footprint,
                                      max_footprint_px=max_footprint_px,
                                      window_px=window_px)
            _merge(out[j], road, obstacle, stats, inside_roi)
            points.pop(j, None)
    return out, stats


def _merge(label: np.ndarray, road: np.ndarray, obstacle: np.ndarray,
           stats: CarryStats, inside_roi: bool = True) -> None:
    """Write the carried votes into ``label`` (in place; module docstring)."""
    flat = label.reshape(-1)
    conflict = (road > 0) & (obstacle > 0)
    carried = np.full(flat.shape, IGNORE, np.uint8)
    carried[(road > 0) & ~conflict] = ROAD
    carried[(obstacle > 0) & ~conflict] = OBSTACLE
    some = carried != IGNORE
    unlabelled = flat == IGNORE
    take = some & unlabelled
    against = some & ~unlabelled & (carried != flat)
    stats.confirmed += int((some & (carried == flat)).sum())
    stats.conflicts += int(conflict.sum())
    stats.contradicted += int(against.sum())
    flat[take] = carried[take]
    flat[against | conflict] = IGNORE
    # carried obstacles only inside the ROI of the road after carrying (Eq. 3)
    obstacle = take & (carried == OBSTACLE)
    outside = obstacle & (road_roi(label == ROAD).reshape(-1) == 0) if inside_roi else \
        np.zeros_like(obstacle)
    flat[outside] = IGNORE
    stats.outside_roi += int(outside.sum())
    stats.carried_road += int((take & (carried == ROAD)).sum())
    stats.carried_obstacle += int((obstacle & ~outside).sum())
