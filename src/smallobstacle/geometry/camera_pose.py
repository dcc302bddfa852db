"""A camera's 6-DoF pose per frame: read off what each source carries, checked, compared.

Poses are ``(4, 4)`` float64 camera → odometry / world matrices, OpenCV optical axes (x
right, y down, z forward). Labels carried back (:mod:`smallobstacle.labelling.carry`) and
the flow from the robot's motion (:mod:`smallobstacle.geometry.motion_flow`) read them
the same way: :func:`frame_pose` what a frame carries, :func:`rigid` whether it is a
finite rigid transform (one that is not counts as none), :func:`pose_jumps` whether the
motion between two is faster than a robot moves (the one jump rule,
:func:`smallobstacle.geometry.poses.outruns`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from smallobstacle.frame import Frame
from smallobstacle.geometry.poses import JUMP_M, MAX_SPEED_MPS, camera_offset, compose_pose, outruns
from smallobstacle.geometry.transforms import matrix_of, mounting_transform

JUMP_RAD = 0.5                 # a jump: a turn of more than this ...
MAX_TURN_RAD_S = math.pi       # ... plus this rate times the time between the two poses


def rigid(pose: np.ndarray | None, atol: float = 1e-4) -> bool:
    """Whether ``pose`` is a finite ``(4, 4)`` rigid transform (rotation, translation)."""
    if pose is None:
        return False
    m = np.asarray(pose, np.float64)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        return False
    r = m[:3, :3]
    return bool(np.allclose(m[3], (0, 0, 0, 1), atol=atol)
                and np.allclose(r.T @ r, np.eye(3), atol=atol)
                and abs(np.linalg.det(r) - 1.0) < atol)


def frame_pose(frame: Frame) -> np.ndarray | None:
    """The camera's ``(4, 4)`` pose (OpenCV optical axes → odometry / world frame) that
    ``frame`` carries, or None (see :func:`camera_poses`)."""
    if frame.pose is not None:
        return np.asarray(frame.pose, np.float64)
    odometry = frame.extras.get("odometry")
    if odometry is None or frame.camera_height_m is None or frame.camera_pitch_deg is None:
        return None
    # base_link in odom, the camera's ground point in base_link, the optical frame above it
    x, y, yaw = compose_pose(odometry, camera_offset(frame))
    xyz, xyzw = mounting_transform(frame.camera_height_m, frame.camera_pitch_deg)
    ground = matrix_of((x, y, 0.0), Rotation.from_euler("z", yaw).as_quat())
    return ground @ matrix_of(xyz, xyzw)


def camera_poses(frames: Sequence[Frame]) -> list[np.ndarray | None]:
    """Each frame's camera pose, ``(4, 4)`` float64, camera (OpenCV optical axes) →
    odometry / world frame, None where the frame carries none.

    * ``frame.pose``, where a source sets it: ``smallobstacle-v1`` datasets (``poses.txt``,
      TUM format, camera in world), TUM's ``groundtruth.txt`` (the colour camera's
      optical centre in the motion-capture world), ``sim:`` walks and ``simulate``'s robot
      (the rendered camera in the world);
    * else a robot's recording (ROS 1/2 bags): ``extras["odometry"]`` ``(x, y, yaw)``, the
      robot frame in the odometry frame, composed with the camera's ground point in the
      robot frame (``extras["camera_offset"]``, from the TF tree) and the mounting
      (``camera_height_m``, ``camera_pitch_deg``:
      :func:`~smallobstacle.geometry.transforms.mounting_transform`); a frame with
      odometry but no mounting has no pose.
    """
    return [frame_pose(f) for f in frames]


def pose_jumps(a: np.ndarray, b: np.ndarray, dt_s: float, jump_m: float = JUMP_M,
               max_speed_mps: float = MAX_SPEED_MPS, jump_rad: float = JUMP_RAD,
               max_turn_rad_s: float = MAX_TURN_RAD_S) -> bool:
    """Whether the camera's motion from pose ``a`` to pose ``b``, ``dt_s`` seconds later,
    is a jump: farther than ``jump_m + max_speed_mps * dt``, a turn of more than
    ``jump_rad + max_turn_rad_s * dt``, or a stamp that goes back (or is not finite)."""
    if not math.isfinite(dt_s) or dt_s < 0:
        return True
    rel = np.linalg.inv(a) @ b
    moved = float(np.linalg.norm(rel[:3, 3]))
    turned = float(Rotation.from_matrix(rel[:3, :3]).magnitude())
    return (outruns(moved, dt_s, jump_m, max_speed_mps)
            or outruns(turned, dt_s, jump_rad, max_turn_rad_s))
