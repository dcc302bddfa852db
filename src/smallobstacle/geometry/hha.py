"""HHA: depth as three geometric channels (Gupta, Girshick, Arbeláez & Malik, ECCV 2014).

The depth branch of the network (Sec. 3.1) has to learn the floor's geometry from raw
depth. HHA gives it directly, per pixel, from the depth image and the ground plane
(:class:`~smallobstacle.geometry.plane.GroundPlane`):

* **H**\\ orizontal disparity: ``1 / z`` (the inverse depth, 1/m), scaled by ``MIN_DEPTH_M``
  so that 1 is a reading at 0.4 m and 0 is infinitely far;
* **H**\\ eight above the ground plane, ``n . X + d`` (:func:`~smallobstacle.geometry.
  plane.heights_above`), mapped linearly from ``HEIGHT_RANGE_M`` = −0.25…1.75 m to 0…1
  (a floor reads 0.125, a 5 cm brick 0.150, a desk top 0.5);
* **A**\\ ngle between the pixel's surface normal and the plane's normal (up), 0…180° to
  0…1: 0 on the floor and on every level top, 0.5 on a vertical face, 1 on a ceiling.

Each channel is quantised to 8 bits (as Gupta's images are), so an HHA image is an
``(H, W, 3)`` uint8 picture the network reads like a second RGB image (ImageNet
normalisation, an ImageNet stem). A pixel without a depth reading is ``(0, 0, 0)`` in
all three channels. A reading whose normal is undefined (no other reading within the
``normal_window``, so the averaged points do not vary around it: :func:`surface_normals`
gives NaN there) has its disparity and height and reads 90 degrees in the angle channel
(the value of a NaN angle): the encoding the shipped model was trained on. Reading it as
no reading (0) instead costs that model outdoors, whose stereo depth is full of isolated
readings: ODR 81.0 -> 80.3 %, the 5-10 cm obstacles 55.4 -> 39.3 % on ``sim-outdoor-test``
(docs/network.md); a change for the next model trained, not for this one.

Surface normals come from the back-projected points ``X = z K⁻¹ (u, v, 1)``: averaged over
a ``normal_window`` box (holes left out of the average), differentiated along rows and
columns with Sobel filters, crossed, and oriented towards the camera. Everything is whole-
image OpenCV / numpy work; no loop over pixels.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from smallobstacle.frame import CameraIntrinsics, validate_depth
from smallobstacle.geometry.plane import GroundPlane, GroundPlaneTracker, heights_above

MIN_DEPTH_M = 0.4                     # disparity channel: 1 / z scaled so 0.4 m reads 1
HEIGHT_RANGE_M = (-0.25, 1.75)        # height channel: this span maps to 0…1
ANGLE_RANGE_DEG = 180.0               # angle channel: 0…180° maps to 0…1 (fixed)


def _points(depth: np.ndarray, intrinsics: CameraIntrinsics, window: int
            ) -> tuple[list[np.ndarray], np.ndarray]:
    """The back-projected ``[x, y, z]`` planes ``(H, W)`` float32 (box-averaged over
    ``window`` px, holes left out) and the ``(H, W)`` bool validity."""
    h, w = depth.shape
    k = intrinsics
    valid = np.isfinite(depth) & (depth > 0)
    z = np.where(valid, depth, 0).astype(np.float32)
    fx, fy, cx, cy = (np.float32(v) for v in (k.fx, k.fy, k.cx, k.cy))  # float32 throughout
    planes = [z * ((np.arange(w, dtype=np.float32) - cx) / fx)[None, :],
              z * ((np.arange(h, dtype=np.float32) - cy) / fy)[:, None], z]
    if window > 1:
        size, border = (window, window), cv2.BORDER_REPLICATE
        count = cv2.boxFilter(valid.astype(np.float32), -1, size, normalize=False,
                              borderType=border)
        inverse = 1.0 / np.maximum(count, np.float32(1e-6))
        planes = [cv2.boxFilter(p, -1, size, normalize=False, borderType=border) * inverse
                  for p in planes]
    return planes, valid


def _normal_planes(planes: list[np.ndarray]) -> tuple[np.ndarray, ...]:
    """Un-normalised normals ``d/du × d/dv`` of the point planes (Sobel derivatives),
    as three ``(H, W)`` float32 planes."""
    border = cv2.BORDER_REPLICATE
    du = [cv2.Sobel(p, cv2.CV_32F, 1, 0, ksize=3, borderType=border) for p in planes]
    dv = [cv2.Sobel(p, cv2.CV_32F, 0, 1, ksize=3, borderType=border) for p in planes]
    return (du[1] * dv[2] - du[2] * dv[1], du[2] * dv[0] - du[0] * dv[2],
            du[0] * dv[1] - du[1] * dv[0])


def surface_normals(depth: np.ndarray, intrinsics: CameraIntrinsics,
                    window: int = 5) -> np.ndarray:
    """``(H, W, 3)`` float32 unit surface normals in the camera frame (OpenCV axes),
    pointing towards the camera; NaN where the pixel has no reading.

    ``depth``: ``(H, W)`` metres, 0 / NaN = no reading; ``window``: the box (px, odd) the
    points are averaged over before differentiating (sensor noise)."""
    planes, valid = _points(validate_depth(depth), intrinsics, window)
    n = _normal_planes(planes)
    away = (n[0] * planes[0] + n[1] * planes[1] + n[2] * planes[2]) > 0
    norm = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    scale = np.where(away, -1.0, 1.0).astype(np.float32) / np.maximum(norm, np.float32(1e-12))
    normals = np.stack([c * scale for c in n], axis=2)
    normals[~valid | (norm < 1e-12)] = np.nan
    return normals


def hha(depth: np.ndarray, intrinsics: CameraIntrinsics, plane: GroundPlane,
        normal_window: int = 5) -> np.ndarray:
    """The HHA image of one depth image: ``(H, W, 3)`` uint8 (module docstring).

    ``depth``: ``(H, W)`` float32 metres, 0 / NaN = no reading; ``intrinsics``: its
    pinhole intrinsics (at this resolution); ``plane``: the ground, in the camera frame."""
    depth = validate_depth(depth)
    planes, valid = _points(depth, intrinsics, normal_window)
    n = _normal_planes(planes)
    g = plane.normal.astype(np.float32)
    along = n[0] * g[0] + n[1] * g[1] + n[2] * g[2]
    away = (n[0] * planes[0] + n[1] * planes[1] + n[2] * planes[2]) > 0
    norm = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    cosine = np.where(away, -along, along) / np.maximum(norm, np.float32(1e-12))
    angle = np.arccos(np.clip(cosine, -1, 1)) * np.float32(1 / math.pi)  # 0…180° → 0…1
    z = np.where(valid, depth, np.inf).astype(np.float32)
    low, high = HEIGHT_RANGE_M
    height = (heights_above(depth, intrinsics, plane) - np.float32(low)) / np.float32(high - low)
    hole = ~valid
    channels = []
    for channel in (np.float32(MIN_DEPTH_M) / z, np.nan_to_num(height), angle):
        channel *= np.float32(255)  # to 8 bits, plane by plane (no interleaved float image)
        channel += np.float32(0.5)
        q = np.clip(channel, 0, 255, out=channel).astype(np.uint8)
        q[hole] = 0
        channels.append(q)
    return cv2.merge(channels)


def decode_height_m(channel: np.ndarray) -> np.ndarray:
    """The height channel (uint8) back in metres above the plane (for checks and pictures)."""
    low, high = HEIGHT_RANGE_M
    return np.asarray(channel, np.float32) / 255 * (high - low) + low


def decode_angle_deg(channel: np.ndarray) -> np.ndarray:
    """The angle channel (uint8) back in degrees from the plane's normal."""
    return np.asarray(channel, np.float32) / 255 * ANGLE_RANGE_DEG


