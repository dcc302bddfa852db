"""Ground-truth optical flow from depth and camera poses (the static scene's rigid flow).

The paper propagates the previous frame's features to the current one along the flow
F_{c->p} (Eq. 1): for a pixel x of the current frame, x + F_{c->p}(x) is where the same
scene point lies in the previous frame. For a static scene that is exact geometry:
back-project x with its true depth, move it into the previous camera, project.
"""

from __future__ import annotations

import numpy as np

from smallobstacle.frame import CameraIntrinsics


def flow_from_depth(depth_cur_true: np.ndarray, pose_cur: np.ndarray, pose_prev: np.ndarray,
                    intrinsics: CameraIntrinsics, depth_prev_true: np.ndarray | None = None,
                    occlusion_rel: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Flow from the current frame to the previous one.

    Args:
        depth_cur_true: ``(H, W)`` float32 exact z-depth of the current frame, metres
            (0 = no surface, e.g. sky).
        pose_cur, pose_prev: ``(4, 4)`` camera-in-world poses (OpenCV camera axes).
        intrinsics: pinhole intrinsics shared by both frames.
        depth_prev_true: ``(H, W)`` exact depth of the previous frame; when given, pixels
            whose point is hidden there (its depth in the previous camera differs from
            the previous depth map, sampled at the nearest pixel, by more than
            ``occlusion_rel`` x depth) are invalid.

    Returns:
        ``flow`` ``(H, W, 2)`` float32 ``[dx, dy]`` pixels (previous position minus current
        position) and ``valid`` ``(H, W)`` bool: a surface, in front of the previous camera,
        inside its image, and not occluded.
    """
    h, w = depth_cur_true.shape
    k = intrinsics
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    z = depth_cur_true.astype(np.float64)
    pc = np.stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z], axis=-1)
    rel = np.linalg.inv(pose_prev) @ pose_cur  # current camera -> previous camera
    pp = pc @ rel[:3, :3].T + rel[:3, 3]
    zp = pp[..., 2]
    valid = (z > 0) & (zp > 1e-6)
    zs = np.where(valid, zp, 1.0)
    up = k.fx * pp[..., 0] / zs + k.cx
    vp = k.fy * pp[..., 1] / zs + k.cy
    valid &= (up > -0.5) & (up < w - 0.5) & (vp > -0.5) & (vp < h - 0.5)
    if depth_prev_true is not None:
        ui = np.clip(np.rint(up), 0, w - 1).astype(np.intp)
        vi = np.clip(np.rint(vp), 0, h - 1).astype(np.intp)
        seen = depth_prev_true[vi, ui].astype(np.float64)
        valid &= np.abs(seen - zp) <= occlusion_rel * zp
    flow = np.stack([up - u, vp - v], axis=-1).astype(np.float32)
    flow[~valid] = 0.0
    return flow, valid
