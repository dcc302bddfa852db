"""The flow of Eq. 1 from the robot's own motion: current depth and the relative pose.

The paper's flow network estimates ``F_c→p``, where each pixel of the current frame was
in the previous one, to carry the previous frame's features to this one (Eq. 1). For the
static world a robot drives through that is geometry, the same geometry the simulator's
ground-truth flow is made of (:func:`smallobstacle.sim.flow.flow_from_depth`, which the
flow network was trained to imitate): back-project each pixel with its depth, move the
point into the previous camera, project it.

:func:`motion_flow` does so on the grid the flow network's flow lives on (a quarter of
the network input padded to a multiple of 32: ``(h_pad / 4, w_pad / 4)``, 64 × 80 for
the compact model's 320 × 240), in pixels of that grid, ``[dx, dy]`` from the current
frame to the previous one (:mod:`smallobstacle.models.flow`'s conventions), so the
propagation (:func:`smallobstacle.models.flow.propagate`) takes it as it takes the
network's. Each grid pixel's centre maps to the frame (the network input is the frame
resized to ``(h, w)``, pixel centres aligned, padded at the bottom and right) and reads
the depth there (nearest pixel). Where there is no reading (the far floor outdoors, where
stereo drops out, structured light's edges) the pixel's ray meets the ground ``plane``
if it is given and the ray goes down to it (at most ``MAX_PLANE_M`` away), else the point
is at infinity and moves with the rotation alone. The padding below and right of the
frame is extrapolated the same way (its features are the padding's).

The scale function ``S`` of Eq. 1 (the flow network's per-channel heads) is 1: nothing
estimates it without the network.
"""

from __future__ import annotations

import numpy as np

from smallobstacle.frame import CameraIntrinsics
from smallobstacle.geometry.plane import GroundPlane

FLOW_STRIDE = 4          # the flow network's output: 1/4 of the (padded) network input
PAD_MULTIPLE = 32        # the network pads its input to a multiple of this
MAX_PLANE_M = 50.0       # a ray meeting the ground farther than this: at infinity


def flow_grid(size: tuple[int, int]) -> tuple[int, int]:
    """``(rows, cols)`` of the flow for a network input ``size = (h, w)``."""
    h, w = size
    return ((h + (-h) % PAD_MULTIPLE) // FLOW_STRIDE, (w + (-w) % PAD_MULTIPLE) // FLOW_STRIDE)


def motion_flow(depth: np.ndarray, intrinsics: CameraIntrinsics, pose_cur: np.ndarray,
                pose_prev: np.ndarray, size: tuple[int, int],
                plane: GroundPlane | None = None,
                intrinsics_prev: CameraIntrinsics | None = None) -> np.ndarray:
    """``F_c→p`` of the camera's motion, on the flow grid of a network input ``size``.

    Args:
        depth: ``(H, W)`` float32 metres of the current frame (0 / NaN = no reading).
        intrinsics: the current frame's pinhole intrinsics (of ``(H, W)``).
        pose_cur, pose_prev: ``(4, 4)`` camera → world of the current and previous
            frames (OpenCV optical axes; :func:`smallobstacle.geometry.camera_pose.frame_pose`).
        size: ``(h, w)`` the network input the frame is resized to.
        plane: the ground plane in the current camera's frame, for pixels without a
            reading (None: they are at infinity).
        intrinsics_prev: the previous frame's (default: the same).

    Returns:
        ``(1, 2, rows, cols)`` float32 ``[dx, dy]`` in pixels of the grid
        (:func:`flow_grid`); a pixel whose point lies behind the previous camera gets 0.
    """
    frame_h, frame_w = depth.shape
    h, w = size
    rows, cols = flow_grid(size)
    k, kp = intrinsics, intrinsics_prev or intrinsics
    # grid pixel centres → network input pixels → frame pixels (centres aligned)
    gy, gx = np.mgrid[0:rows, 0:cols].astype(np.float64)
    sx, sy = frame_w / w, frame_h / h
    u = ((gx + 0.5) * FLOW_STRIDE) * sx - 0.5
    v = ((gy + 0.5) * FLOW_STRIDE) * sy - 0.5
    ui = np.clip(np.rint(u), 0, frame_w - 1).astype(np.intp)
    vi = np.clip(np.rint(v), 0, frame_h - 1).astype(np.intp)
    inside = (u > -0.5) & (u < frame_w - 0.5) & (v > -0.5) & (v < frame_h - 0.5)
    z = np.where(inside, np.nan_to_num(depth[vi, ui].astype(np.float64)), 0.0)
    ray = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)
    if plane is not None:                      # n . (t ray) + offset = 0 → t = -offset / (n . ray)
        n = np.asarray(plane.normal, np.float64)
        denom = ray @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(denom != 0, -float(plane.offset) / denom, np.inf)
        on_ground = (z <= 0) & (t > 0) & (t <= MAX_PLANE_M)
        z = np.where(on_ground, t, z)
    rel = np.linalg.inv(np.asarray(pose_prev, np.float64)) @ np.asarray(pose_cur, np.float64)
    finite = z > 0
    # a point at depth z: R (z ray) + t; at infinity the direction R ray
    p = ray @ rel[:3, :3].T
    p = np.where(finite[..., None], p * z[..., None] + rel[:3, 3], p)
    ahead = p[..., 2] > 1e-6
    zs = np.where(ahead, p[..., 2], 1.0)
    up = kp.fx * p[..., 0] / zs + kp.cx
    vp = kp.fy * p[..., 1] / zs + kp.cy
    # previous frame pixels → grid pixels
    gxp = (up + 0.5) / sx / FLOW_STRIDE - 0.5
    gyp = (vp + 0.5) / sy / FLOW_STRIDE - 0.5
    flow = np.stack([np.where(ahead, gxp - gx, 0.0), np.where(ahead, gyp - gy, 0.0)])
    return flow[None].astype(np.float32)
