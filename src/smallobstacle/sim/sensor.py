"""Depth sensor model: turns the renderer's exact depth into what an RGB-D camera reports.

The paper's sensors (Sec. 4): an Orbbec Astra indoors (structured light, about 0.6-8 m)
and a ZED outdoors (stereo, 120 mm baseline, about 0.5-20 m). Sources of the numbers
(see docs/reference-facts.md):

* Structured light axial noise: sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2 m (Nguyen, Izadi &
  Lovell, "Modeling Kinect sensor noise for improved 3D reconstruction and tracking",
  3DIMPVT 2012); it grows with z^2, about 4 cm at 5 m (Khoshelham & Oude Elberink,
  Sensors 2012). Output quantised to 1 mm (the sensor's millimetre depth stream).
* Stereo: depth from disparity d = f b / z, so a disparity error sigma_d (pixels) gives
  sigma(z) = z^2 sigma_d / (f b) (first-order error propagation). sigma_d = 0.1 px and a
  disparity step of 1/16 px (sub-pixel matchers commonly report disparity in 1/16 px
  steps) are assumptions of this model, not manufacturer numbers.
* Missing readings: beyond the working range, at depth discontinuities (structured
  light shadows the projector, stereo cannot match occluded borders), optionally on
  dark surfaces (little reflected IR / no texture) and as rare random dropouts.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from smallobstacle.frame import InputError


@dataclass(frozen=True)
class DepthSensor:
    """A depth camera. ``kind`` is ``"structured_light"`` or ``"stereo"``.

    Structured light: ``sigma(z) = sigma0 + k (z - z0)^2`` metres, quantised to
    ``quantum_m``. Stereo: Gaussian disparity noise ``sigma_d_px`` on
    ``d = focal_px * baseline_m / z``, quantised to ``disparity_step_px``.
    Readings outside ``[min_range_m, max_range_m]`` are dropped, and where the local
    depth range in a ``edge_window`` x ``edge_window`` window (morphological gradient)
    exceeds ``edge_rel`` x depth. ``dark_dropout``: probability of losing a reading on a
    pixel darker than ``dark_level`` (0-255 grey); ``random_dropout``: on any pixel.
    """

    kind: str = "structured_light"
    sigma0: float = 0.0012
    k: float = 0.0019
    z0: float = 0.4
    quantum_m: float = 0.001
    focal_px: float = 525.0
    baseline_m: float = 0.12
    sigma_d_px: float = 0.1
    disparity_step_px: float = 1.0 / 16.0
    min_range_m: float = 0.6
    max_range_m: float = 8.0
    edge_rel: float = 0.04
    edge_window: int = 3
    dark_level: float = 25.0
    dark_dropout: float = 0.5
    random_dropout: float = 0.002

    def __post_init__(self) -> None:
        if self.kind not in ("structured_light", "stereo", "ideal"):
            raise InputError(f"sensor: unknown kind {self.kind!r} "
                             "(expected structured_light, stereo or ideal)")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise InputError(f"sensor: need 0 <= min_range_m < max_range_m, got "
                             f"{self.min_range_m}, {self.max_range_m}")

    @classmethod
    def structured_light(cls, **kw) -> DepthSensor:
        """Orbbec Astra-like indoor sensor (0.6-8 m, Nguyen et al. noise, 1 mm steps)."""
        return cls(**{"kind": "structured_light", **kw})

    @classmethod
    def stereo(cls, focal_px: float, **kw) -> DepthSensor:
        """ZED-like outdoor stereo pair (120 mm baseline, 0.5-20 m) at ``focal_px``."""
        return cls(**{"kind": "stereo", "focal_px": focal_px, "min_range_m": 0.5,
                      "max_range_m": 20.0, "dark_dropout": 0.0, "edge_window": 5, **kw})

    @classmethod
    def for_scenario(cls, scenario: str, focal_px: float) -> DepthSensor:
        """The paper's sensor for ``scenario``: structured light indoors, stereo outdoors."""
        return (cls.structured_light(focal_px=focal_px) if scenario == "indoor"
                else cls.stereo(focal_px))

    def sigma(self, z: np.ndarray) -> np.ndarray:
        """Axial noise standard deviation (metres) at depth ``z`` (metres)."""
        z = np.asarray(z, np.float64)
        if self.kind == "structured_light":
            return self.sigma0 + self.k * (z - self.z0) ** 2
        if self.kind == "stereo":
            return z ** 2 * self.sigma_d_px / (self.focal_px * self.baseline_m)
        return np.zeros_like(z)

    def apply(self, depth_true: np.ndarray, rgb: np.ndarray | None,
              rng: np.random.Generator) -> np.ndarray:
        """Exact ``(H, W)`` float32 metres (0 = nothing) -> sensor depth, float32 metres,
        0 = no reading. ``rgb`` ``(H, W, 3)`` uint8 drives the dark-surface dropouts."""
        z = np.asarray(depth_true, np.float32)
        valid = z > 0
        if self.kind == "structured_light":
            noisy = z + rng.standard_normal(z.shape, np.float32) * self.sigma(z).astype(
                np.float32)
            noisy = np.rint(noisy / self.quantum_m) * self.quantum_m
        elif self.kind == "stereo":
            fb = self.focal_px * self.baseline_m
            with np.errstate(divide="ignore"):
                disp = np.where(valid, fb / np.maximum(z, 1e-6), 0.0)
            disp = disp + rng.standard_normal(z.shape, np.float32) * self.sigma_d_px
            disp = np.rint(disp / self.disparity_step_px) * self.disparity_step_px
            valid &= disp > 0
            with np.errstate(divide="ignore"):
                noisy = np.where(valid, fb / np.maximum(disp, 1e-6), 0.0)
        else:
            noisy = z.copy()
        valid &= (z >= self.min_range_m) & (z <= self.max_range_m)
        if self.edge_rel > 0:
            kernel = np.ones((self.edge_window, self.edge_window), np.uint8)
            far = np.where(valid | (z > 0), z, 0).astype(np.float32)
            grad = cv2.morphologyEx(far, cv2.MORPH_GRADIENT, kernel)
            valid &= grad <= self.edge_rel * z
        if rgb is not None and self.dark_dropout > 0:
            grey = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
            valid &= ~((grey < self.dark_level) & (rng.random(z.shape) < self.dark_dropout))
        if self.random_dropout > 0:
            valid &= rng.random(z.shape) >= self.random_dropout
        return np.where(valid, noisy, 0.0).astype(np.float32)
