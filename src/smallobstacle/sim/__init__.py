"""The simulated RGB-D world (pybullet, CPU ER_TINY_RENDERER): scenes, camera, depth sensor
model, physical motion blur and per-frame ground truth (docs/architecture.md, ``sim/``).

Entry points::

    World(scenario, seed, split="train", camera=None, sensor=None).render(pose) -> SimObservation
    CameraModel(...).trajectory(n_frames, rng) -> list of (4, 4) poses
    world_camera(split, width, height) -> CameraModel   (the shift world's: 0.5 m, 8 deg)
    DepthSensor.for_world(scenario, split, focal_px).apply(depth_true, rgb, rng)
    flow_from_depth(depth_cur_true, pose_cur, pose_prev, intrinsics, depth_prev_true)
"""

from smallobstacle.sim.camera import (
    CameraModel,
    Shake,
    interpolate_pose,
    look_pose,
    world_camera,
)
from smallobstacle.sim.flow import flow_from_depth
from smallobstacle.sim.sensor import DepthSensor
from smallobstacle.sim.world import SimObservation, World, road_roi, stage2_label

__all__ = ["CameraModel", "DepthSensor", "Shake", "SimObservation", "World", "flow_from_depth",
           "interpolate_pose", "look_pose", "road_roi", "stage2_label", "world_camera"]
