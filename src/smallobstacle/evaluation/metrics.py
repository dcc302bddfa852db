"""The paper's evaluation metrics (Sec. 4.2), plus temporal consistency.

* Pixel level: mIoU from a confusion matrix (label 255 = ignore).
* Instance level: obstacle detection rate, ODR = SPI_obs / TI_obs (Eq. 16), and
  non-obstacle false positives, NOFP = FPI_obs / TF (Eq. 17), with ODR broken down
  by obstacle size.
* Path: symmetric Hausdorff distance between planned and ground-truth paths in
  metres, on densely resampled polylines (Table 3); whether a pixel path touches a
  mask (:func:`polyline_touches`, e.g. a true obstacle), on the same resampling.
* Temporal consistency: IoU of consecutive predictions after warping the previous
  one into the current frame by the optical flow (the stability of Fig. "cons").

Instance rules (Sec. 4.2), made precise here
--------------------------------------------
Predicted instances are the 8-connected components of the predicted obstacle
pixels; ground-truth (GT) instances are the 8-connected components of
``label == OBSTACLE`` or a given instance map.

* A predicted instance is a **success prediction for GT instance g** when
  *strictly more* than 50 % of its pixels lie on g (exactly 50 % is not a success).
  A strict majority can hold for at most one g, so every success prediction is
  credited to exactly one GT instance.
* A GT instance is **detected** when at least one predicted instance is a success
  prediction for it; ``SPI`` counts detected GT instances, so several predictions
  on one obstacle count once and ``ODR = SPI / TI <= 1``. A single blob spread
  evenly over two touching obstacles detects neither.
* A predicted instance is a **false prediction** when none of its pixels lies on
  any GT obstacle. Predictions that overlap GT partly but without a majority on
  one instance are neither successes nor false predictions.
* Pixels in an optional ``ignore`` mask (label 255) count for nothing: a predicted
  instance's area and overlaps are measured on the remaining pixels only, and an
  instance lying wholly in ``ignore`` is not counted at all.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import cKDTree

from smallobstacle.frame import InputError
from smallobstacle.labels import IGNORE
from smallobstacle.labels import obstacle_instances as obstacle_instances  # re-exported

# ODR-by-size bins, [lo, hi): GT instance area in pixels (default), or physical size
# in metres when per-instance sizes are given (ObstacleScore(unit="m")).
SIZE_BINS_PX: tuple[float, ...] = (0, 100, 400, 1600, np.inf)
SIZE_BINS_M: tuple[float, ...] = (0, 0.05, 0.10, 0.20, np.inf)


# --------------------------------------------------------------------------- pixel level


class ConfusionMatrix:
    """``(C, C)`` int64 counts, rows = ground truth, columns = prediction.

    Ground-truth pixels equal to 255 are ignored. Merge two with ``+``.
    """

    def __init__(self, num_classes: int, matrix: np.ndarray | None = None) -> None:
        if num_classes < 1:
            raise InputError(f"num_classes must be >= 1, got {num_classes}")
        self.num_classes = int(num_classes)
        self.matrix = (np.zeros((num_classes, num_classes), np.int64) if matrix is None
                       else np.asarray(matrix, np.int64).copy())
        if self.matrix.shape != (num_classes, num_classes):
            raise InputError(f"matrix shape {self.matrix.shape} != ({num_classes}, {num_classes})")

    def update(self, pred: np.ndarray, gt: np.ndarray) -> ConfusionMatrix:
        """Add one prediction/ground-truth pair of class maps (same shape, ints); returns self."""
        pred, gt = np.asarray(pred), np.asarray(gt)
        if pred.shape != gt.shape:
            raise InputError(f"prediction {pred.shape} and ground truth {gt.shape} differ in shape")
        keep = gt != IGNORE
        p, g = pred[keep].astype(np.int64), gt[keep].astype(np.int64)
        c = self.num_classes
        for name, v in (("prediction", p), ("ground truth", g)):
            if v.size and (v.min() < 0 or v.max() >= c):
                raise InputError(f"{name} has class ids outside [0, {c}) "
                                 f"(min {v.min()}, max {v.max()})")
        self.matrix += np.bincount(g * c + p, minlength=c * c).reshape(c, c)
        return self

    def iou(self) -> np.ndarray:
        """``(C,)`` float64 per-class IoU = TP / (TP + FP + FN); NaN where a class is absent."""
        tp = np.diag(self.matrix).astype(np.float64)
        union = self.matrix.sum(0) + self.matrix.sum(1) - tp
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(union > 0, tp / union, np.nan)

    def miou(self) -> float:
        """Mean IoU over the classes present in ground truth or prediction (NaN if none)."""
        iou = self.iou()
        return float(np.nanmean(iou)) if np.isfinite(iou).any() else float("nan")

    def pixel_accuracy(self) -> float:
        total = self.matrix.sum()
        return float(np.trace(self.matrix) / total) if total else float("nan")

    def __add__(self, other: ConfusionMatrix) -> ConfusionMatrix:
        if other.num_classes != self.num_classes:
            raise InputError(f"cannot add confusion matrices of {self.num_classes} and "
                             f"{other.num_classes} classes")
        return ConfusionMatrix(self.num_classes, self.matrix + other.matrix)


# ------------------------------------------------------------------------ instance level


def instance_scores(pred_obstacle_mask: np.ndarray, gt_instances: np.ndarray,
                    ignore: np.ndarray | None = None) -> dict:
    """One frame's instance-level counts under the rules in the module docstring.

    Args:
        pred_obstacle_mask: ``(H, W)`` bool or 0/1, predicted obstacle pixels.
        gt_instances: ``(H, W)`` ints, GT instance ids ``1..n`` without gaps, 0 = no
            obstacle (as :func:`obstacle_instances` returns them).
        ignore: optional ``(H, W)`` bool, pixels that count for nothing.

    Returns a dict: ``TI`` (GT instances), ``SPI`` (detected GT instances), ``FPI``
    (false predictions), ``n_pred`` (predicted instances counted), ``detected``
    ``(TI,)`` bool and ``gt_area`` ``(TI,)`` int64 pixels (``ignore`` included),
    both indexed by GT id − 1, and per predicted instance (component label − 1)
    ``pred_area`` int64 pixels outside ``ignore`` and ``false`` bool (a false prediction).
    """
    pred = np.asarray(pred_obstacle_mask)
    gt = np.asarray(gt_instances)
    if pred.shape != gt.shape or pred.ndim != 2:
        raise InputError(f"prediction {pred.shape} and GT instances {gt.shape} must be the same "
                         "2-D shape")
    n_pred, pred_ids = cv2.connectedComponents((pred != 0).astype(np.uint8), connectivity=8,
                                               ltype=cv2.CV_32S)
    n_gt = int(gt.max(initial=0))
    keep = np.ones(gt.shape, bool) if ignore is None else ~np.asarray(ignore, bool)
    # overlap[p, g] = pixels of predicted instance p on GT instance g (0 = background).
    pairs = pred_ids[keep].astype(np.int64) * (n_gt + 1) + gt[keep].astype(np.int64)
    overlap = np.bincount(pairs, minlength=n_pred * (n_gt + 1)).reshape(n_pred, n_gt + 1)
    gt_area = np.bincount(gt.ravel().astype(np.int64), minlength=n_gt + 1)[1:]
    overlap = overlap[1:]                         # predicted instances only
    area = overlap.sum(1)
    counted = area > 0                            # not wholly inside `ignore`
    success = 2 * overlap[:, 1:] > area[:, None]  # strictly more than 50 % on one GT instance
    detected = success.any(0)
    false = counted & (overlap[:, 0] == area)     # no pixel on any GT obstacle
    return {"TI": n_gt, "SPI": int(detected.sum()), "FPI": int(false.sum()),
            "n_pred": int(counted.sum()), "detected": detected, "gt_area": gt_area,
            "pred_area": area, "false": false}


@dataclass
class ObstacleScore:
    """Accumulates :func:`instance_scores` over test frames: ODR (Eq. 16), NOFP (Eq. 17).

    ODR by obstacle size bins GT instances by pixel area (``unit="px"``, bins
    :data:`SIZE_BINS_PX`) or by a physical size in metres given per instance
    (``unit="m"``, bins :data:`SIZE_BINS_M`); bins are ``[lo, hi)``.
    """

    unit: str = "px"
    bins: tuple[float, ...] | None = None
    TI: int = 0
    SPI: int = 0
    FPI: int = 0
    TF: int = 0
    bin_total: np.ndarray = field(init=False)
    bin_detected: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        if self.unit not in ("px", "m"):
            raise InputError(f"unit must be 'px' or 'm', got {self.unit!r}")
        if self.bins is None:
            self.bins = SIZE_BINS_PX if self.unit == "px" else SIZE_BINS_M
        self.bins = tuple(float(b) for b in self.bins)
        if len(self.bins) < 2 or np.any(np.diff(self.bins) <= 0):
            raise InputError(f"size bins must be increasing, got {self.bins}")
        self.bin_total = np.zeros(len(self.bins) - 1, np.int64)
        self.bin_detected = np.zeros(len(self.bins) - 1, np.int64)

    def update(self, pred_obstacle_mask: np.ndarray, gt_instances: np.ndarray,
               sizes_m: np.ndarray | None = None, ignore: np.ndarray | None = None) -> dict:
        """Score one frame, add it, and return its :func:`instance_scores` dict.

        ``sizes_m``: ``(TI,)`` size of each GT instance in metres (by id − 1); required
        when ``unit="m"``.
        """
        scores = instance_scores(pred_obstacle_mask, gt_instances, ignore)
        if self.unit == "m":
            if sizes_m is None or len(sizes_m) != scores["TI"]:
                raise InputError(f"unit='m' needs sizes_m for each of the {scores['TI']} GT "
                                 "instances")
            sizes = np.asarray(sizes_m, np.float64)
        else:
            sizes = scores["gt_area"].astype(np.float64)
        self.add(scores, sizes)
        return scores

    def add(self, scores: dict, sizes: np.ndarray) -> None:
        """Add a frame's scores; ``sizes`` ``(TI,)`` in this score's unit."""
        self.TI += scores["TI"]
        self.SPI += scores["SPI"]
        self.FPI += scores["FPI"]
        self.TF += 1
        b = np.searchsorted(self.bins, sizes, side="right") - 1
        inside = (b >= 0) & (b < len(self.bin_total))
        nb = len(self.bin_total)
        self.bin_total += np.bincount(b[inside], minlength=nb)
        self.bin_detected += np.bincount(b[inside], weights=scores["detected"][inside],
                                         minlength=nb).astype(np.int64)

    def odr(self) -> float:
        """Eq. 16: SPI_obs / TI_obs (NaN with no GT instances)."""
        return self.SPI / self.TI if self.TI else float("nan")

    def nofp(self) -> float:
        """Eq. 17: FPI_obs / TF, false prediction instances per frame (NaN with no frames)."""
        return self.FPI / self.TF if self.TF else float("nan")

    def odr_by_size(self) -> list[dict]:
        """Per bin: ``{"lo", "hi", "TI", "SPI", "ODR"}`` (ODR NaN for an empty bin)."""
        return [{"lo": lo, "hi": hi, "TI": int(t), "SPI": int(d),
                 "ODR": d / t if t else float("nan")}
                for lo, hi, t, d in zip(self.bins[:-1], self.bins[1:], self.bin_total,
                                        self.bin_detected, strict=True)]

    def summary(self) -> dict:
        return {"TI": self.TI, "SPI": self.SPI, "FPI": self.FPI, "TF": self.TF,
                "ODR": self.odr(), "NOFP": self.nofp(), "unit": self.unit,
                "by_size": self.odr_by_size()}

    def __add__(self, other: ObstacleScore) -> ObstacleScore:
        if (other.unit, other.bins) != (self.unit, self.bins):
            raise InputError("cannot add obstacle scores with different size bins")
        out = ObstacleScore(self.unit, self.bins, self.TI + other.TI, self.SPI + other.SPI,
                            self.FPI + other.FPI, self.TF + other.TF)
        out.bin_total = self.bin_total + other.bin_total
        out.bin_detected = self.bin_detected + other.bin_detected
        return out


# ---------------------------------------------------------------------------------- path


def _as_path(path: np.ndarray, what: str) -> np.ndarray:
    p = np.asarray(path, np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) == 0:
        raise InputError(f"{what}: expected a non-empty (N, 2) array of points, got {p.shape}")
    if not np.isfinite(p).all():
        raise InputError(f"{what}: contains non-finite points")
    return p


def resample_polyline(path: np.ndarray, spacing: float) -> np.ndarray:
    """``(M, 2)`` points along the polyline ``(N, 2)``, consecutive ones at most ``spacing`` apart.

    Every vertex is kept; each segment is cut into ``ceil(length / spacing)`` equal pieces.
    """
    p = _as_path(path, "path")
    if not spacing > 0:
        raise InputError(f"spacing must be positive, got {spacing}")
    seg = np.diff(p, axis=0)
    pieces = np.maximum(np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / spacing), 1).astype(np.int64)
    k = np.repeat(np.arange(len(seg)), pieces)                       # segment of each point
    t = (np.arange(pieces.sum()) - np.repeat(np.cumsum(pieces) - pieces, pieces)) / pieces[k]
    return np.concatenate([p[k] + t[:, None] * seg[k], p[-1:]])


def polyline_touches(mask: np.ndarray, path_px: np.ndarray) -> bool:
    """Whether the polyline ``path_px`` (``(N, 2)`` float ``(row, col)`` pixels) touches a
    nonzero pixel of ``mask`` (``(H, W)``) anywhere along its length.

    The polyline is sampled at most half a pixel apart (:func:`resample_polyline`, every
    vertex kept) and each sample rounded to its pixel, clipped to the image. An empty path
    touches nothing; a single point touches its own pixel.
    """
    mask = np.asarray(mask)
    path = np.asarray(path_px, np.float64)
    if len(path) == 0:
        return False
    pixels = np.rint(resample_polyline(path, 0.5)).astype(np.intp)
    rows = pixels[:, 0].clip(0, mask.shape[0] - 1)
    cols = pixels[:, 1].clip(0, mask.shape[1] - 1)
    return bool(mask[rows, cols].any())


def hausdorff_m(path_a: np.ndarray, path_b: np.ndarray, spacing: float = 0.01) -> float:
    """Symmetric Hausdorff distance between two polylines ``(N, 2)`` in metres (Table 3).

    Both are resampled to points at most ``spacing`` metres apart first, so the
    result is the distance between the curves (to within ``spacing / 2``), not
    between their vertices.
    """
    a = resample_polyline(_as_path(path_a, "path_a"), spacing)
    b = resample_polyline(_as_path(path_b, "path_b"), spacing)
    a_to_b = cKDTree(b).query(a)[0].max()
    b_to_a = cKDTree(a).query(b)[0].max()
    return float(max(a_to_b, b_to_a))


# ---------------------------------------------------------------------- temporal stability


def warp_labels(labels: np.ndarray, flow_cur_to_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Warp the previous frame's class map into the current frame.

    ``flow_cur_to_prev``: ``(H, W, 2)`` float pixels, channel 0 = dx (columns),
    channel 1 = dy (rows): current pixel ``(x, y)`` shows what the previous frame
    showed at ``(x + dx, y + dy)`` (Middlebury .flo, as in the dataset format).
    Nearest-neighbour sampling. Returns ``(warped int64 (H, W), inside bool (H, W))``
    where ``inside`` is False for pixels that map outside the previous image.
    """
    labels = np.asarray(labels)
    flow = np.asarray(flow_cur_to_prev, np.float32)
    h, w = labels.shape
    if flow.shape != (h, w, 2):
        raise InputError(f"flow must have shape {(h, w, 2)}, got {flow.shape}")
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    warped = cv2.remap(labels.astype(np.float32), xs + flow[..., 0], ys + flow[..., 1],
                       cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0)
    inside = warped >= 0
    return np.where(inside, warped, 0).astype(np.int64), inside


