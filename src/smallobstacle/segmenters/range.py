"""The range-only baseline: road and obstacles from the depth image alone, no learning.

It stands for the range-based (stereo / depth) obstacle detectors the paper compares with
(Table 3's "stereo method"): a ground plane is found by RANSAC on the depth and tracked
over the frames of a stream (:class:`smallobstacle.geometry.plane.GroundPlaneTracker`), and
each pixel's reading is classified by its height above that plane
(:func:`smallobstacle.geometry.plane.heights_above`):

* **road**: a reading within ``tolerance`` of the plane (an inlier); the tolerance is
  ``height_threshold_m`` up to ``range_ref_m`` of depth and grows with the square of the
  depth beyond, as a triangulating sensor's depth error does, so the far floor's noise is
  not taken for obstacles (an obstacle far away must stand higher to be seen: the limit
  of range sensing that the paper's segmentation addresses);
* **not road**: a reading more than the tolerance above the plane (an obstacle, or a wall
  or furniture) or below it (a hole or a step down);
* **no reading** (0 / NaN): the baseline cannot see it. A pixel without a reading becomes
  road only where most of the readings in its ``fill_window`` neighbourhood are road
  (the sensor's speckle dropouts on the floor); large unread areas (the far floor, black
  or shiny surfaces) stay not road, the conservative choice.

``SegResult``: ``road`` as above; ``roi`` = :func:`smallobstacle.roi.road_roi` of the road
(Eq. 3); ``stage2`` = road 0, obstacle 1 (not road inside the ROI), others 2; ``scene`` all
255 (no scene classes, so ``eval`` reports no mIoU1). A frame with no plane (too few
readings) falls back to the plane of the frame's known mounting (``camera_height_m``,
``camera_pitch_deg``), else everything is not road. The plane is the stream's when the
frame carries one (:func:`smallobstacle.geometry.camera.ground_plane`, fitted once per
frame for every user), else the segmenter's own tracker's.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from smallobstacle import labels
from smallobstacle.frame import Frame, InputError
from smallobstacle.geometry.camera import ground_plane
from smallobstacle.geometry.plane import GroundPlane, GroundPlaneTracker, heights_above
from smallobstacle.roi import road_roi
from smallobstacle.segmenters.base import SegResult


class RangeSegmenter:
    """Road = ground-plane inliers of the depth image (see the module docstring).

    Args:
        height_threshold_m: the inlier tolerance near the camera (metres).
        range_ref_m: beyond this depth the tolerance grows as ``(z / range_ref_m) ** 2``;
            None keeps it fixed.
        fill_window: the square neighbourhood (pixels at 640 wide, scaled with the frame's
            width, odd and at least 3) from which pixels without a reading are filled; 0
            leaves them all not road.
        tracker: the ground-plane tracker of frames that carry no stream plane (default
            :class:`GroundPlaneTracker()`).
    """

    scene_classes = ()  # predicts no scene classes

    def __init__(self, height_threshold_m: float = 0.05, range_ref_m: float | None = 3.0,
                 fill_window: int = 9, tracker: GroundPlaneTracker | None = None) -> None:
        if not height_threshold_m > 0:
            raise InputError(f"height_threshold_m must be positive, got {height_threshold_m}")
        if range_ref_m is not None and not range_ref_m > 0:
            raise InputError(f"range_ref_m must be positive or None, got {range_ref_m}")
        if fill_window < 0:
            raise InputError(f"fill_window must be >= 0, got {fill_window}")
        self.height_threshold_m, self.range_ref_m = height_threshold_m, range_ref_m
        self.fill_window = fill_window
        self.tracker = GroundPlaneTracker() if tracker is None else tracker
        self.plane: GroundPlane | None = None  # the last frame's plane

    def reset(self) -> None:
        """Forget the tracked plane (a new stream)."""
        self.tracker.reset()
        self.plane = None

    def road(self, frame: Frame, plane: GroundPlane) -> np.ndarray:
        """``(H, W)`` uint8 binary road image of ``frame`` on ``plane`` (1 = road)."""
        height = heights_above(frame.depth, frame.intrinsics, plane)
        seen = np.isfinite(height)
        tolerance = np.float32(self.height_threshold_m)
        if self.range_ref_m is not None:
            z = np.where(seen, frame.depth, 0.0)
            tolerance = tolerance * np.maximum(1.0, z / self.range_ref_m) ** 2
        road = seen & (np.abs(np.where(seen, height, np.inf)) < tolerance)
        if self.fill_window:  # no reading: road where most readings around are road
            window = max(3, int(self.fill_window * frame.width / 640) | 1)  # odd, >= 3
            size = (window, window)
            near_road = cv2.boxFilter(road.astype(np.float32), -1, size, normalize=False)
            near_seen = cv2.boxFilter(seen.astype(np.float32), -1, size, normalize=False)
            road |= ~seen & (2 * near_road > near_seen) & (near_seen > 0)
        return road.astype(np.uint8)

    def step(self, frame: Frame) -> SegResult:
        """Segment one frame (maps at its size)."""
        if not isinstance(frame, Frame):
            raise InputError(f"RangeSegmenter.step: expected a Frame, got {type(frame).__name__}")
        t0 = time.perf_counter()
        plane = ground_plane(frame, self.tracker)
        if plane is None and frame.camera_height_m is not None \
                and frame.camera_pitch_deg is not None:
            plane = GroundPlane.from_mounting(frame.camera_height_m, frame.camera_pitch_deg,
                                              confidence=0.0)
        self.plane = plane
        shape = (frame.height, frame.width)
        road = np.zeros(shape, np.uint8) if plane is None else self.road(frame, plane)
        roi = road_roi(road)
        stage2 = np.full(shape, labels.OTHERS, np.uint8)
        stage2[roi != 0] = labels.OBSTACLE
        stage2[road != 0] = labels.ROAD
        return SegResult(np.full(shape, labels.IGNORE, np.uint8), roi, stage2, road,
                         {"total": 1000.0 * (time.perf_counter() - t0)})
