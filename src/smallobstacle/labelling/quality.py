"""How good the labels are: made labels scored against a source's true labels, per pixel.

For a source that has true labels (the simulated splits), labelled as if it had none:

* **precision** of a class: of the pixels labelled that class where the truth is not
  ignore, the share the truth gives that class; **recall**: of the pixels the truth gives
  that class, the share labelled so (a pixel left ignore counts as missed);
* **by distance** (0-2, 2-4, 4-6, 6+ m): a pixel's distance is the horizontal distance
  from the spot under the camera to its reading, or without a reading to where its ray
  meets the ground plane (above the horizon: 6+ m);
* **by size** (:data:`~smallobstacle.evaluation.evaluator.SIZE_BINS_M`, sizes as
  :func:`~smallobstacle.evaluation.evaluator.obstacle_geometry` measures them): obstacle
  recall over the true instances of each size (pixels, and instances with at least one
  pixel labelled obstacle), precision over the labelled obstacle components of each size;
* **ignored**: the share of all pixels left 255;
* **not road** (stage 1's label, where given): precision = of the pixels labelled not
  road where the truth is not ignore, the share the truth does not call road; recall =
  of the true non-road pixels (obstacle and others), the share labelled so.
"""

from __future__ import annotations

import math

import numpy as np

from smallobstacle import labels
from smallobstacle.evaluation.evaluator import SIZE_BIN_LABELS, SIZE_BINS_M, obstacle_geometry
from smallobstacle.frame import Frame, InputError
from smallobstacle.geometry.plane import GroundPlane

DISTANCE_BINS_M: tuple[float, ...] = (0.0, 2.0, 4.0, 6.0, math.inf)
DISTANCE_BIN_LABELS = ("0-2m", "2-4m", "4-6m", "6m+")
CLASSES = {"road": labels.ROAD, "obstacle": labels.OBSTACLE, "others": labels.OTHERS}


def pixel_distance_m(frame: Frame, plane: GroundPlane) -> np.ndarray:
    """``(H, W)`` float64 horizontal distance (metres) of each pixel from the spot on
    ``plane`` under the camera: of its reading ``X`` (``sqrt(|X|^2 - (n . X)^2)``), else of
    where its ray meets the plane; ``inf`` for rays at or above the horizon."""
    k, n, d = frame.intrinsics, plane.normal, plane.offset
    h, w = frame.height, frame.width
    u = ((np.arange(w) - k.cx) / k.fx)[None, :]
    v = ((np.arange(h) - k.cy) / k.fy)[:, None]
    along = n[0] * u + n[1] * v + n[2]                       # r . n, r = (u, v, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(along < -1e-9, -d / along, np.inf)  # ray depth z at the ground
    z = np.where(frame.valid_depth, frame.depth, t_ground)
    squared = (u * u + v * v + 1.0) - along * along          # |r|^2 - (r . n)^2 >= 0
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(z), z * np.sqrt(np.maximum(squared, 0.0)), np.inf)


def _ratio(num: float, den: float) -> float | None:
    return None if den == 0 else round(float(num) / float(den), 4)