def temporal_consistency(pred_prev: np.ndarray, pred_cur: np.ndarray,
                         flow_cur_to_prev: np.ndarray, valid: np.ndarray | None = None,
                         class_id: int | None = None) -> float:
    """IoU of the current prediction with the previous one warped by the flow.

    Args:
        pred_prev, pred_cur: ``(H, W)`` non-negative int class maps (e.g. the binary
            road mask, 1 = road); 255 counts as ignore.
        flow_cur_to_prev: ``(H, W, 2)`` see :func:`warp_labels`.
        valid: optional ``(H, W)`` bool, pixels to score (e.g. where the flow is known).
        class_id: score this class's IoU only; default the mean IoU over the classes
            present in either map (1.0 means the prediction moved exactly with the scene).

    Pixels that map outside the previous image, are not ``valid`` or are 255 in either
    map are excluded. NaN when no pixel is left.
    """
    pred_cur = np.asarray(pred_cur)
    if np.asarray(pred_prev).shape != pred_cur.shape or pred_cur.ndim != 2:
        raise InputError(f"predictions must be the same 2-D shape, got "
                         f"{np.asarray(pred_prev).shape} and {pred_cur.shape}")
    warped, inside = warp_labels(pred_prev, flow_cur_to_prev)
    keep = inside & (warped != IGNORE) & (pred_cur != IGNORE)
    if valid is not None:
        keep &= np.asarray(valid, bool)
    if not keep.any():
        return float("nan")
    cur, prev = pred_cur[keep].astype(np.int64), warped[keep]
    cm = ConfusionMatrix(int(max(cur.max(), prev.max())) + 1).update(cur, prev)
    if class_id is None:
        return cm.miou()
    return float(cm.iou()[class_id]) if class_id < cm.num_classes else float("nan")
