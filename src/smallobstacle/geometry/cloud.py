"""The detections as 3-D points for a costmap: what a depth camera gives Nav2, but only
where the segmenter saw an obstacle (beyond the paper).

A robotics user mostly plans with Nav2, whose obstacle layer (and the spatio-temporal
voxel layer) read a depth camera as ``sensor_msgs/PointCloud2``: points that *mark*
cells and points towards which the layer *clears* by ray tracing. :func:`obstacle_cloud`
turns one frame's binary road image and depth into both, in the robot frame (REP 103:
``x`` forward, ``y`` left, ``z`` up from the ground under the camera; metres), with the
obstacle memory's rule (:mod:`smallobstacle.planning.memory`):

* **obstacles** (marking): every ``stride``-th pixel that is not road, has a depth
  reading and whose 3-D point (:meth:`GroundModel.pixel_to_robot`) stands at least
  ``flat_m`` above the ground and below ``max_height_m`` (not the ceiling): the faces of
  what the segmenter did not call road, walls and furniture included, as the robot's
  footprint must avoid them all. A non-road reading within ``flat_m`` of the ground lies
  flat (a marking, a patch of floor the segmenter missed) and is neither marked nor
  cleared; any reading up to ``drop_range_m`` of depth more than ``drop_m`` *below* the
  ground is a drop (a kerb down, a stair) and is marked whatever the segmenter said, with
  its own negative ``z`` (the costmap's ``min_obstacle_height`` must let it through:
  README's Nav2 block). Farther away a reading that deep below the ground is the
  sensor's noise as often as a drop: a depth sensor's axial noise ``sigma(z)`` grows with
  the square of the range, and ``drop_range_m`` (3 m) is where three sigma reach
  ``drop_m`` (5 cm) for a structured-light sensor (``sigma(z) = 0.0012 + 0.0019 (z -
  0.4)^2`` m, Nguyen et al.: 3.25 m by :func:`smallobstacle.segmenters.fused.
  reliable_range_m`; the fused segmenter's and the range detector's own 3 m); for
  another sensor pass ``reliable_range_m(sigma, drop_m)``;
* **free** (clearing): every ``free_stride``-th road pixel whose reading lies within
  ``flat_m`` of the ground: the layer clears the cells on the ray from the sensor to
  each, so an obstacle that has gone (or a false detection of an earlier frame) is
  cleared where the camera now sees road.

Pixels without a reading give no point: a cloud says only what was measured.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smallobstacle.geometry.ground import GroundModel

FLAT_M = 0.025  # non-road within this of the ground lies flat (also the obstacle memory's)
DROP_M = 0.05   # any reading this far below the ground is a drop (also the memory's) ...
DROP_RANGE_M = 3.0  # ... up to this depth (m); beyond, 3 sigma of the depth noise exceeds it


@dataclass(frozen=True)
class Cloud:
    """One frame's points, robot frame, metres: ``obstacles`` ``(P, 3)`` and ``free``
    ``(Q, 3)`` float32 ``(x, y, z)``."""

    obstacles: np.ndarray
    free: np.ndarray


def obstacle_cloud(road: np.ndarray, depth: np.ndarray, ground: GroundModel,
                   stride: int = 4, free_stride: int = 8, max_height_m: float = 1.3,
                   flat_m: float = FLAT_M, drop_m: float = DROP_M,
                   drop_range_m: float = DROP_RANGE_M) -> Cloud:
    """The marking and clearing points (module docstring) of ``road`` ``(H, W)``
    (nonzero = road, the segmenter's binary road image) and ``depth`` ``(H, W)`` metres
    along the optical axis (0 or NaN: no reading) for the camera ``ground``; drops only
    up to ``drop_range_m`` of depth (``inf``: at any range)."""
    if road.shape != depth.shape:
        raise ValueError(f"road {road.shape} and depth {depth.shape} differ in shape")

    def points(step: int, want_road: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d = np.asarray(depth[::step, ::step], np.float64)
        rows, cols = np.mgrid[0:road.shape[0]:step, 0:road.shape[1]:step]
        ok = np.isfinite(d) & (d > 0)
        xyz = np.stack(ground.pixel_to_robot(rows[ok], cols[ok], d[ok]), axis=1)
        is_road = road[::step, ::step][ok] != 0
        return xyz, (is_road if want_road else ~is_road), d[ok]

    xyz, non_road, reading = points(stride, want_road=False)
    z = xyz[:, 2]
    drop = (z < -drop_m) & (reading <= drop_range_m)
    marked = (non_road & (z >= flat_m) & (z < max_height_m)) | drop
    xyz_free, on_road, _ = points(free_stride, want_road=True)
    cleared = on_road & (np.abs(xyz_free[:, 2]) < flat_m)
    return Cloud(xyz[marked].astype(np.float32), xyz_free[cleared].astype(np.float32))
