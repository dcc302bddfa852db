"""One RGB-D frame and the camera that took it, validated at the edge.

Conventions (docs/architecture.md):

* ``rgb``: ``(H, W, 3)`` ``uint8`` RGB (not BGR), row index grows downwards.
* ``depth``: ``(H, W)`` ``float32`` metres; ``0`` or ``NaN`` means "no reading".
  Negative or infinite values are errors.
* ``pose``: optional ``(4, 4)`` camera-in-world transform, camera frame as OpenCV
  (x right, y down, z forward).
* ``camera_height_m`` / ``camera_pitch_deg``: optional mounting, pitch positive when
  the camera looks down. Needed for metric (ground-plane) paths.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class InputError(ValueError):
    """Bad input from a user or a file: the message is one line and says what is wrong."""


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels (OpenCV convention, principal point ``(cx, cy)``)."""

    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise InputError(f"intrinsics: {name} = {value} is not finite")
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(f"intrinsics: focal lengths must be positive, got fx={self.fx}, "
                             f"fy={self.fy}")

    @classmethod
    def from_dict(cls, d: dict) -> CameraIntrinsics:
        try:
            return cls(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]))
        except KeyError as e:
            raise InputError(f"intrinsics: missing key {e.args[0]!r}") from None
        except (TypeError, ValueError) as e:
            raise InputError(f"intrinsics: {e}") from None

    @classmethod
    def default(cls, width: int = 640, height: int = 480) -> CameraIntrinsics:
        """The TUM/Kinect default (fx = fy = 525 at 640x480), scaled to ``width``."""
        s = width / 640.0
        return cls(525.0 * s, 525.0 * s, (width - 1) / 2.0, (height - 1) / 2.0)

    def scaled(self, sx: float, sy: float) -> CameraIntrinsics:
        """Intrinsics of the same camera after resizing the image by ``(sx, sy)``."""
        return CameraIntrinsics(self.fx * sx, self.fy * sy,
                                (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5)

    def matrix(self) -> np.ndarray:
        """``(3, 3)`` float64 camera matrix K."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], np.float64)

    def to_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}


def validate_rgb(rgb: np.ndarray, what: str = "rgb") -> np.ndarray:
    """Return ``rgb`` if it is an ``(H, W, 3)`` ``uint8`` array, else raise :class:`InputError`."""
    if not isinstance(rgb, np.ndarray):
        raise InputError(f"{what}: expected a numpy array, got {type(rgb).__name__}")
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InputError(f"{what}: expected shape (H, W, 3), got {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise InputError(f"{what}: expected dtype uint8, got {rgb.dtype}")
    if rgb.shape[0] == 0 or rgb.shape[1] == 0:
        raise InputError(f"{what}: empty image {rgb.shape}")
    return rgb


def validate_depth(depth: np.ndarray, what: str = "depth") -> np.ndarray:
    """Return ``depth`` as ``(H, W)`` ``float32`` metres; NaN and 0 mean no reading.

    Raises :class:`InputError` on a wrong shape or dtype, negative or infinite values.
    """
    if not isinstance(depth, np.ndarray):
        raise InputError(f"{what}: expected a numpy array, got {type(depth).__name__}")
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[..., 0]
    if depth.ndim != 2:
        raise InputError(f"{what}: expected shape (H, W), got {depth.shape}")
    if depth.shape[0] == 0 or depth.shape[1] == 0:
        raise InputError(f"{what}: empty image {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise InputError(f"{what}: expected float metres, got dtype {depth.dtype} "
                         "(convert millimetre PNGs with depth_from_mm)")
    depth = depth.astype(np.float32, copy=False)
    if np.isinf(depth).any():
        raise InputError(f"{what}: contains infinite values (use 0 or NaN for no reading)")
    if (depth < 0).any():  # NaN compares False
        raise InputError(f"{what}: contains negative values (min {np.nanmin(depth):.3f} m)")
    return depth


def depth_from_mm(raw: np.ndarray) -> np.ndarray:
    """16-bit millimetre depth (0 = no reading) → float32 metres (0 = no reading)."""
    return raw.astype(np.float32) * np.float32(1e-3)


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """float32 metres (0/NaN = no reading) → uint16 millimetres, clipped to 65.535 m."""
    d = np.nan_to_num(depth, nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.rint(d * 1000.0), 0, 65535).astype(np.uint16)


@dataclass
class Frame:
    """One RGB-D frame. Construction validates every field and raises :class:`InputError`."""

    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: CameraIntrinsics
    timestamp: float = 0.0
    pose: np.ndarray | None = None
    camera_height_m: float | None = None
    camera_pitch_deg: float | None = None
    name: str = ""
    extras: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.rgb = validate_rgb(self.rgb)
        self.depth = validate_depth(self.depth)
        if self.rgb.shape[:2] != self.depth.shape:
            raise InputError(f"rgb {self.rgb.shape[:2]} and depth {self.depth.shape} "
                             "differ in size")
        if not isinstance(self.intrinsics, CameraIntrinsics):
            raise InputError("intrinsics: expected a CameraIntrinsics")
        if self.pose is not None:
            self.pose = np.asarray(self.pose, dtype=np.float64)
            if self.pose.shape != (4, 4) or not np.isfinite(self.pose).all():
                raise InputError(f"pose: expected a finite 4x4 matrix, got {self.pose.shape}")
        if self.camera_height_m is not None and not self.camera_height_m > 0:
            raise InputError(f"camera_height_m must be positive, got {self.camera_height_m}")
        if self.camera_pitch_deg is not None and not -90 < self.camera_pitch_deg < 90:
            raise InputError(f"camera_pitch_deg must lie in (-90, 90), got "
                             f"{self.camera_pitch_deg}")

    @property
    def height(self) -> int:
        return self.rgb.shape[0]

    @property
    def width(self) -> int:
        return self.rgb.shape[1]

    @property
    def valid_depth(self) -> np.ndarray:
        """``(H, W)`` bool: where the sensor gave a reading."""
        return np.isfinite(self.depth) & (self.depth > 0)
