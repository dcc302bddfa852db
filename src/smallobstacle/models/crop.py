"""Stage 2 at full resolution on the road: the ROI's box cut from the full frame.

Stage 1 finds the road at the network's input size (320×240 in the compact config, where a
5 cm object 3 m away is 4.4 px wide). Stage 2 only looks inside the road's ROI (Eq. 3), so
with ``model.stage2.roi_crop: [h, w]`` it runs on that ROI's bounding box cut from the
*full-resolution* frame instead of the resized one:

1. :func:`crop_box`: the ROI's bounding box in frame pixels, widened to the crop's aspect
   ratio ``w / h`` (about its centre, kept inside the frame) so nothing is stretched;
2. :func:`cut`: the box resized to ``(h, w)`` (colour bilinear, depth and masks nearest),
   and the intrinsics of the cut-out (:func:`crop_intrinsics`, for HHA);
3. stage 2 on the cut-out, its classes resized back to the box (nearest) and pasted into
   a frame-size map whose outside is *others* (:func:`paste`).

A box smaller than ``(h, w)`` is magnified; the pixel budget ``h × w`` fixes stage 2's
cost whatever the ROI. Without ``roi_crop`` (the paper config) stage 2 sees the whole
frame at the network size, as in the paper.
"""

from __future__ import annotations

import cv2
import numpy as np

from smallobstacle.frame import CameraIntrinsics

OTHERS = 2  # the stage-2 class outside the ROI


def crop_box(roi: np.ndarray, out_size: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """``(top, left, height, width)`` in pixels of ``roi`` ``(H, W)`` (nonzero = ROI): its
    bounding box widened to the aspect ratio of ``out_size = (h, w)`` about its centre and
    kept inside the image (shorter than the image where the image is); None when the ROI is
    empty."""
    rows, cols = np.nonzero(roi.any(axis=1))[0], np.nonzero(roi.any(axis=0))[0]
    if len(rows) == 0:
        return None
    H, W = roi.shape
    top, bottom, left, right = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    aspect = out_size[1] / out_size[0]
    bh, bw = bottom - top, right - left
    if bw < bh * aspect:
        bw = min(W, int(np.ceil(bh * aspect)))
    else:
        bh = min(H, int(np.ceil(bw / aspect)))
    cy, cx = (top + bottom) / 2, (left + right) / 2
    top = int(np.clip(round(cy - bh / 2), 0, H - bh))
    left = int(np.clip(round(cx - bw / 2), 0, W - bw))
    return top, left, int(bh), int(bw)


def crop_intrinsics(intrinsics: CameraIntrinsics, box: tuple[int, int, int, int],
                    out_size: tuple[int, int]) -> CameraIntrinsics:
    """The intrinsics of ``box`` cut out and resized to ``out_size = (h, w)``."""
    top, left, bh, bw = box
    k = intrinsics
    moved = CameraIntrinsics(k.fx, k.fy, k.cx - left, k.cy - top)
    return moved.scaled(out_size[1] / bw, out_size[0] / bh)


def cut(image: np.ndarray, box: tuple[int, int, int, int], out_size: tuple[int, int],
        interpolation: int = cv2.INTER_NEAREST) -> np.ndarray:
    """``image[box]`` resized to ``out_size = (h, w)`` (``cv2.INTER_LINEAR`` for colour,
    nearest for depth and masks)."""
    top, left, bh, bw = box
    part = np.ascontiguousarray(image[top:top + bh, left:left + bw])
    if part.shape[:2] == tuple(out_size):
        return part
    return cv2.resize(part, (out_size[1], out_size[0]), interpolation=interpolation)


def paste(classes: np.ndarray, box: tuple[int, int, int, int] | None,
          frame_size: tuple[int, int]) -> np.ndarray:
    """Stage-2 classes of the cut-out ``(h, w)`` uint8 back into a ``frame_size`` map:
    resized to the box (nearest), *others* outside it."""
    out = np.full(frame_size, OTHERS, np.uint8)
    if box is None:
        return out
    top, left, bh, bw = box
    out[top:top + bh, left:left + bw] = cv2.resize(classes, (bw, bh),
                                                   interpolation=cv2.INTER_NEAREST)
    return out
