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
* Active stereo, Intel RealSense D400 (the shift world's sensor; ``DepthSensor.d400``):
  depth RMS error = z^2 s / (f b), with z the distance, f the focal length in pixels,
  b the baseline and s the subpixel accuracy, about 0.08 px on a textured scene
  (Intel's depth-tuning and subpixel-linearity white papers, quoted in
  ../shared/docs/reference-facts.md, "RGB-D sensors a user may hold"): D415 b = 55 mm,
  minimum range about 0.16 m; D435 b = 50 mm, about 0.11 m. Modelled as Gaussian
  disparity noise of s pixels on d = f b / z, so sigma(z) is exactly that rule; depth
  in 1 mm steps (the camera's default depth unit). Its typical holes: the minimum range;
  depth edges (occluded borders: a jump of more than 1 px in the true disparity within
  3 x 3 pixels); the left-imager's invalid band, the
  ``f b / z`` leftmost columns the right imager does not see at depth z (the D400
  datasheet's "invalid depth band"); dark surfaces that return little of the projector's
  infrared; specular highlights (a saturated pixel: ``specular_level``); and outdoors,
  where the projector's dots fade and it falls back to passive stereo, texture-poor
  surfaces (``texture_level``). The maximum range (10 m) and the dropout shares are
  assumptions of this model, not manufacturer numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from smallobstacle.frame import InputError

KINDS = ("structured_light", "stereo", "active_stereo", "ideal")
D400_SUBPIXEL_PX = 0.08  # s: subpixel accuracy on a textured scene (reference-facts.md)
D400 = {"D415": (0.055, 0.16), "D435": (0.050, 0.11)}  # baseline m, minimum range m


@dataclass(frozen=True)
class DepthSensor:
    """A depth camera. ``kind`` is ``"structured_light"``, ``"stereo"``,
    ``"active_stereo"`` (the D400) or ``"ideal"``.

    Structured light: ``sigma(z) = sigma0 + k (z - z0)^2`` metres, quantised to
    ``quantum_m``. Stereo: Gaussian disparity noise ``sigma_d_px`` on
    ``d = focal_px * baseline_m / z``, quantised to ``disparity_step_px``. Active
    stereo: the same disparity noise, depth quantised to ``quantum_m``; no reading where
    the true disparity ``focal_px * baseline_m / z`` varies by more than
    ``edge_disparity_px`` in the ``edge_window`` window (an occluded border; a floor seen
    at a grazing angle changes its disparity smoothly and keeps its readings); with
    ``left_band`` the ``focal_px * baseline_m / z`` leftmost columns have no reading;
    ``specular_dropout``: probability of losing a pixel brighter than ``specular_level``
    (0-255 grey); ``texture_dropout``: of one whose 7 x 7 grey standard deviation is
    under ``texture_level`` (no projector pattern: passive stereo finds no match).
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
    edge_disparity_px: float = 0.0
    left_band: bool = False
    specular_level: float = 250.0
    specular_dropout: float = 0.0
    texture_level: float = 2.0
    texture_dropout: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise InputError(f"sensor: unknown kind {self.kind!r} "
                             f"(expected {', '.join(KINDS)})")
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

    @classmethod
    def d400(cls, focal_px: float, model: str = "D415", outdoor: bool = False,
             **kw) -> DepthSensor:
        """An Intel RealSense D415 or D435 (active stereo) at ``focal_px`` (the depth
        image's focal length in pixels): subpixel accuracy 0.08 px, baseline and minimum
        range of ``model`` (module docstring); ``outdoor``: the projector washed out, so
        texture-poor surfaces lose their readings."""
        if model not in D400:
            raise InputError(f"sensor: unknown D400 model {model!r} (expected "
                             f"{', '.join(D400)})")
        baseline, min_range = D400[model]
        return cls(**{"kind": "active_stereo", "focal_px": focal_px, "baseline_m": baseline,
                      "sigma_d_px": D400_SUBPIXEL_PX, "quantum_m": 0.001,
                      "min_range_m": min_range, "max_range_m": 10.0, "edge_rel": 0.0,
                      "edge_disparity_px": 1.0, "edge_window": 3, "left_band": True,
                      "dark_level": 25.0, "dark_dropout": 0.5,
                      "specular_level": 250.0, "specular_dropout": 0.5,
                      "texture_level": 2.0, "texture_dropout": 0.5 if outdoor else 0.0,
                      **kw})

    @classmethod
    def for_world(cls, scenario: str, world_split: str, focal_px: float) -> DepthSensor:
        """The sensor of a world: the paper's (:meth:`for_scenario`) in train and test, a
        D415 (:meth:`d400`) in the shift world. Its :meth:`sigma` is the noise rule to
        give :func:`smallobstacle.geometry.sensing.reliable_range_m` for that world."""
        if world_split == "shift":
            return cls.d400(focal_px, outdoor=scenario == "outdoor")
        return cls.for_scenario(scenario, focal_px)

    def sigma(self, z: np.ndarray) -> np.ndarray:
        """Axial noise standard deviation (metres) at depth ``z`` (metres)."""
        z = np.asarray(z, np.float64)
        if self.kind == "structured_light":
            return self.sigma0 + self.k * (z - self.z0) ** 2
        if self.kind in ("stereo", "active_stereo"):  # D400: RMS = z^2 s / (f b)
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
        elif self.kind in ("stereo", "active_stereo"):
            fb = self.focal_px * self.baseline_m
            with np.errstate(divide="ignore"):
                disp = np.where(valid, fb / np.maximum(z, 1e-6), 0.0)
            disp = disp + rng.standard_normal(z.shape, np.float32) * self.sigma_d_px
            if self.kind == "stereo":
                disp = np.rint(disp / self.disparity_step_px) * self.disparity_step_px
            valid &= disp > 0
            with np.errstate(divide="ignore"):
                noisy = np.where(valid, fb / np.maximum(disp, 1e-6), 0.0)
            if self.kind == "active_stereo":
                noisy = np.rint(noisy / self.quantum_m) * self.quantum_m
        else:
            noisy = z.copy()
        valid &= (z >= self.min_range_m) & (z <= self.max_range_m)
        if self.edge_rel > 0:
            kernel = np.ones((self.edge_window, self.edge_window), np.uint8)
            far = np.where(valid | (z > 0), z, 0).astype(np.float32)
            grad = cv2.morphologyEx(far, cv2.MORPH_GRADIENT, kernel)
            valid &= grad <= self.edge_rel * z
        if self.edge_disparity_px > 0:  # occluded borders: a jump in the true disparity
            kernel = np.ones((self.edge_window, self.edge_window), np.uint8)
            with np.errstate(divide="ignore"):
                disp_true = np.where(z > 0, self.focal_px * self.baseline_m
                                     / np.maximum(z, 1e-6), 0.0).astype(np.float32)
            grad = cv2.morphologyEx(disp_true, cv2.MORPH_GRADIENT, kernel)
            valid &= grad <= self.edge_disparity_px
        if self.left_band:  # the left imager's columns the right one does not see
            with np.errstate(divide="ignore"):
                band = self.focal_px * self.baseline_m / np.maximum(z, 1e-6)
            valid &= np.arange(z.shape[1])[None, :] >= band
        if rgb is not None and self.dark_dropout > 0:
            grey = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
            valid &= ~((grey < self.dark_level) & (rng.random(z.shape) < self.dark_dropout))
        if rgb is not None and (self.specular_dropout > 0 or self.texture_dropout > 0):
            grey = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
            if self.specular_dropout > 0:
                valid &= ~((grey > self.specular_level)
                           & (rng.random(z.shape) < self.specular_dropout))
            if self.texture_dropout > 0:
                g = grey.astype(np.float32)
                var = cv2.blur(g * g, (7, 7)) - cv2.blur(g, (7, 7)) ** 2
                valid &= ~((var < self.texture_level ** 2)
                           & (rng.random(z.shape) < self.texture_dropout))
        if self.random_dropout > 0:
            valid &= rng.random(z.shape) >= self.random_dropout
        return np.where(valid, noisy, 0.0).astype(np.float32)
