"""The road ROI of Eq. 3: where stage 2 looks, and where non-road counts as obstacle.

"After semantic segmentation of stage one, we can extract outer contour of road area by
pixel labels. Then the contour i.e. ROI is mapped to the original RGB-D image" (Sec. 3.1).
One rule serves the network's ROI (:mod:`smallobstacle.models.two_stage`), the ground truth
of every source (:func:`stage2_label`: the simulator and the SUN RGB-D and Cityscapes
readers) and the overlays (:mod:`smallobstacle.viz`):

* the outer contours of *all* road components are filled (``cv2.RETR_EXTERNAL``), so a
  road cut in two by an obstacle keeps its far part and the obstacle is enclosed;
* the row just below the image counts as road: the robot stands on the road, so an
  obstacle cut by the bottom border is still enclosed (inside the ROI).
"""

from __future__ import annotations

import cv2
import numpy as np

from smallobstacle import labels


def road_roi(road: np.ndarray) -> np.ndarray:
    """Eq. 3's ``Mask``: ``(H, W)`` binary road image (nonzero = road) → ``(H, W)`` uint8,
    1 inside the filled outer contours of the road (see the module's rules), else 0."""
    h, w = road.shape
    padded = np.ones((h + 1, w), np.uint8)
    padded[:h] = road != 0
    contours, _ = cv2.findContours(padded, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    roi = np.zeros_like(padded)
    cv2.drawContours(roi, contours, -1, 1, thickness=cv2.FILLED)
    return roi[:h]


def predicted_obstacles(road: np.ndarray) -> np.ndarray:
    """``(H, W)`` bool: the non-road pixels inside the Eq. 3 ROI of the binary ``road``
    image (nonzero = road), the obstacles a segmenter's road image implies."""
    return (road == 0) & (road_roi(road) != 0)


def stage2_label(road: np.ndarray, surface: np.ndarray | None = None) -> np.ndarray:
    """Stage-2 ground truth (Eq. 4's classes) from the true road mask ``(H, W)`` (nonzero =
    road) → ``(H, W)`` uint8: road; obstacle = non-road inside :func:`road_roi` ("objects
    within road contours are all mapped to obstacle class", Sec. 3.1); others elsewhere.
    ``surface`` (bool, False where nothing is known: the sim's empty rays, a dataset's
    unlabelled pixels) makes enclosed unknown pixels 255 (ignore) instead of obstacle."""
    roi = road_roi(road).astype(bool)
    road = road.astype(bool)
    out = np.full(road.shape, labels.OTHERS, np.uint8)
    out[roi & ~road] = labels.OBSTACLE
    if surface is not None:
        out[roi & ~road & ~surface] = labels.IGNORE
    out[road] = labels.ROAD
    return out
