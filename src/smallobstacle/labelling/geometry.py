"""Labels from one frame's geometry: road, obstacle, others and ignore from depth alone.

Wang, Sun & Liu (RA-L 2019) train drivable-area and road-anomaly networks on labels made
from a wheelchair's own RGB-D data; this is that labeller for the paper's two stages. It
reads one frame's depth, its intrinsics and its tracked ground plane
(:class:`~smallobstacle.geometry.plane.GroundPlane`: the stream's, fitted once per frame,
:func:`smallobstacle.geometry.camera.ground_plane`) and the sensor's axial noise
``sigma(z)`` (metres at depth ``z``, e.g. :meth:`smallobstacle.sim.sensor.DepthSensor.sigma`),
and labels only what the geometry is sure of. **Precision first**: a pixel the rule is
not sure of is ignore (255), never guessed; the far field is left to labels carried back
from nearer views (:mod:`smallobstacle.labelling.carry`).

A pixel's *height* is its reading's height above the plane
(:func:`~smallobstacle.geometry.plane.heights_above`), *smoothed* as the mean over the
readings in a ``smooth_px`` box around it (holes left out). With ``k = sigmas`` (3):

* **usable reading**: a depth reading, not within ``edge_margin_px`` of a depth
  discontinuity (the local depth range over 3x3 readings above ``edge_rel`` times the
  depth: mixed pixels and thin slivers at object borders);
* **road**: a usable reading no deeper than the *road range* (where ``k sigma(z) <=
  obstacle_height_m / 2``, so the road band stays at most half an obstacle's height:
  :func:`~smallobstacle.geometry.sensing.reliable_range_m`), whose raw and smoothed
  heights both lie within the tolerance ``max(road_tolerance_min_m, k sigma(z))`` of
  the plane, whose surface normal (:func:`~smallobstacle.geometry.hha.surface_normals`)
  is within ``max_tilt_deg`` of the plane's (the low rows of a box's side are not road),
  after a 3x3 opening, in an 8-connected component that reaches the ground in front of
  the robot (the bottom ``seed_rows`` share of rows, the middle half of the columns);
* **obstacle**: a usable reading within the *reliable range* (where ``k sigma(z) <=
  obstacle_height_m``: the fused segmenter's rule 1), whose smoothed height is at least
  ``obstacle_height_m`` (5 cm: the paper's smallest obstacles), after a 3x3 opening in a
  component of at least ``min_obstacle_area_px`` pixels (given at 640x480, scaled with
  the image area), inside the road's Eq. 3 ROI (:func:`smallobstacle.roi.road_roi`, the
  project's one rule) and not road;
* **others**: a reading whose ray points more than ``horizon_margin_deg`` above the
  plane's horizon: the ground is never there, and a road's filled outer contour never
  reaches above its highest pixel, so such a pixel is neither road nor enclosed by it.
  Raised readings outside the road's contour below the horizon stay ignore: the labelled
  road ends at the road range, so its contour is smaller than the true road's and an
  obstacle beyond it may well lie inside the true one;
* **not road** (stage 1 only, version 3): a reading at any depth, not within
  ``edge_margin_px`` of a depth step larger than both the edge rule's and ``3 k
  sigma(z)`` (far readings' noise is no edge), whose raw and
  3x3 heights both stand at least ``max(obstacle_height_m, k sigma(z)) + z
  tan(plane_error_deg)`` above the plane (the plane's own tilt error grows with depth),
  after a 3x3 opening in a component of at least ``min_obstacle_area_px``, and every
  obstacle and others pixel. Whether such a reading far away is an obstacle or a wall
  depends on a road contour the geometry cannot see there (stage 2: ignore), but it is
  no floor: stage 1 learns *not road* on it (:func:`smallobstacle.training.losses.
  not_road_loss`), which keeps a fine-tuned road off the far walls and furniture;
* **ignore** (255): everything else: no reading, beyond the ranges, heights in the band
  between the road tolerance and the obstacle height or below the plane (holes, steps
  down, noise), tilted surfaces, depth edges, small components.

Because the labelled road is (where the rule holds) a subset of the true road, its ROI
is a subset of the true ROI (filling outer contours is monotone), so an obstacle label
inside it is a true obstacle wherever the reading truly stands above the floor.

Stage-1 labels: the model's road scene class (``road_scene_id``, e.g. ``floor`` indoors,
:mod:`smallobstacle.labels`) on the road, ``not_road_scene_id`` (the labelled dataset's
extra class :data:`smallobstacle.labels.NOT_ROAD_CLASS`) on the not-road pixels, 255
elsewhere. Whole-image numpy / OpenCV work,
no loop over pixels.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from smallobstacle import labels
from smallobstacle.frame import Frame, InputError
from smallobstacle.geometry.hha import surface_normals
from smallobstacle.geometry.plane import GroundPlane, heights_above
from smallobstacle.geometry.sensing import reliable_range_m
from smallobstacle.roi import road_roi

VERSION = 3  # of the rule below, in every labelled dataset (2: 9 px normals, 3: not road)
REFERENCE_AREA = 640 * 480    # the image area min_obstacle_area_px is given at
_OPEN = np.ones((3, 3), np.uint8)

Sigma = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class LabelRule:
    """The thresholds of the geometry labels (module docstring); metres, degrees, pixels."""

    obstacle_height_m: float = 0.05
    sigmas: float = 3.0
    road_band: float = 0.4
    road_tolerance_min_m: float = 0.01
    smooth_px: int = 15
    independent_readings: int = 25
    obstacle_smooth_px: int = 3
    max_tilt_deg: float = 15.0
    normal_window: int = 9       # real Kinect depth: 5 px normals left the office floor speckled
    edge_rel: float = 0.04
    edge_margin_px: int = 2
    min_obstacle_area_px: float = 25.0
    seed_rows: float = 0.1
    horizon_margin_deg: float = 3.0
    plane_error_deg: float = 1.0

    def __post_init__(self) -> None:
        for name in ("obstacle_height_m", "sigmas", "road_tolerance_min_m", "edge_rel",
                     "max_tilt_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"labels: {name} must be positive, got {value}")
        if not 0 < self.road_band < 1:
            raise InputError(f"labels: road_band must lie in (0, 1), got {self.road_band}")
        if self.road_tolerance_min_m >= self.road_band * self.obstacle_height_m:
            raise InputError("labels: road_tolerance_min_m must be below road_band * "
                             f"obstacle_height_m ({self.road_tolerance_min_m} >= "
                             f"{self.road_band * self.obstacle_height_m:g})")
        for name in ("smooth_px", "obstacle_smooth_px", "normal_window"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1 and value % 2 == 1):
                raise InputError(f"labels: {name} must be an odd positive integer, got {value}")
        if not (isinstance(self.independent_readings, int)
                and 1 <= self.independent_readings <= self.smooth_px ** 2):
            raise InputError("labels: independent_readings must be an integer in 1..smooth_px^2,"
                             f" got {self.independent_readings}")
        if not (isinstance(self.edge_margin_px, int) and self.edge_margin_px >= 0):
            raise InputError(f"labels: edge_margin_px must be >= 0, got {self.edge_margin_px}")
        if not self.min_obstacle_area_px >= 0:
            raise InputError("labels: min_obstacle_area_px must be >= 0")
        if not 0 < self.seed_rows <= 1:
            raise InputError(f"labels: seed_rows must lie in (0, 1], got {self.seed_rows}")
        if not 0 <= self.horizon_margin_deg < 90:
            raise InputError("labels: horizon_margin_deg must lie in [0, 90)")
        if not 0 <= self.plane_error_deg < 45:
            raise InputError("labels: plane_error_deg must lie in [0, 45)")

    def to_json(self) -> dict:
        return asdict(self)

    def smoothed_sigma(self, sigma: Sigma) -> Sigma:
        """The noise of a ``smooth_px`` box mean: ``sigma(z) / sqrt(independent_readings)``."""
        scale = 1.0 / math.sqrt(self.independent_readings)
        return lambda z: np.asarray(sigma(z)) * scale

    def road_range_m(self, sigma: Sigma) -> float:
        """The deepest reading that may be road: ``k sigma_mean(z) <= road_band * obstacle
        height`` (the smoothed road band stays well below an obstacle's height)."""
        return reliable_range_m(self.smoothed_sigma(sigma),
                                self.road_band * self.obstacle_height_m, sigmas=self.sigmas)

    def obstacle_range_m(self, sigma: Sigma) -> float:
        """The deepest reading that may be an obstacle: ``k sigma(z) <= obstacle_height_m``
        (a single reading's noise: the fused segmenter's rule 1)."""
        return reliable_range_m(sigma, self.obstacle_height_m, sigmas=self.sigmas)


@dataclass
class GeometryLabels:
    """One frame's labels. ``stage2``: ``(H, W)`` uint8 0 road / 1 obstacle / 2 others /
    255 ignore; ``scene``: ``(H, W)`` uint8, the road scene id on the road, else 255;
    ``road``, ``obstacle``, ``others``: ``(H, W)`` bool; ``height``: ``(H, W)`` float32
    smoothed metres above the plane (NaN without a reading); ``not_road``: ``(H, W)``
    bool, known not road (stage 1; obstacle and others included); ``road_range_m`` and
    ``obstacle_range_m``: the depths the two classes were labelled up to."""

    stage2: np.ndarray
    scene: np.ndarray
    road: np.ndarray
    obstacle: np.ndarray
    others: np.ndarray
    not_road: np.ndarray
    height: np.ndarray
    road_range_m: float
    obstacle_range_m: float


def _box_mean(values: np.ndarray, valid: np.ndarray, size: int) -> np.ndarray:
    """The mean of ``values`` over the ``valid`` pixels of each ``size`` box (NaN where
    the box holds none); ``(H, W)`` float32."""
    if size == 1:
        return np.where(valid, values, np.nan).astype(np.float32)
    box = (size, size)
    total = cv2.boxFilter(np.where(valid, values, 0).astype(np.float32), -1, box,
                          normalize=False, borderType=cv2.BORDER_REPLICATE)
    count = cv2.boxFilter(valid.astype(np.float32), -1, box, normalize=False,
                          borderType=cv2.BORDER_REPLICATE)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0.5, total / count, np.nan).astype(np.float32)


