"""The ``fused`` perception (beyond the paper): the network's obstacles united with the range
detector's confident ones within the sensor's reliable range.

Ramos et al. (IV 2017) fuse an FCN's "unexpected obstacle" class with a stereo geometric
detector and report up to +50 % relative detection on Lost and Found. Here the two cues
are the two-stage network (any :class:`~smallobstacle.segmenters.base.Segmenter`, the
*semantic* one) and the range-only baseline
(:class:`~smallobstacle.segmenters.range.RangeSegmenter`, the *geometric* one), and the
rule is a union of obstacles, so fusion can only take road away:

    fused road = semantic road AND NOT confident

where a pixel is a **confident** range obstacle when all of these hold:

1. the depth sensor has a reading ``z`` there with ``z <= reliable_range_m``: the range in
   which the sensor's noise is small against ``min_height_m``
   (:func:`reliable_range_m` gives the depth where ``sigmas * sigma(z) = min_height_m``
   for a noise model ``sigma(z)``; 3 m by default, the range detector's own
   ``range_ref_m``, inside which its road tolerance is its fixed 5 cm);
2. it stands at least ``min_height_m`` (5 cm) *above* the tracked ground plane (below
   the plane are holes and noise, which the range detector alone may not call obstacles
   with confidence), and that plane's confidence is at least ``min_confidence``;
3. after a 3x3 opening (isolated noisy readings go) it belongs to a connected component
   of at least ``min_area_px`` pixels (given at 640x480, scaled with the frame's area,
   as ``eval``'s ``--min-area-px``).

Every other pixel keeps the semantic segmenter's class; confident pixels that the network
called road become obstacle in ``stage2`` (road pixels lie inside the Eq. 3 ROI). The
price of the union is the geometric detector's false positives on the road (noise,
flat distractors it misreads); ``added`` keeps the last frame's added pixels so a caller
that knows the truth can count them (``smallobstacle simulate`` does).

Both segmenters see one ground plane per frame: the stream's when the frame carries one
(:func:`smallobstacle.geometry.camera.ground_plane`), else the one the range detector's
tracker fits, handed to the semantic segmenter too
(:func:`~smallobstacle.geometry.camera.with_stream_plane`), so the plane is fitted once.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from smallobstacle import labels
from smallobstacle.frame import Frame, InputError
from smallobstacle.geometry.camera import with_stream_plane
from smallobstacle.geometry.plane import heights_above
from smallobstacle.segmenters.base import Segmenter, SegResult
from smallobstacle.segmenters.range import RangeSegmenter

REFERENCE_AREA = 640 * 480  # the image area min_area_px is given at
_OPEN = np.ones((3, 3), np.uint8)


class FusedSegmenter:
    """Semantic road minus the range detector's confident obstacles (module docstring).

    Args:
        semantic: the segmenter whose road is refined (the network; any Segmenter).
        geometric: the range detector that tracks the ground plane (default
            :class:`RangeSegmenter()`).
        reliable_range_m: confident obstacles only up to this depth (metres).
        min_height_m: confident obstacles stand at least this high above the plane.
        min_area_px: smallest confident component, pixels at 640x480.
        min_confidence: the ground plane's confidence needed to add anything.
    """

    def __init__(self, semantic: Segmenter, geometric: RangeSegmenter | None = None,
                 reliable_range_m: float = 3.0, min_height_m: float = 0.05,
                 min_area_px: float = 25.0, min_confidence: float = 0.3) -> None:
        for name, value in (("reliable_range_m", reliable_range_m),
                            ("min_height_m", min_height_m)):
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"fused: {name} must be positive, got {value}")
        if not min_area_px >= 0:
            raise InputError(f"fused: min_area_px must be >= 0, got {min_area_px}")
        if not 0 <= min_confidence <= 1:
            raise InputError(f"fused: min_confidence must lie in [0, 1], got {min_confidence}")
        self.semantic = semantic
        self.geometric = RangeSegmenter() if geometric is None else geometric
        self.reliable_range_m, self.min_height_m = float(reliable_range_m), float(min_height_m)
        self.min_area_px, self.min_confidence = float(min_area_px), float(min_confidence)
        self.added: np.ndarray | None = None  # the last frame's pixels taken from the road

    # What eval and the CLI read from a segmenter: the semantic one's.
    @property
    def scene_classes(self):
        return getattr(self.semantic, "scene_classes", ())

    @property
    def config(self):
        return getattr(self.semantic, "config", None)

    @property
    def model_sha256(self):
        return getattr(self.semantic, "model_sha256", None)

    def reset(self) -> None:
        """Forget the stream in both segmenters."""
        self.semantic.reset()
        self.geometric.reset()
        self.added = None

    def confident(self, frame: Frame) -> np.ndarray:
        """``(H, W)`` bool: the range detector's confident obstacles on ``frame`` (rules
        1-3), on the plane its last ``step`` tracked."""
        plane = self.geometric.plane
        shape = (frame.height, frame.width)
        if plane is None or plane.confidence < self.min_confidence:
            return np.zeros(shape, bool)
        depth = frame.depth
        height = heights_above(depth, frame.intrinsics, plane)
        with np.errstate(invalid="ignore"):
            near = (depth > 0) & (depth <= self.reliable_range_m)
            mask = (near & (height >= self.min_height_m)).astype(np.uint8)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _OPEN)
        n, ids, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        min_area = self.min_area_px * mask.size / REFERENCE_AREA
        keep = stats[:, cv2.CC_STAT_AREA] >= min_area
        keep[0] = False
        return keep[ids]

    def step(self, frame: Frame) -> SegResult:
        """Segment one frame: both segmenters step on one ground plane (the stream's, else
        the range detector's tracker fits it once for both), the confident obstacles
        leave the road."""
        frame = with_stream_plane(frame, self.geometric.tracker)
        seg = self.semantic.step(frame)
        t0 = time.perf_counter()
        self.geometric.step(frame)
        added = self.confident(frame) & (seg.road != 0)
        stage2 = seg.stage2.copy()
        stage2[added] = labels.OBSTACLE
        road = np.where(added, 0, seg.road).astype(np.uint8)
        self.added = added
        fusion_ms = 1000.0 * (time.perf_counter() - t0)
        timings = {**seg.timings_ms, "fusion": fusion_ms,
                   "total": seg.timings_ms.get("total", 0.0) + fusion_ms}
        return SegResult(seg.scene, seg.roi, stage2, road, timings, seg.propagated,
                         seg.plane_source)
