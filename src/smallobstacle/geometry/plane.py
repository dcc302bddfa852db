"""The ground plane from a depth image: RANSAC, the lowest level plane, tracked over frames.

A camera whose mounting is unknown (a bag, a hand-held sensor) still gives metric paths
once the ground plane is known: its distance below the camera is the camera height, its
tilt the pitch and roll. Camera frame as OpenCV (x right, y down, z forward), metres.

The plane is ``n . X + d = 0`` with ``n`` the unit normal pointing to the camera's side
(up) and ``d > 0`` the camera's height above it. Written in the camera frame, the world's
up direction of a camera pitched down by ``phi`` and rolled by ``rho`` about its optical
axis is ``n = (-cos phi sin rho, -cos phi cos rho, -sin phi)``, so::

    camera_pitch_deg = asin(-n_z)            (positive looking down, as Frame and GroundModel)
    camera_roll_deg  = atan2(-n_x, -n_y)     (positive: rotated clockwise about the optical
                                              axis seen from behind, the image's right side
                                              lower, as ``sim.camera.look_pose``)
    camera_height_m  = d

:func:`fit_ground_plane` back-projects a subsample of the valid pixels (holes, ``0`` or
NaN, are simply left out), draws plane hypotheses from random point triples all at once
(one matrix of point-to-plane distances), keeps the roughly level ones with enough
support and, because a desk or bed top is often the largest plane in view, takes the
*lowest* of them (the farthest below the camera), then refines it by least squares on
its inliers. Points far away are noisier (a structured-light or stereo sensor's error
grows with the square of the range), so a point's inlier tolerance grows the same way.
:class:`GroundPlaneTracker` uses the last estimate as the prior of the next fit (only
planes near it are hypotheses) and smooths the estimates.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from smallobstacle.frame import CameraIntrinsics, InputError, validate_depth

IMAGE_UP = np.array([0.0, -1.0, 0.0])  # the image's "up" (-y) in the camera frame
REFINE_WIDENING = (4.0, 2.0, 1.0, 1.0)  # inlier tolerance of each refinement step


@dataclass(frozen=True, eq=False)
class GroundPlane:
    """A ground plane ``normal . X + offset = 0`` in the camera frame (metres).

    ``normal``: ``(3,)`` float64 unit vector pointing up (to the camera's side);
    ``offset``: the camera's height above the plane (metres, > 0);
    ``inlier_fraction``: the share of the valid depth readings lying on the plane;
    ``confidence``: in ``[0, 1]``, how much to trust the estimate (support, agreement with
    the previous frames; see :func:`fit_ground_plane`)."""

    normal: np.ndarray
    offset: float
    inlier_fraction: float = 1.0
    confidence: float = 1.0

    @classmethod
    def from_mounting(cls, camera_height_m: float, camera_pitch_deg: float,
                      camera_roll_deg: float = 0.0, **kwargs) -> GroundPlane:
        """The ground seen by a camera at that height, pitch and roll (module docstring)."""
        phi, rho = math.radians(camera_pitch_deg), math.radians(camera_roll_deg)
        normal = np.array([-math.cos(phi) * math.sin(rho), -math.cos(phi) * math.cos(rho),
                           -math.sin(phi)])
        return cls(normal, float(camera_height_m), **kwargs)

    @property
    def camera_height_m(self) -> float:
        return float(self.offset)

    @property
    def camera_pitch_deg(self) -> float:
        return math.degrees(math.asin(float(np.clip(-self.normal[2], -1.0, 1.0))))

    @property
    def camera_roll_deg(self) -> float:
        return math.degrees(math.atan2(-self.normal[0], -self.normal[1]))

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed height above the plane of ``(..., 3)`` camera-frame points (metres)."""
        return np.asarray(points) @ self.normal + self.offset

    def to_json(self) -> dict:
        """Plain-Python summary (what ``frame.extras["ground_plane"]`` carries)."""
        return {"camera_height_m": round(self.camera_height_m, 4),
                "camera_pitch_deg": round(self.camera_pitch_deg, 3),
                "camera_roll_deg": round(self.camera_roll_deg, 3),
                "inlier_fraction": round(float(self.inlier_fraction), 4),
                "confidence": round(float(self.confidence), 4),
                "normal": [round(float(v), 6) for v in self.normal],
                "offset": round(float(self.offset), 4)}


def _grid_points(depth: np.ndarray, intrinsics: CameraIntrinsics, stride: int,
                 max_range_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The valid readings on every ``stride``-th row and column of ``depth`` (``(H, W)``
    metres; 0 / NaN = no reading and readings beyond ``max_range_m`` are left out):
    ``(N, 3)`` float64 camera-frame points and the grid's ``(ceil(H/stride),
    ceil(W/stride))`` int64 index image (the point at each cell, -1 where none)."""
    z = depth[::stride, ::stride]
    valid = np.isfinite(z) & (z > 0) & (z <= max_range_m)
    rows, cols = np.nonzero(valid)
    index = np.full(z.shape, -1, np.int64)
    index[rows, cols] = np.arange(len(rows))
    z = z[rows, cols].astype(np.float64)
    k = intrinsics
    points = np.stack([(cols * stride - k.cx) / k.fx * z, (rows * stride - k.cy) / k.fy * z, z],
                      axis=1)
    return points, index


def _tolerance(points: np.ndarray, threshold_m: float, range_ref_m: float) -> np.ndarray:
    """Per-point inlier tolerance: ``threshold_m`` up to ``range_ref_m``, growing with the
    square of the range beyond (a triangulating sensor's depth error)."""
    return threshold_m * np.maximum(1.0, points[:, 2] / range_ref_m) ** 2


def _least_squares(points: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, float]:
    """The weighted total-least-squares plane of ``(N, 3)`` points: unit normal (the
    smallest principal axis of the weighted scatter), offset; oriented so the camera (the
    origin) is on the positive side."""
    w = weights / weights.sum()
    centre = w @ points
    centred = points - centre
    _, vectors = np.linalg.eigh((centred * w[:, None]).T @ centred)
    normal = vectors[:, 0]
    offset = -float(normal @ centre)
    return (normal, offset) if offset >= 0 else (-normal, -offset)


def fit_ground_plane(depth: np.ndarray, intrinsics: CameraIntrinsics,
                     rng: np.random.Generator | int | None = None,
                     prior: GroundPlane | None = None, max_points: int = 1500,
                     threshold_m: float = 0.03, *, hypotheses: int = 256,
                     stride: int | None = None, window: int = 12,
                     max_tilt_deg: float = 45.0, prior_tilt_deg: float = 10.0,
                     prior_jump_m: float = 0.25, min_inlier_fraction: float = 0.08,
                     lower_plane_m: float = 0.2, range_ref_m: float = 3.0,
                     max_range_m: float = 10.0, full_confidence_coverage: float = 0.2
                     ) -> GroundPlane | None:
    """The ground plane of one depth image by RANSAC, or None if no level plane has support.

    Args:
        depth: ``(H, W)`` float32 metres, 0 or NaN = no reading (holes are ignored).
        intrinsics: the depth image's pinhole intrinsics.
        rng: a Generator or seed for the hypotheses (None: seed 0, so a frame always gives
            the same plane).
        prior: the previous estimate; when given, hypotheses must lie within
            ``prior_tilt_deg`` and ``prior_jump_m`` of it. Without one, their normal must
            lie within ``max_tilt_deg`` of the image's up direction (-y).
        max_points: points the hypotheses are scored on (a random subsample of the valid
            readings on every ``stride``-th row and column; None: ``max(1, W // 160)``).
        hypotheses: random triples drawn, each from a point and two others at most
            ``window`` grid cells away from it.
        threshold_m: inlier distance from the plane up to ``range_ref_m`` of depth; it
            grows with the square of the depth beyond.
        min_inlier_fraction: the support (share of the scored points) a candidate needs.
        lower_plane_m: a candidate whose inliers lie on average this far below the
            chosen plane is a lower plane (the floor under a desk) and replaces it.
        full_confidence_coverage: the share of the image (holes included) seen as ground
            at which confidence reaches 1.

    Returns the refined plane (weighted least squares on the inliers among all grid
    points, the tolerance narrowing from four times its value) with ``inlier_fraction``
    the share of the valid grid readings on it and ``confidence = min(1, coverage /
    full_confidence_coverage)``, ``coverage`` the share of all grid cells on it (so that
    a plane fitted to a few readings of a mostly empty depth image is not trusted), or
    None.
    """
    depth = validate_depth(depth)
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(0 if rng is None else rng)
    stride = max(1, depth.shape[1] // 160) if stride is None else int(stride)
    points, index = _grid_points(depth, intrinsics, stride, max_range_m)
    if len(points) < 30:
        return None
    scored = rng.choice(len(points), min(max_points, len(points)), replace=False)
    normals, offsets = _hypotheses(points, index, scored, rng, hypotheses, window)
    level = _level(normals, offsets, prior, max_tilt_deg, prior_tilt_deg, prior_jump_m)
    normals, offsets = normals[level], offsets[level]
    if len(normals) == 0:
        return None
    best = _lowest_candidate(points[scored], normals, offsets, threshold_m, range_ref_m,
                             min_inlier_fraction, lower_plane_m)
    if best is None:
        return None
    refined = _refine(points, normals[best], float(offsets[best]), threshold_m, range_ref_m)
    if refined is None:
        return None
    normal, offset = refined
    inliers = np.count_nonzero(np.abs(points @ normal + offset)
                               <= _tolerance(points, threshold_m, range_ref_m))
    fraction = inliers / len(points)
    if fraction < min_inlier_fraction or normal @ IMAGE_UP <= 0:
        return None
    coverage = inliers / index.size  # the share of the whole image seen as this ground
    return GroundPlane(normal, offset, fraction, min(1.0, coverage / full_confidence_coverage))


def _hypotheses(points: np.ndarray, index: np.ndarray, scored: np.ndarray,
                rng: np.random.Generator, hypotheses: int, window: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """Plane hypotheses from random triples of ``points`` ``(N, 3)``, all at once: unit
    normals ``(K, 3)`` pointing up (the camera on the positive side) and offsets ``(K,)``
    >= 0. Each triple is a point of ``scored`` and two others at most ``window`` cells
    away from it on the grid ``index`` (:func:`_grid_points`), so that a triple usually
    falls on one surface; degenerate triples are left out."""
    first = rng.choice(scored, hypotheses)
    cells = np.argwhere(index >= 0)  # (N, 2) grid (row, col) of each point, in order
    near = cells[first][:, None, :] + rng.integers(-window, window + 1, (hypotheses, 2, 2))
    near = np.clip(near, 0, np.array(index.shape) - 1)
    triples = np.concatenate([first[:, None], index[near[..., 0], near[..., 1]]], axis=1)
    triples = points[triples[(triples >= 0).all(axis=1)]]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    keep = norms > 1e-9
    normals = normals[keep] / norms[keep, None]
    offsets = -np.einsum("kj,kj->k", normals, triples[keep, 0])
    normals[offsets < 0] *= -1  # the camera on the positive side: normals point up
    return normals, np.abs(offsets)


def _level(normals: np.ndarray, offsets: np.ndarray, prior: GroundPlane | None,
           max_tilt_deg: float, prior_tilt_deg: float, prior_jump_m: float) -> np.ndarray:
    """``(K,)`` bool: the hypotheses that may be the ground: within ``prior_tilt_deg`` and
    ``prior_jump_m`` of ``prior``, or without one within ``max_tilt_deg`` of the image's
    up direction."""
    if prior is None:
        return normals @ IMAGE_UP >= math.cos(math.radians(max_tilt_deg))
    return ((normals @ prior.normal >= math.cos(math.radians(prior_tilt_deg)))
            & (np.abs(offsets - prior.offset) <= prior_jump_m))


def _lowest_candidate(sample: np.ndarray, normals: np.ndarray, offsets: np.ndarray,
                      threshold_m: float, range_ref_m: float, min_inlier_fraction: float,
                      lower_plane_m: float) -> int | None:
    """The index of the chosen hypothesis, scored on the points ``sample`` ``(N, 3)``, or
    None when none has the support: MSAC (the truncated squared residual in units of the
    tolerance, lower is better; support: the inlier count), starting from the best
    candidate (support at least ``min_inlier_fraction``) and, while another candidate's
    inliers lie on average ``lower_plane_m`` below it (a desk top above the floor),
    moving down to the best of those. A tilted hypothesis through the same floor has its
    inliers on the floor, so only a genuinely lower plane counts."""
    tolerance = _tolerance(sample, threshold_m, range_ref_m)
    residual = np.square((sample @ normals.T + offsets) / tolerance[:, None])   # (N, K)
    inliers = residual <= 1.0
    support = inliers.sum(axis=0)
    cost = np.minimum(residual, 1.0).sum(axis=0)
    candidate = support >= min_inlier_fraction * len(sample)
    if not candidate.any():
        return None
    best = int(np.argmin(np.where(candidate, cost, np.inf)))
    for _ in range(len(support)):
        height = sample @ normals[best] + offsets[best]
        mean_height = (height @ inliers) / np.maximum(support, 1)
        below = candidate & (mean_height < -lower_plane_m)
        if not below.any():
            break
        best = int(np.argmin(np.where(below, cost, np.inf)))
    return best


def _refine(points: np.ndarray, normal: np.ndarray, offset: float, threshold_m: float,
            range_ref_m: float) -> tuple[np.ndarray, float] | None:
    """The plane ``(normal, offset)`` refined by weighted least squares on its inliers
    among all grid ``points``, the tolerance narrowing from :data:`REFINE_WIDENING` times
    the threshold (so that nearby hypotheses of one plane converge to the same fit);
    None when fewer than 3 inliers are left."""
    tolerance = _tolerance(points, threshold_m, range_ref_m)
    for widening in REFINE_WIDENING:
        inliers = np.abs(points @ normal + offset) <= widening * tolerance
        if inliers.sum() < 3:
            return None
        normal, offset = _least_squares(points[inliers], tolerance[inliers] ** -2.0)
    return normal, offset


class GroundPlaneTracker:
    """The ground plane over a stream: each fit uses the last estimate as its prior, and the
    estimates are smoothed exponentially (``alpha`` = the weight of the newest fit).

    When a frame gives no plane near the prior, the last estimate is returned with its
    confidence scaled by ``1 - alpha``; after ``max_misses`` such frames in a row the
    tracker fits that frame without a prior (the ground may have changed, or the first
    estimate was wrong). ``rng``: a seed (None: 0) or a Generator, which the tracker
    copies (it draws from and rewinds its own copy; the caller's is left as it was).
    Extra keyword arguments go to :func:`fit_ground_plane`."""

    def __init__(self, alpha: float = 0.5, max_misses: int = 5,
                 rng: np.random.Generator | int | None = None, **fit_kwargs) -> None:
        if not 0 < alpha <= 1:
            raise InputError(f"ground-plane tracker: alpha must lie in (0, 1], got {alpha}")
        if max_misses < 0:
            raise InputError(f"ground-plane tracker: max_misses must be >= 0, got {max_misses}")
        self.alpha, self.max_misses = float(alpha), int(max_misses)
        # a Generator passed in is copied: the tracker's draws and resets leave it alone
        self.rng = copy.deepcopy(rng) if isinstance(rng, np.random.Generator) else \
            np.random.default_rng(0 if rng is None else rng)
        self._rng_start = self.rng.bit_generator.state
        self.fit_kwargs = fit_kwargs
        self.reset()

    def reset(self) -> None:
        """Forget the estimate and restart the fits' random stream (a new stream): a
        stream replayed after a reset gives the same planes whatever came before (a
        segmenter reused over episodes otherwise drives each one by its history)."""
        self.plane: GroundPlane | None = None
        self.misses = 0
        self.rng.bit_generator.state = self._rng_start

    def update(self, depth: np.ndarray, intrinsics: CameraIntrinsics) -> GroundPlane | None:
        """The smoothed estimate after this frame, or None while nothing has been found."""
        fit = fit_ground_plane(depth, intrinsics, self.rng, self.plane, **self.fit_kwargs)
        if fit is None and self.plane is not None:
            self.misses += 1
            if self.misses <= self.max_misses:
                last = self.plane
                self.plane = GroundPlane(last.normal, last.offset, last.inlier_fraction,
                                         last.confidence * (1 - self.alpha))
                return self.plane
            fit = fit_ground_plane(depth, intrinsics, self.rng, None, **self.fit_kwargs)
            self.plane = None
        self.misses = 0
        if fit is None:
            return None
        if self.plane is None:
            self.plane = fit
        else:
            a, last = self.alpha, self.plane
            normal = (1 - a) * last.normal + a * fit.normal
            self.plane = GroundPlane(normal / np.linalg.norm(normal),
                                     (1 - a) * last.offset + a * fit.offset,
                                     fit.inlier_fraction,
                                     (1 - a) * last.confidence + a * fit.confidence)
        return self.plane


def heights_at(depth: np.ndarray, intrinsics: CameraIntrinsics, plane: GroundPlane,
               rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """:func:`heights_above` at the pixels ``(rows, cols)`` only: ``(N,)`` float64 metres
    (NaN where there is no reading), for a few thousand pixels of a large image."""
    k, n = intrinsics, plane.normal
    z = np.asarray(depth)[rows, cols].astype(np.float64)
    z = np.where(np.isfinite(z) & (z > 0), z, np.nan)
    return z * (n[0] * (cols - k.cx) / k.fx + n[1] * (rows - k.cy) / k.fy + n[2]) + plane.offset


def heights_above(depth: np.ndarray, intrinsics: CameraIntrinsics,
                  plane: GroundPlane) -> np.ndarray:
    """``(H, W)`` float32 metres above ``plane`` of every pixel's reading (NaN where there
    is none). ``n . X + d`` with ``X = z K^-1 (col, row, 1)``, an outer sum per row and
    column, so no point cloud is built."""
    depth = validate_depth(depth)
    h, w = depth.shape
    k, n = intrinsics, plane.normal
    along = (n[0] * (np.arange(w) - k.cx) / k.fx)[None, :] + (
        n[1] * (np.arange(h) - k.cy) / k.fy + n[2])[:, None]
    z = np.where(depth > 0, depth, np.nan)  # NaN stays NaN
    return (z * along + plane.offset).astype(np.float32)
