"""The simulated RGB-D camera: pinhole model, mounting, walking trajectory with shake.

Frames of reference (docs/architecture.md): the camera frame is OpenCV's (x right,
y down, z forward); the world frame has z up, the walk goes along world +x and the
walkable surface is the plane z = 0. A pose is the ``(4, 4)`` float64 camera-in-world
transform ``T_world_cam`` (a point ``p_cam`` maps to ``T @ [p_cam, 1]``).

The paper's sensors sit "with a height of about 1.2m" (Sec. 4) and look ahead and down;
``pitch_deg`` is positive when the camera looks down, as in ``Frame.camera_pitch_deg``.
The shift world's camera (:func:`world_camera`) sits low, as on a wheelchair or a small
robot (GMRPD's D415 is "about half a metre" up: ../shared/docs/reference-facts.md):
0.5 m up, pitched 8 deg down, with a D415's 65 deg horizontal field of view and the
smaller, faster shake of wheels rather than steps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from smallobstacle.frame import CameraIntrinsics, InputError

# OpenCV camera axes (x right, y down, z forward) -> OpenGL eye axes (x right, y up, z back).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def rotation_x(a: float) -> np.ndarray:
    """``(3, 3)`` rotation by ``a`` radians about x."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rotation_y(a: float) -> np.ndarray:
    """``(3, 3)`` rotation by ``a`` radians about y."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rotation_z(a: float) -> np.ndarray:
    """``(3, 3)`` rotation by ``a`` radians about z."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def look_pose(position, yaw_deg: float = 0.0, pitch_deg: float = 15.0,
              roll_deg: float = 0.0) -> np.ndarray:
    """Camera-in-world ``(4, 4)`` pose at ``position`` (metres, world z up).

    ``yaw_deg`` turns the view left of world +x, ``pitch_deg`` (positive) tilts it down,
    ``roll_deg`` rotates it clockwise about the optical axis as seen from behind.
    """
    # Camera looking along world +x, level: columns are the camera axes in world.
    level = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    r = (rotation_z(np.radians(yaw_deg)) @ level @ rotation_x(-np.radians(pitch_deg))
         @ rotation_z(np.radians(roll_deg)))
    pose = np.eye(4)
    pose[:3, :3] = r
    pose[:3, 3] = np.asarray(position, np.float64)
    return pose


def interpolate_pose(pose_a: np.ndarray, pose_b: np.ndarray, t: float) -> np.ndarray:
    """Pose a fraction ``t`` of the way from ``pose_a`` to ``pose_b`` (linear position,
    rotation along the geodesic, via the axis-angle of the relative rotation)."""
    import cv2

    rel = pose_a[:3, :3].T @ pose_b[:3, :3]
    rvec, _ = cv2.Rodrigues(rel)
    rt, _ = cv2.Rodrigues(rvec * t)
    out = np.eye(4)
    out[:3, :3] = pose_a[:3, :3] @ rt
    out[:3, 3] = (1 - t) * pose_a[:3, 3] + t * pose_b[:3, 3]
    return out


def exposure_poses(pose_prev: np.ndarray, pose: np.ndarray, pose_next: np.ndarray,
                   exposure: float) -> tuple[np.ndarray, np.ndarray]:
    """``(pose_start, pose_end)`` of an exposure centred on a frame's ``pose`` that lasts
    ``exposure`` of the frame interval: ``exposure / 2`` of the way back towards the
    previous frame's pose and forward towards the next one's (what
    ``World.render_blurred`` takes; its mid-exposure pose is
    ``interpolate_pose(pose_start, pose_end, 0.5)``)."""
    e = 0.5 * exposure
    return interpolate_pose(pose, pose_prev, e), interpolate_pose(pose, pose_next, e)


@dataclass(frozen=True)
class Shake:
    """Camera shake of a walking robot: smooth random rotation plus high-frequency jitter
    (degrees, standard deviations) and a height bob at the step frequency (metres, Hz)."""

    rotation_deg: float = 1.0
    jitter_deg: float = 0.3
    bob_m: float = 0.01
    step_hz: float = 1.8


# The shift world's camera (docs/datasets.md, "The shift world").
SHIFT_HEIGHT_M = 0.5
SHIFT_PITCH_DEG = 8.0
SHIFT_HFOV_DEG = 65.0  # Intel RealSense D415 (reference-facts.md)
SHIFT_SHAKE = Shake(rotation_deg=0.5, jitter_deg=0.4, bob_m=0.004, step_hz=3.0)


