"""The paper's evaluation (Sec. 4.2, Tables 1-3) accumulated over a stream of frames.

:class:`Evaluator` ``.update(frame, result)`` scores one :class:`~smallobstacle.pipeline.
PipelineResult` against the ground truth the frame carries in ``frame.extras`` (``label``,
``scene``, ``instance``, ``flow``, ``flow_valid``, ``path_mean``, as
:func:`smallobstacle.sources.open_source` gives them); ``.report()`` gives the metrics:

* ``miou1``: stage-1 scene mIoU. The segmenter's class list may differ from the data's (a
  model trained indoors and outdoors predicts the union): predicted ids are mapped to the
  data's classes *by name*, a class the data does not have counts as wrong, and the IoU is
  averaged over the data's classes only (those present in ground truth or prediction).
* ``miou2``: stage-2 mIoU over road / obstacle / others (``SegResult.stage2``).
* ``odr``, ``nofp`` (Eqs. 16-17) on the binary road image the segmenter outputs, and
  ``odr_refined``, ``nofp_refined`` on the road after the morphology (what the planner
  sees). ``odr_refined_off_road`` is the planner's view of the same: the share of the
  headline's true obstacles at least half of whose pixels are off the refined road (an
  obstacle the erosion joined to the road's border is no longer a hole inside the ROI, so
  ``odr_refined`` misses it, but the planner still keeps off it; so does an obstacle the
  network missed that the erosion's margin happens to cover). One rule for predicted
  obstacles (:func:`predicted_obstacles`): the non-road pixels inside the Eq. 3 ROI of
  that road (:func:`smallobstacle.roi.road_roi`), as the ground truth defines obstacles
  (:func:`smallobstacle.sim.world.stage2_label`); their 8-connected components are the
  predicted instances, matched by :func:`smallobstacle.evaluation.metrics.instance_scores`.
* The headline ``odr`` counts the true obstacles within ``range_m`` and of at least
  ``min_area_px`` visible pixels (given at 640x480, scaled with the image area); ``nofp``
  counts the false predicted components of at least that area. ``odr_headline_by_size``
  splits the headline's obstacles by size; ``odr_by_size`` and
  ``odr_by_distance`` report every true obstacle (:func:`obstacle_geometry` says how size
  and distance are measured).
* ``hausdorff_m`` (Table 3): over the frames with a ground-truth route
  (:func:`true_path_m`), ``frames`` of them entered with a planned metric path and
  ``no_path`` is the share that had none (blocked at the start, no destination).
  ``median`` and ``mean`` of :func:`path_distance_m` are over the ``frames`` that
  planned; ``median_failed_inf`` counts a missing path as a failure (an infinite
  distance), so a segmenter that fails to plan is penalised (null when half or more of
  the frames failed). Compare segmenters on ``median_failed_inf``, or on ``median`` only
  together with ``no_path``: the ``frames`` that entered differ between segmenters.
* ``temporal_consistency``: mean over consecutive frame pairs of
  :func:`smallobstacle.evaluation.metrics.temporal_consistency` of the binary road images, the
  previous warped by the ground-truth flow (mean IoU of road and non-road where the flow is
  valid).
* ``fps``: frames per second of the segmenter and the back half (``timings_ms["total"]``).

A metric the data cannot support is ``None``, never 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import ndimage

from smallobstacle.evaluation.metrics import ConfusionMatrix, hausdorff_m, instance_scores
from smallobstacle.evaluation.metrics import temporal_consistency as flow_consistency
from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.labels import IGNORE, NOT_ROAD_CLASS, STAGE2_CLASSES, obstacle_instances
from smallobstacle.pipeline import PipelineResult, ground_model
from smallobstacle.roi import predicted_obstacles  # noqa: F401 (re-exported)

REFERENCE_AREA = 640 * 480          # the image area ``min_area_px`` is given at
SIZE_BINS_M: tuple[float, ...] = (0.0, 0.05, 0.10, 0.20, 0.50, math.inf)
DISTANCE_BINS_M: tuple[float, ...] = (0.0, 2.0, 4.0, math.inf)
PLANNING_RANGE_M = {"indoor": 5.0, "outdoor": 10.0}   # the headline ODR's default range


def planning_range_m(scenario: str | None) -> float:
    """The default planning range of a scenario: 10 m outdoors, 5 m otherwise."""
    return PLANNING_RANGE_M.get(scenario or "indoor", PLANNING_RANGE_M["indoor"])


def _ahead(points: np.ndarray, range_m: float) -> np.ndarray | None:
    """The finite points of a path ``(N, 2)`` m at most ``range_m`` ahead; None when
    fewer than two remain."""
    points = np.asarray(points, np.float64).reshape(-1, 2)
    keep = points[np.isfinite(points).all(axis=1) & (points[:, 0] <= range_m)]
    return keep if len(keep) >= 2 else None


def true_path_m(frame: Frame, range_m: float = 5.0) -> np.ndarray | None:
    """The source's ground-truth walking route (``frame.extras["path_mean"]``, pixels
    projected to the ground), ``(N, 2)`` robot-frame metres, cut to at most ``range_m``
    ahead; None when the frame has none there or the camera mounting is unknown."""
    truth, ground = frame.extras.get("path_mean"), ground_model(frame)
    if truth is None or ground is None:
        return None
    x, y = ground.pixel_to_ground(truth[:, 0], truth[:, 1])
    return _ahead(np.stack([x, y], axis=1), range_m)


def path_distance_m(frame: Frame, plan, range_m: float = 5.0) -> float | None:
    """Hausdorff distance (metres, Table 3's measure) between the planned path and the
    source's ground-truth walking route (:func:`true_path_m`), both cut to the points at
    most ``range_m`` ahead; None when either is missing or shorter than two points there,
    or the camera mounting is unknown.

    The paper does not say how far its paths reach. A path to a destination near the
    horizon ends tens of metres ahead, where one pixel spans metres of ground, so the
    far end would dominate the distance; within the depth sensor's reliable range it
    measures how the robot will actually walk."""
    truth = true_path_m(frame, range_m)
    planned = None if plan.path_m is None else _ahead(plan.path_m, range_m)
    if truth is None or planned is None:
        return None
    return hausdorff_m(planned, truth)


def obstacle_geometry(instances: np.ndarray, n: int, depth: np.ndarray,
                      intrinsics: CameraIntrinsics, camera_pitch_deg: float | None = None,
                      ground: GroundModel | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Size and ground distance of each true obstacle, ``(sizes_m (n,), distances_m (n,))``
    float64, indexed by instance id − 1 (``instances``: ``(H, W)`` ids ``1..n``).

    The dataset format stores no true sizes, so they are estimated from the image:

    * **distance**: the median, over the instance's pixels with a depth reading, of the
      horizontal distance of the point from the spot on the ground under the camera
      (camera-frame point rotated by the pitch, 0 when unknown). Without any reading it
      is the ground distance of the instance's lowest pixel row (at its centre column),
      where it stands on a flat floor (``ground``); without that, NaN.
    * **size**: the width of the instance's bounding box in pixels times its median
      depth (camera z) over ``fx``: the obstacle's extent across the view. A box partly
      hidden or cut by the image border measures smaller than it is.
    """
    if n == 0:
        return np.zeros(0), np.zeros(0)
    k = intrinsics
    z = np.asarray(depth, np.float64)
    z = np.where(np.isfinite(z) & (z > 0), z, np.nan)
    phi = math.radians(camera_pitch_deg or 0.0)
    h, w = z.shape
    y_cam = (np.arange(h)[:, None] - k.cy) / k.fy * z
    x_cam = (np.arange(w)[None, :] - k.cx) / k.fx * z
    horizontal = np.hypot(z * math.cos(phi) - y_cam * math.sin(phi), x_cam)
    seen = np.where(np.isfinite(z), instances, 0)
    index = np.arange(1, n + 1)
    readings = np.bincount(seen.ravel(), minlength=n + 1)[1:]
    with np.errstate(invalid="ignore"):
        z_med = np.where(readings > 0, ndimage.median(np.nan_to_num(z), seen, index), np.nan)
        distance = np.where(readings > 0,
                            ndimage.median(np.nan_to_num(horizontal), seen, index), np.nan)
    boxes = ndimage.find_objects(instances, max_label=n)
    width = np.array([0 if b is None else b[1].stop - b[1].start for b in boxes], np.float64)
    blind = (readings == 0) & (width > 0)
    if ground is not None and blind.any():
        bottom = np.array([b[0].stop - 1 for b, m in zip(boxes, blind, strict=True) if m])
        centre = np.array([(b[1].start + b[1].stop - 1) / 2
                           for b, m in zip(boxes, blind, strict=True) if m])
        gx, gy = ground.pixel_to_ground(bottom, centre)
        gphi = math.radians(ground.camera_pitch_deg)
        distance[blind] = np.hypot(gx, gy)
        z_med[blind] = gx * math.cos(gphi) + ground.camera_height_m * math.sin(gphi)
    return width * z_med / k.fx, distance


def _bin_labels(edges: Sequence[float], unit: str, scale: float) -> list[str]:
    def fmt(v: float) -> str:
        return f"{v * scale:g}"
    return [f"{fmt(lo)}{unit}+" if math.isinf(hi) else f"{fmt(lo)}-{fmt(hi)}{unit}"
            for lo, hi in zip(edges[:-1], edges[1:], strict=True)]


SIZE_BIN_LABELS = _bin_labels(SIZE_BINS_M, "cm", 100)          # "0-5cm", ..., "50cm+"
DISTANCE_BIN_LABELS = _bin_labels(DISTANCE_BINS_M, "m", 1)     # "0-2m", "2-4m", "4m+"


def _number(x: float | None, digits: int = 4) -> float | None:
    """A JSON-safe number: None for None or NaN, else rounded."""
    return None if x is None or not math.isfinite(x) else round(float(x), digits)


class Evaluator:
    """Accumulates the metrics of Sec. 4.2 over a stream (see the module docstring).

    Args:
        scene_classes: the data's stage-1 class names (meta.json ``scene_classes``); None
            when the data has none (``miou1`` is then None).
        predicted_scene_classes: the segmenter's class list (its ``scene_classes``); None =
            the data's own ids (the ground-truth segmenter); an empty tuple = the segmenter
            predicts no scene classes (``miou1`` is None).
        range_m: the headline ODR counts true obstacles at most this far (metres).
        min_area_px: the headline ODR's and NOFP's minimum visible area, in pixels at
            640x480 (scaled with the frame's area).
        path_range_m: how far ahead paths are compared (:func:`path_distance_m`).
        unavailable: metrics the data cannot support (``SmallObsDataset.
            unavailable_metrics()`` keys: ``miou1``, ``hausdorff``,
            ``temporal_consistency``), reported as None.

    Call :meth:`reset` where a new sequence starts (consecutive-frame pairs stop there).
    """

    def __init__(self, scene_classes: Sequence[str] | None = None,
                 predicted_scene_classes: Sequence[str] | None = None, *,
                 range_m: float = 5.0, min_area_px: float = 25.0, path_range_m: float = 5.0,
                 unavailable: Sequence[str] = ()) -> None:
        if not range_m > 0:
            raise InputError(f"range_m must be positive, got {range_m}")
        if not min_area_px >= 0:
            raise InputError(f"min_area_px must be >= 0, got {min_area_px}")
        self.range_m, self.min_area_px, self.path_range_m = range_m, min_area_px, path_range_m
        self.unavailable = set(unavailable)
        self.scene_classes = None if scene_classes is None else tuple(scene_classes)
        self._scene_lut = self._scene_mapping(predicted_scene_classes)
        # geometry labels' "not road" names no class: out of mIoU1 (it is not a class a
        # model predicts; stage 2's metrics judge the road)
        self._no_class_id = (self.scene_classes.index(NOT_ROAD_CLASS) if
                             self.scene_classes and NOT_ROAD_CLASS in self.scene_classes
                             else None)
        self.stage1 = (None if self._scene_lut is None
                       else ConfusionMatrix(len(self.scene_classes) + 1))
        self.stage2 = ConfusionMatrix(len(STAGE2_CLASSES) + 1)  # last: anything else
        # One row per true obstacle instance seen: its area (px), whether it passes the
        # headline filter, size, distance, detected on the raw / refined road.
        self._obstacles: list[np.ndarray] = []
        self.false_raw = self.false_refined = 0     # false predictions >= the min area
        self.frames = 0
        self.total_ms = 0.0
        self.distances: list[float] = []
        self.no_path = 0  # frames with a true route but no planned metric path
        self.consistency: list[float] = []
        self._prev_road: np.ndarray | None = None

    def _scene_mapping(self, predicted: Sequence[str] | None) -> np.ndarray | None:
        """``(256,)`` lookup predicted id -> data id (``C`` = not a data class), or None
        when mIoU1 cannot be measured."""
        if self.scene_classes is None or "miou1" in self.unavailable:
            return None
        c = len(self.scene_classes)
        lut = np.full(256, c, np.int64)
        if predicted is None:
            lut[:c] = np.arange(c)
        elif len(predicted) == 0:
            return None
        else:
            for j, name in enumerate(predicted):
                if name in self.scene_classes:
                    lut[j] = self.scene_classes.index(name)
        return lut

    def reset(self) -> None:
        """A new sequence starts: the next frame has no previous frame to compare with."""
        self._prev_road = None

    def update(self, frame: Frame, result: PipelineResult) -> None:
        """Score one frame's :class:`~smallobstacle.pipeline.PipelineResult`."""
        label = frame.extras.get("label")
        if label is None:
            raise InputError(f"frame {frame.name or '?'}: no ground-truth labels to evaluate")
        seg = result.seg
        self.frames += 1
        self.total_ms += float(result.timings_ms["total"])
        self.stage2.update(np.minimum(seg.stage2, len(STAGE2_CLASSES)), label)
        scene = frame.extras.get("scene")
        if self.stage1 is not None and scene is not None:
            if self._no_class_id is not None:
                scene = np.where(scene == self._no_class_id, IGNORE, scene)
            self.stage1.update(self._scene_lut[seg.scene], scene)

        ignore = label == IGNORE
        instances, n = obstacle_instances(label, frame.extras.get("instance"))
        min_area = self.min_area_px * label.size / REFERENCE_AREA
        raw = instance_scores(predicted_obstacles(seg.road), instances, ignore)
        refined = instance_scores(predicted_obstacles(result.refined_road), instances, ignore)
        self.false_raw += int((raw["false"] & (raw["pred_area"] >= min_area)).sum())
        self.false_refined += int((refined["false"] & (refined["pred_area"] >= min_area)).sum())
        size, distance = obstacle_geometry(instances, n, frame.depth, frame.intrinsics,
                                           frame.camera_pitch_deg, ground_model(frame))
        area = raw["gt_area"].astype(np.float64)
        with np.errstate(invalid="ignore"):
            headline = (area >= min_area) & (distance <= self.range_m)
        # the planner's view: at least half of each true obstacle off the refined road
        ids = instances.ravel().astype(np.int64)
        off = np.bincount(ids, (result.refined_road.ravel() == 0), minlength=n + 1)[1:]
        off_road = 2 * off >= np.maximum(raw["gt_area"], 1)
        self._obstacles.append(np.stack([area, headline, size, distance, raw["detected"],
                                         refined["detected"], off_road], axis=1))

        if true_path_m(frame, self.path_range_m) is not None:
            d = path_distance_m(frame, result.plan, self.path_range_m)
            if d is None:
                self.no_path += 1
            else:
                self.distances.append(d)
        flow, valid = frame.extras.get("flow"), frame.extras.get("flow_valid")
        if self._prev_road is not None and flow is not None:
            tc = flow_consistency(self._prev_road, seg.road, np.nan_to_num(flow),
                                  valid=valid)
            if math.isfinite(tc):
                self.consistency.append(tc)
        self._prev_road = seg.road

    def _table(self) -> np.ndarray:
        return np.concatenate(self._obstacles) if self._obstacles else np.zeros((0, 7))

    def _odr(self, rows: np.ndarray, refined: bool = False) -> float | None:
        return _number(rows[:, 5 if refined else 4].mean()) if len(rows) else None

    def by_bins(self, column: str, refined: bool = False, headline: bool = False) -> dict:
        """ODR per size (``column="size"``, :data:`SIZE_BINS_M`) or distance (``"distance"``,
        :data:`DISTANCE_BINS_M`) bin, every true obstacle (``headline``: only the headline
        ODR's): ``{label: {"TI", "SPI", "odr"}}`` (obstacles whose size or distance is
        unknown are in no bin)."""
        t = self._table()
        if headline:
            t = t[t[:, 1] == 1]
        edges, names, col = ((SIZE_BINS_M, SIZE_BIN_LABELS, 2) if column == "size"
                             else (DISTANCE_BINS_M, DISTANCE_BIN_LABELS, 3))
        which = np.searchsorted(edges, t[:, col], side="right") - 1   # NaN -> len(edges)
        out = {}
        for b, name in enumerate(names):
            rows = t[which == b]
            out[name] = {"TI": len(rows), "SPI": int(rows[:, 5 if refined else 4].sum()),
                         "odr": self._odr(rows, refined)}
        return out

    def size_distance_table(self, refined: bool = True) -> dict:
        """``{size label: {distance label: {"TI", "SPI", "odr"}}}`` over every true
        obstacle (on the refined road by default: which sizes survive the morphology how
        far away)."""
        t = self._table()
        s = np.searchsorted(SIZE_BINS_M, t[:, 2], side="right") - 1
        d = np.searchsorted(DISTANCE_BINS_M, t[:, 3], side="right") - 1
        col = 5 if refined else 4
        return {sn: {dn: {"TI": int(((s == i) & (d == j)).sum()),
                          "SPI": int(t[(s == i) & (d == j), col].sum()),
                          "odr": self._odr(t[(s == i) & (d == j)], refined)}
                     for j, dn in enumerate(DISTANCE_BIN_LABELS)}
                for i, sn in enumerate(SIZE_BIN_LABELS)}

    @staticmethod
    def _miou(cm: ConfusionMatrix | None, classes: int) -> float | None:
        if cm is None or cm.matrix.sum() == 0:
            return None
        iou = cm.iou()[:classes]
        return _number(float(np.nanmean(iou))) if np.isfinite(iou).any() else None

    def report(self) -> dict:
        """The metrics as plain JSON-ready values (None where not measurable)."""
        t = self._table()
        head = t[t[:, 1] == 1]
        frames = self.frames
        routes = len(self.distances) + self.no_path
        with_failures = np.array(self.distances + [math.inf] * self.no_path)
        haus = (None if "hausdorff" in self.unavailable or routes == 0 else {
            "median": _number(float(np.median(self.distances))) if self.distances else None,
            "mean": _number(float(np.mean(self.distances))) if self.distances else None,
            "median_failed_inf": (_number(float(np.median(with_failures)))
                                  if 2 * self.no_path < routes else None),
            "frames": len(self.distances), "no_path": _number(self.no_path / routes)})
        tc = (None if "temporal_consistency" in self.unavailable or not self.consistency
              else _number(float(np.mean(self.consistency))))
        return {
            "miou1": self._miou(self.stage1, len(self.scene_classes or ())),
            "miou2": self._miou(self.stage2, len(STAGE2_CLASSES)),
            "odr": self._odr(head),
            "nofp": _number(self.false_raw / frames) if frames else None,
            "odr_refined": self._odr(head, refined=True),
            "nofp_refined": _number(self.false_refined / frames) if frames else None,
            "odr_refined_off_road": _number(head[:, 6].mean()) if len(head) else None,
            "odr_by_size": self.by_bins("size"),
            "odr_headline_by_size": self.by_bins("size", headline=True),
            "odr_by_distance": self.by_bins("distance"),
            "hausdorff_m": haus,
            "temporal_consistency": tc,
            "fps": _number(1000.0 * frames / self.total_ms, 2) if self.total_ms > 0 else None,
            "frames": frames,
        }