def decode_depth_m(channel: np.ndarray) -> np.ndarray:
    """The disparity channel (uint8) back in metres (inf where 0: far or no reading)."""
    with np.errstate(divide="ignore"):
        return MIN_DEPTH_M / (np.asarray(channel, np.float32) / 255)



PLANE_SOURCES = ("tracked", "mounting", "default")
DEFAULT_MOUNTING = (1.2, 15.0)  # camera height (m), pitch (deg): the paper's mounting
MIN_CONFIDENCE = 0.3            # as CameraGeometry: a tracked plane trusted from here


def hha_ground(depth: np.ndarray, intrinsics: CameraIntrinsics, tracker: GroundPlaneTracker,
               mounting: tuple[float | None, float | None] = (None, None),
               default_mounting: tuple[float, float] = DEFAULT_MOUNTING
               ) -> tuple[GroundPlane, str]:
    """The ground plane HHA is computed against, and where it came from (one of
    :data:`PLANE_SOURCES`), the same rule at run time and in training:

    1. ``"tracked"``: the ``tracker``'s estimate after this depth image, when its
       confidence is at least :data:`MIN_CONFIDENCE`;
    2. ``"mounting"``: else the frame's known mounting ``(camera_height_m,
       camera_pitch_deg)`` (from the source, the user's flags or the stream's estimate);
    3. ``"default"``: else ``default_mounting`` (the config's ``model.hha_mounting``).

    Never raises on a frame without readings: the tracker then has no plane and the
    mounting stands in."""
    return choose_ground(tracker.update(depth, intrinsics), mounting, default_mounting)


def choose_ground(tracked: GroundPlane | None,
                  mounting: tuple[float | None, float | None] = (None, None),
                  default_mounting: tuple[float, float] = DEFAULT_MOUNTING
                  ) -> tuple[GroundPlane, str]:
    """:func:`hha_ground`'s rule on a plane tracked already (``tracked``: the tracker's
    estimate after this frame, or None), e.g. the stream's shared one
    (:func:`smallobstacle.geometry.camera.ground_plane`)."""
    if tracked is not None and tracked.confidence >= MIN_CONFIDENCE:
        return tracked, "tracked"
    height, pitch = mounting
    if height is not None and pitch is not None and height > 0:
        return GroundPlane.from_mounting(height, pitch, confidence=0.0), "mounting"
    return GroundPlane.from_mounting(*default_mounting, confidence=0.0), "default"