@dataclass
class CameraModel:
    """Pinhole RGB-D camera mounted ``height_m`` above the floor, pitched ``pitch_deg`` down.

    ``intrinsics`` defaults to fx = fy = 525 px at 640 px width, scaled
    (``CameraIntrinsics.default``). ``near``/``far`` (metres) bound the rendered depth.
    """

    width: int = 640
    height: int = 480
    intrinsics: CameraIntrinsics | None = None
    height_m: float = 1.2
    pitch_deg: float = 15.0
    near: float = 0.05
    far: float = 60.0
    shake: Shake = field(default_factory=Shake)

    def __post_init__(self) -> None:
        if not (isinstance(self.width, int | np.integer) and isinstance(self.height,
                                                                         int | np.integer)):
            raise InputError(f"camera: width and height must be integers, got "
                             f"{self.width!r} x {self.height!r}")
        if not (8 <= self.width <= 4096 and 8 <= self.height <= 4096):
            raise InputError(f"camera: image size {self.width}x{self.height} is outside "
                             "8..4096 pixels")
        if self.intrinsics is None:
            self.intrinsics = CameraIntrinsics.default(self.width, self.height)
        if not self.height_m > 0:
            raise InputError(f"camera: height_m must be positive, got {self.height_m}")
        if not -90 < self.pitch_deg < 90:
            raise InputError(f"camera: pitch_deg must lie in (-90, 90), got {self.pitch_deg}")
        if not 0 < self.near < self.far:
            raise InputError(f"camera: need 0 < near < far, got near={self.near}, "
                             f"far={self.far}")

    # --- pybullet matrices -------------------------------------------------------------
    def view_matrix(self, pose: np.ndarray) -> list[float]:
        """pybullet (OpenGL, column-major) view matrix of the camera at ``pose``."""
        view = _CV_TO_GL @ np.linalg.inv(np.asarray(pose, np.float64))
        return view.T.reshape(-1).tolist()

    def projection_matrix(self) -> list[float]:
        """pybullet (OpenGL, column-major) projection matrix equal to the pinhole model.

        ER_TINY_RENDERER samples pixel column ``u`` at NDC x = 2u/W - 1 and (its image
        being flipped) row ``v`` at NDC y = 1 - 2(v + 1)/H, not at pixel centres; the
        offsets below make ``(u, v)`` the exact pinhole projection ``K [x/z, y/z, 1]``
        (measured: a rendered floor back-projects to z = 0 within 0.02 mm)."""
        k, w, h, n, f = self.intrinsics, self.width, self.height, self.near, self.far
        proj = np.array([
            [2 * k.fx / w, 0.0, 1 - 2 * k.cx / w, 0.0],
            [0.0, 2 * k.fy / h, 2 * (k.cy + 1) / h - 1, 0.0],
            [0.0, 0.0, -(f + n) / (f - n), -2 * f * n / (f - n)],
            [0.0, 0.0, -1.0, 0.0],
        ])
        return proj.T.reshape(-1).tolist()

    def linear_depth(self, zbuffer: np.ndarray) -> np.ndarray:
        """OpenGL depth buffer in [0, 1] -> ``(H, W)`` float32 z-depth in metres along the
        optical axis (the depth-image convention); pixels at the far plane become 0."""
        zb = np.asarray(zbuffer, np.float32)
        n, f = np.float32(self.near), np.float32(self.far)
        z = (f * n) / (f - (f - n) * zb)
        z[zb >= np.float32(0.9999999)] = 0.0
        return z

    # --- poses -------------------------------------------------------------------------
    def pose_at(self, x: float, y: float = 0.0, yaw_deg: float = 0.0) -> np.ndarray:
        """The mounted camera's pose above floor point ``(x, y)``, heading ``yaw_deg``."""
        return look_pose((x, y, self.height_m), yaw_deg, self.pitch_deg)

    def trajectory(self, n_frames: int, rng: np.random.Generator, speed: float = 0.8,
                   fps: float = 15.0, shake: Shake | None = None, start_x: float = 0.0,
                   sway_m: float = 0.3) -> list[np.ndarray]:
        """``n_frames`` consecutive camera poses of a walk along world +x.

        The walk starts at ``(start_x, 0)`` at ``speed`` m/s, sampled at ``fps``; it weaves
        gently sideways (up to ``sway_m``), the heading follows the path, and ``shake``
        adds smooth random rotations, per-frame jitter and a height bob (default
        ``self.shake``). Returns ``(4, 4)`` float64 camera-in-world poses.
        """
        if n_frames < 1:
            raise InputError(f"trajectory: n_frames must be >= 1, got {n_frames}")
        if not (speed >= 0 and fps > 0):
            raise InputError(f"trajectory: need speed >= 0 and fps > 0, got {speed}, {fps}")
        shake = self.shake if shake is None else shake
        t = np.arange(n_frames) / fps
        # Lateral weave: a sum of two slow sinusoids with random phase.
        f1, f2 = rng.uniform(0.03, 0.08), rng.uniform(0.1, 0.2)
        p1, p2 = rng.uniform(0, 2 * np.pi, 2)
        x = start_x + speed * t
        y = sway_m * (0.7 * np.sin(2 * np.pi * f1 * t + p1) + 0.3 * np.sin(2 * np.pi * f2 * t
                                                                             + p2))
        dy = sway_m * 2 * np.pi * (0.7 * f1 * np.cos(2 * np.pi * f1 * t + p1)
                                   + 0.3 * f2 * np.cos(2 * np.pi * f2 * t + p2))
        yaw = np.degrees(np.arctan2(dy, max(speed, 1e-6))) if speed > 0 else np.zeros_like(t)
        # Smooth shake: random walk low-passed over ~0.5 s; jitter: white per frame.
        k = max(1, int(round(0.5 * fps)))
        smooth = np.cumsum(rng.normal(0, 1, (n_frames + k, 3)), axis=0)
        smooth = (smooth[k:] - smooth[:-k]) / np.sqrt(k)
        rot = shake.rotation_deg * smooth + shake.jitter_deg * rng.normal(0, 1, (n_frames, 3))
        bob = shake.bob_m * np.sin(2 * np.pi * shake.step_hz * t + rng.uniform(0, 2 * np.pi))
        return [look_pose((x[i], y[i], self.height_m + bob[i]), yaw[i] + rot[i, 0],
                          self.pitch_deg + rot[i, 1], rot[i, 2]) for i in range(n_frames)]


