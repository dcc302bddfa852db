"""Pixels <-> robot-frame metres on a flat ground plane (pinhole camera, known mounting).

Frames (docs/architecture.md):

* camera frame as OpenCV: ``x`` right, ``y`` down, ``z`` forward (the optical axis);
* robot frame as ROS REP 103: ``x`` forward, ``y`` left, ``z`` up, origin on the
  ground directly under the camera, which sits at height ``h = camera_height_m``.

The camera is pitched down by ``phi = camera_pitch_deg`` (positive = looking down,
no roll, no yaw), so its axes in the robot frame are::

    x_cam = (0, -1, 0)                    image right   = robot right
    y_cam = (-sin phi, 0, -cos phi)       image down
    z_cam = ( cos phi, 0, -sin phi)       optical axis

A pixel ``(row, col)`` has the normalised coordinates ``u = (col - cx) / fx``,
``v = (row - cy) / fy``; its ray meets the ground where::

    x = h * (cos phi - v sin phi) / (v cos phi + sin phi)
    y = -h * u / (v cos phi + sin phi)

which exists only below the horizon, ``v cos phi + sin phi > 0``, i.e.
``row > cy - fy tan phi``. For pitch 0 this is ``x = h fy / (row - cy)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from smallobstacle.frame import CameraIntrinsics, InputError


@dataclass(frozen=True)
class GroundModel:
    """A pinhole camera at height ``camera_height_m`` (metres) pitched down by
    ``camera_pitch_deg`` (degrees, in ``(-90, 90)`` like ``Frame`` and the simulator's
    ``CameraModel``: a camera looking straight down has no horizon and no "ahead" for
    the planner, whose robot stands at the bottom row) over a flat ground."""

    intrinsics: CameraIntrinsics
    camera_height_m: float
    camera_pitch_deg: float

    def __post_init__(self) -> None:
        if not isinstance(self.intrinsics, CameraIntrinsics):
            raise InputError("ground model: intrinsics must be a CameraIntrinsics")
        if not (math.isfinite(self.camera_height_m) and self.camera_height_m > 0):
            raise InputError(f"camera_height_m must be positive, got {self.camera_height_m}")
        if not (math.isfinite(self.camera_pitch_deg) and -90 < self.camera_pitch_deg < 90):
            raise InputError(f"camera_pitch_deg must lie in (-90, 90), got "
                             f"{self.camera_pitch_deg}")

    @classmethod
    def from_meta(cls, meta: dict) -> GroundModel:
        """Read ``intrinsics``, ``camera_height_m``, ``camera_pitch_deg`` from a dataset
        ``meta.json`` mapping (docs/dataset-format.md); :class:`InputError` if missing."""
        if not isinstance(meta, dict):
            raise InputError("meta: expected a JSON object")
        missing = [k for k in ("intrinsics", "camera_height_m", "camera_pitch_deg")
                   if meta.get(k) is None]
        if missing:
            raise InputError(f"meta: missing {', '.join(missing)} (needed for metric paths)")
        if not isinstance(meta["intrinsics"], dict):
            raise InputError("meta: intrinsics must be an object with fx, fy, cx, cy")
        try:
            height, pitch = float(meta["camera_height_m"]), float(meta["camera_pitch_deg"])
        except (TypeError, ValueError):
            raise InputError("meta: camera_height_m and camera_pitch_deg must be numbers") from None
        return cls(CameraIntrinsics.from_dict(meta["intrinsics"]), height, pitch)

    @property
    def horizon_row(self) -> float:
        """The image row of the horizon; the ground is seen only on rows below (greater)."""
        k = self.intrinsics
        return k.cy - k.fy * math.tan(math.radians(self.camera_pitch_deg))

    def _denominator(self, rows: np.ndarray) -> np.ndarray:
        """``v cos phi + sin phi``: positive exactly on rows that see the ground."""
        phi = math.radians(self.camera_pitch_deg)
        v = (np.asarray(rows, np.float64) - self.intrinsics.cy) / self.intrinsics.fy
        return v * math.cos(phi) + math.sin(phi)

    def pixel_to_ground(self, rows, cols) -> tuple[np.ndarray, np.ndarray]:
        """Pixels ``(rows, cols)`` (arrays, broadcast together) -> ground ``(x, y)`` float64
        metres, robot frame (x forward, y left); NaN on and above the horizon."""
        k, h = self.intrinsics, self.camera_height_m
        phi = math.radians(self.camera_pitch_deg)
        rows, cols = np.broadcast_arrays(np.asarray(rows, np.float64),
                                         np.asarray(cols, np.float64))
        u = (cols - k.cx) / k.fx
        v = (rows - k.cy) / k.fy
        den = self._denominator(rows)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(den > 1e-12, h / den, np.nan)
        return t * (math.cos(phi) - v * math.sin(phi)), -t * u

    def pixel_to_robot(self, rows, cols, depth) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels ``(rows, cols)`` with their ``depth`` (metres along the optical axis;
        arrays broadcast together) -> the points ``(x, y, z)`` float64 metres, robot frame:
        ``d (u x_cam + v y_cam + z_cam)`` from the camera at height ``h``, i.e.
        ``x = d (cos phi - v sin phi)``, ``y = -d u``, ``z = h - d (v cos phi + sin phi)``
        (on the ground, ``z = 0``, this is :meth:`pixel_to_ground`)."""
        k, h = self.intrinsics, self.camera_height_m
        phi = math.radians(self.camera_pitch_deg)
        rows, cols, d = np.broadcast_arrays(np.asarray(rows, np.float64),
                                            np.asarray(cols, np.float64),
                                            np.asarray(depth, np.float64))
        u = (cols - k.cx) / k.fx
        v = (rows - k.cy) / k.fy
        return (d * (math.cos(phi) - v * math.sin(phi)), -d * u,
                h - d * (v * math.cos(phi) + math.sin(phi)))

    def ground_to_pixel(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Ground points ``(x, y)`` metres, robot frame -> ``(rows, cols)`` float64 pixels;
        NaN for points the camera cannot see (at or behind its image plane)."""
        k, h = self.intrinsics, self.camera_height_m
        phi = math.radians(self.camera_pitch_deg)
        x, y = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        # The point relative to the camera, (x, y, -h), in camera axes (rows of R^T).
        xc = -y
        yc = -x * math.sin(phi) + h * math.cos(phi)
        zc = x * math.cos(phi) + h * math.sin(phi)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(zc > 1e-12, 1.0 / zc, np.nan)
        return k.fy * yc * inv + k.cy, k.fx * xc * inv + k.cx

    def metres_per_row(self, rows) -> np.ndarray:
        """Forward ground metres per image row on each of ``rows`` (float64, the local
        derivative ``|dx/drow| = h / (fy (v cos phi + sin phi)^2)``; NaN on and above the
        horizon)."""
        den = self._denominator(rows)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(den > 1e-12, self.camera_height_m / (self.intrinsics.fy * den**2),
                            np.nan)

    def metres_per_pixel(self, rows) -> np.ndarray:
        """Lateral ground metres per image column on each of ``rows`` (float64; NaN on and
        above the horizon). Exact for every column: ``y`` is linear in ``col`` along a row,
        ``dy/dcol = -h / (fx (v cos phi + sin phi))``."""
        den = self._denominator(rows)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(den > 1e-12, self.camera_height_m / (self.intrinsics.fx * den),
                            np.nan)