def depth_edges(depth: np.ndarray, valid: np.ndarray, edge_rel: float,
                margin_px: int, min_step_m: np.ndarray | float = 0.0) -> np.ndarray:
    """``(H, W)`` bool: readings within ``margin_px`` of a depth discontinuity, where the
    depth range of the 3x3 readings around a reading (holes left out) exceeds both
    ``edge_rel`` times its depth and ``min_step_m`` (metres, or ``(H, W)``: e.g. a
    multiple of the sensor's noise, so that noise alone is no edge)."""
    z = np.where(valid, depth, 0).astype(np.float32)
    near_max = cv2.dilate(z, _OPEN)
    near_min = cv2.erode(np.where(valid, z, np.float32(1e6)), _OPEN)
    edge = valid & (near_max - near_min > np.maximum(edge_rel * z, min_step_m))
    if margin_px > 0:
        size = 2 * margin_px + 1
        edge = cv2.dilate(edge.astype(np.uint8), np.ones((size, size), np.uint8)) > 0
    return edge


def above_horizon(shape: tuple[int, int], frame: Frame, plane: GroundPlane,
                  margin_deg: float) -> np.ndarray:
    """``(H, W)`` bool: pixels whose ray points more than ``margin_deg`` above the plane
    (never the ground: ``sin(elevation) = r . n / |r|`` with ``n`` the plane's normal)."""
    h, w = shape
    k, n = frame.intrinsics, plane.normal
    u = ((np.arange(w) - k.cx) / k.fx)[None, :]
    v = ((np.arange(h) - k.cy) / k.fy)[:, None]
    along = n[0] * u + n[1] * v + n[2]
    norm = np.sqrt(u * u + v * v + 1.0)
    return along / norm > math.sin(math.radians(margin_deg))