def world_camera(world_split: str, width: int = 640, height: int = 480,
                 far: float = 60.0) -> CameraModel:
    """The camera of a world split at ``width`` x ``height``: in train and test the
    default :class:`CameraModel` (1.2 m, pitched 15 deg, fx = 525 px at 640 wide); in the
    shift world ``SHIFT_HEIGHT_M`` up, pitched ``SHIFT_PITCH_DEG``, focal length from
    ``SHIFT_HFOV_DEG`` (0.5 width / tan(HFOV / 2), about 502 px at 640 wide), with
    ``SHIFT_SHAKE``."""
    if world_split != "shift":
        return CameraModel(width=width, height=height, far=far)
    f = 0.5 * width / np.tan(np.radians(SHIFT_HFOV_DEG) / 2)
    intrinsics = CameraIntrinsics(float(f), float(f), (width - 1) / 2.0, (height - 1) / 2.0)
    return CameraModel(width=width, height=height, intrinsics=intrinsics,
                       height_m=SHIFT_HEIGHT_M, pitch_deg=SHIFT_PITCH_DEG, far=far,
                       shake=SHIFT_SHAKE)


def project(points_world: np.ndarray, pose: np.ndarray,
            intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Project ``(N, 3)`` world points: returns ``(N, 2)`` pixel ``(u, v)`` and ``(N,)`` z."""
    inv = np.linalg.inv(pose)
    pc = points_world @ inv[:3, :3].T + inv[:3, 3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([intrinsics.fx * pc[:, 0] / z + intrinsics.cx,
                       intrinsics.fy * pc[:, 1] / z + intrinsics.cy], axis=1)
    return uv, z


def back_project(depth: np.ndarray, pose: np.ndarray,
                 intrinsics: CameraIntrinsics) -> np.ndarray:
    """``(H, W)`` z-depth (metres) and camera pose -> ``(H, W, 3)`` float64 world points."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    z = depth.astype(np.float64)
    pc = np.stack([(u - intrinsics.cx) / intrinsics.fx * z,
                   (v - intrinsics.cy) / intrinsics.fy * z, z], axis=-1)
    return pc @ pose[:3, :3].T + pose[:3, 3]