class LabelQuality:
    """Scores made stage-2 labels against true ones over a stream (module docstring):
    :meth:`update` per frame, :meth:`report` the JSON-ready summary."""

    def __init__(self) -> None:
        nd, ns = len(DISTANCE_BIN_LABELS), len(SIZE_BIN_LABELS)
        self.frames = 0
        self.pixels = np.zeros(nd, np.int64)
        self.ignored = np.zeros(nd, np.int64)
        # per class: labelled (truth not ignore), correct, truth pixels; by distance bin
        self.labelled = {c: np.zeros(nd, np.int64) for c in CLASSES}
        self.correct = {c: np.zeros(nd, np.int64) for c in CLASSES}
        self.truth = {c: np.zeros(nd, np.int64) for c in CLASSES}
        self.not_road = {k: np.zeros(nd, np.int64) for k in ("labelled", "correct", "truth")}
        # obstacles by size bin: true pixels, found pixels, instances, instances labelled;
        # labelled components' pixels (truth not ignore) and correct ones
        self.size_truth = np.zeros(ns, np.int64)
        self.size_found = np.zeros(ns, np.int64)
        self.size_instances = np.zeros(ns, np.int64)
        self.size_instances_labelled = np.zeros(ns, np.int64)
        self.size_labelled = np.zeros(ns, np.int64)
        self.size_correct = np.zeros(ns, np.int64)

    def update(self, frame: Frame, plane: GroundPlane, made: np.ndarray, truth: np.ndarray,
               instance: np.ndarray | None = None, not_road: np.ndarray | None = None) -> None:
        """Score one frame: ``made`` and ``truth`` ``(H, W)`` uint8 stage-2 labels (0 road,
        1 obstacle, 2 others, 255 ignore); ``instance``: the true obstacle instances
        (``(H, W)`` ids, 0 = none; default the 8-connected components of ``truth == 1``);
        ``not_road``: ``(H, W)`` bool, stage 1's known-not-road pixels (None: not scored);
        distances on ``plane``."""
        made, truth = np.asarray(made), np.asarray(truth)
        if made.shape != truth.shape or made.shape != frame.depth.shape:
            raise InputError(f"label quality: labels {made.shape} and truth {truth.shape} "
                             f"differ from the frame's {frame.depth.shape}")
        nd = len(DISTANCE_BIN_LABELS)
        which = np.searchsorted(DISTANCE_BINS_M, pixel_distance_m(frame, plane),
                                side="right") - 1
        which = np.clip(which, 0, nd - 1).ravel()

        def count(mask: np.ndarray) -> np.ndarray:
            return np.bincount(which[mask.ravel()], minlength=nd)

        self.frames += 1
        self.pixels += np.bincount(which, minlength=nd)
        self.ignored += count(made == labels.IGNORE)
        known = truth != labels.IGNORE
        for name, c in CLASSES.items():
            self.labelled[name] += count((made == c) & known)
            self.correct[name] += count((made == c) & (truth == c))
            self.truth[name] += count(truth == c)
        if not_road is not None:
            true_not_road = known & (truth != labels.ROAD)
            self.not_road["labelled"] += count(not_road & known)
            self.not_road["correct"] += count(not_road & true_not_road)
            self.not_road["truth"] += count(true_not_road)
        self._update_sizes(frame, plane, made, truth, instance)

    def _update_sizes(self, frame: Frame, plane: GroundPlane, made: np.ndarray,
                      truth: np.ndarray, instance: np.ndarray | None) -> None:
        ns = len(SIZE_BIN_LABELS)
        true_obstacle = truth == labels.OBSTACLE
        ids, n = labels.obstacle_instances(truth, instance)
        ids = np.where(true_obstacle, ids, 0)
        pitch = plane.camera_pitch_deg
        if n:
            sizes, _ = obstacle_geometry(ids, n, frame.depth, frame.intrinsics, pitch)
            size_bin = np.clip(np.searchsorted(SIZE_BINS_M, sizes, side="right") - 1, 0, ns - 1)
            size_bin = np.where(np.isfinite(sizes), size_bin, -1)
            area = np.bincount(ids.ravel(), minlength=n + 1)[1:]
            found = np.bincount(ids[made == labels.OBSTACLE], minlength=n + 1)[1:]
            present = (area > 0) & (size_bin >= 0)
            b = size_bin[present]
            self.size_truth += np.bincount(b, area[present], ns).astype(np.int64)
            self.size_found += np.bincount(b, found[present], ns).astype(np.int64)
            self.size_instances += np.bincount(b, minlength=ns)
            self.size_instances_labelled += np.bincount(b, found[present] > 0, ns).astype(
                np.int64)
        made_ids, m = labels.obstacle_instances(made)
        if m:
            sizes, _ = obstacle_geometry(made_ids, m, frame.depth, frame.intrinsics, pitch)
            size_bin = np.clip(np.searchsorted(SIZE_BINS_M, sizes, side="right") - 1, 0, ns - 1)
            size_bin = np.where(np.isfinite(sizes), size_bin, -1)
            known = truth != labels.IGNORE
            labelled = np.bincount(made_ids[known], minlength=m + 1)[1:]
            correct = np.bincount(made_ids[true_obstacle], minlength=m + 1)[1:]
            ok = size_bin >= 0
            self.size_labelled += np.bincount(size_bin[ok], labelled[ok], ns).astype(np.int64)
            self.size_correct += np.bincount(size_bin[ok], correct[ok], ns).astype(np.int64)

    def _scores(self, name: str, sel: slice | int = slice(None)) -> dict:
        return {"precision": _ratio(self.correct[name][sel].sum(), self.labelled[name][sel].sum()),
                "recall": _ratio(self.correct[name][sel].sum(), self.truth[name][sel].sum()),
                "labelled_px": int(self.labelled[name][sel].sum())}

    def _not_road_scores(self, sel: slice | int = slice(None)) -> dict:
        c, n, t = (self.not_road[k][sel].sum() for k in ("correct", "labelled", "truth"))
        return {"precision": _ratio(c, n), "recall": _ratio(c, t), "labelled_px": int(n)}

    def report(self) -> dict:
        """``{"frames", "ignored", "road", "obstacle", "others", "not_road",
        "by_distance", "by_size"}``: precisions and recalls (None where nothing was
        counted; ``not_road`` None where no frame gave one), the share of pixels ignored,
        per distance bin and obstacle size bin (module docstring)."""
        scored = bool(self.not_road["truth"].sum() or self.not_road["labelled"].sum())
        return {
            "frames": self.frames,
            "ignored": _ratio(self.ignored.sum(), self.pixels.sum()),
            **{name: self._scores(name) for name in CLASSES},
            "not_road": self._not_road_scores() if scored else None,
            "by_distance": {
                label: {"road": self._scores("road", i), "obstacle": self._scores("obstacle", i),
                        **({"not_road": self._not_road_scores(i)} if scored else {}),
                        "ignored": _ratio(self.ignored[i], self.pixels[i])}
                for i, label in enumerate(DISTANCE_BIN_LABELS)},
            "by_size": {
                label: {"precision": _ratio(self.size_correct[i], self.size_labelled[i]),
                        "recall": _ratio(self.size_found[i], self.size_truth[i]),
                        "instances": int(self.size_instances[i]),
                        "instances_labelled": int(self.size_instances_labelled[i])}
                for i, label in enumerate(SIZE_BIN_LABELS)},
        }