def _components_touching(mask: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """``mask`` (bool) reduced to its 8-connected components that meet ``seed`` (bool)."""
    n, ids = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    keep[np.unique(ids[seed & mask])] = True
    keep[0] = False
    return keep[ids]


def _components_at_least(mask: np.ndarray, min_area: float) -> np.ndarray:
    """``mask`` (bool) reduced to its 8-connected components of at least ``min_area`` px."""
    n, ids, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = stats[:, cv2.CC_STAT_AREA] >= min_area
    keep[0] = False
    return keep[ids]


def geometry_labels(frame: Frame, plane: GroundPlane, sigma: Sigma,
                    rule: LabelRule | None = None, road_scene_id: int = 0,
                    not_road_scene_id: int | None = None) -> GeometryLabels:
    """The geometry labels of ``frame`` on ``plane`` (module docstring).

    Args:
        frame: the frame (its ``depth`` ``(H, W)`` metres, 0 / NaN = none, and intrinsics).
        plane: its ground plane, in the camera frame.
        sigma: the sensor's axial noise, metres at depth ``z`` (a vectorised callable).
        rule: the thresholds (default :class:`LabelRule()`).
        road_scene_id: the stage-1 id of the model's road scene class (``scene`` labels).
        not_road_scene_id: the ``scene`` id of the not-road pixels (None: 255 there).
    """
    if not isinstance(frame, Frame):
        raise InputError(f"geometry_labels: expected a Frame, got {type(frame).__name__}")
    if not isinstance(plane, GroundPlane):
        raise InputError(f"geometry_labels: expected a GroundPlane, got {type(plane).__name__}")
    rule = LabelRule() if rule is None else rule
    for name, value in (("road_scene_id", road_scene_id),
                        ("not_road_scene_id", not_road_scene_id)):
        if value is not None and not 0 <= value < labels.IGNORE:
            raise InputError(f"geometry_labels: {name} must lie in 0..254, got {value}")
    depth = frame.depth
    shape = depth.shape
    valid = frame.valid_depth
    z = np.where(valid, depth, 0).astype(np.float32)
    raw = heights_above(depth, frame.intrinsics, plane)
    height = _box_mean(raw, valid, rule.smooth_px)
    local = _box_mean(raw, valid, rule.obstacle_smooth_px)
    usable = valid & ~depth_edges(depth, valid, rule.edge_rel, rule.edge_margin_px)
    road_range, obstacle_range = rule.road_range_m(sigma), rule.obstacle_range_m(sigma)

    with np.errstate(invalid="ignore"):
        noise = np.asarray(sigma(z), np.float32)
        outlier = np.maximum(rule.road_tolerance_min_m, rule.sigmas * noise)
        tolerance = np.maximum(rule.road_tolerance_min_m, rule.sigmas * noise
                               / np.float32(math.sqrt(rule.independent_readings)))
        normals = surface_normals(depth, frame.intrinsics, rule.normal_window)
        level = normals @ plane.normal.astype(np.float32) >= math.cos(
            math.radians(rule.max_tilt_deg))
        road = (usable & (z <= road_range) & level & (np.abs(raw) <= outlier)
                & (np.abs(height) <= tolerance))
        raised = usable & (z <= obstacle_range) & (local >= rule.obstacle_height_m)
        standing = (np.maximum(rule.obstacle_height_m, rule.sigmas * noise)
                    + z * np.float32(math.tan(math.radians(rule.plane_error_deg))))
        # noise-aware edges: far readings' own noise is no depth step (a 3x3 range of
        # pure noise is about 3 sigma, and 9 sigma practically never)
        steady = valid & ~depth_edges(depth, valid, rule.edge_rel, rule.edge_margin_px,
                                      3 * rule.sigmas * noise)
        above = steady & (raw >= standing) & (local >= standing)
    road = cv2.morphologyEx(road.astype(np.uint8), cv2.MORPH_OPEN, _OPEN) > 0
    h, w = shape
    seed = np.zeros(shape, bool)
    seed[h - max(1, round(rule.seed_rows * h)):, w // 4: w - w // 4] = True
    road = _components_touching(road, seed)

    raised = cv2.morphologyEx(raised.astype(np.uint8), cv2.MORPH_OPEN, _OPEN) > 0
    min_area = rule.min_obstacle_area_px * depth.size / REFERENCE_AREA
    raised = _components_at_least(raised, min_area)
    obstacle = raised & (road_roi(road) != 0) & ~road
    others = valid & above_horizon(shape, frame, plane, rule.horizon_margin_deg) \
        & ~road & ~obstacle
    above = cv2.morphologyEx(above.astype(np.uint8), cv2.MORPH_OPEN, _OPEN) > 0
    not_road = (_components_at_least(above, min_area) | obstacle | others) & ~road

    stage2 = np.full(shape, labels.IGNORE, np.uint8)
    stage2[others] = labels.OTHERS
    stage2[obstacle] = labels.OBSTACLE
    stage2[road] = labels.ROAD
    scene = np.full(shape, labels.IGNORE, np.uint8)
    if not_road_scene_id is not None:
        scene[not_road] = not_road_scene_id
    scene[road] = road_scene_id
    return GeometryLabels(stage2, scene, road, obstacle, others, not_road, height,
                          road_range, obstacle_range)
