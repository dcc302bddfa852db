"""Driving the simulated robot: a unicycle with a speed limit, the plan it executes, and its
collisions with the scene's true geometry.

* **State** ``(x, y, yaw)``: world frame (z up, the route runs along +x), metres and
  radians, ``yaw`` counter-clockwise from +x. The robot frame is REP 103 (x forward,
  y left) with its origin on the ground under the camera, as ``Plan.path_m``.
* **Unicycle, plan to command, the memory's guard**: :mod:`smallobstacle.planning.control`
  (:class:`Robot`, :func:`arc`, :class:`Driver`, shared with the ROS 2 node), re-exported
  here.
* **Collisions** (:class:`Collider`): a pybullet DIRECT client of its own holds a
  collision shape for every body of the scene that is not walkable (the same boxes,
  cylinders and spheres the renderer draws; meshes as their convex hulls, Bullet's
  default for a mesh file) and the robot's footprint body, a box ``length_m x width_m``
  from ``clearance_m`` (above the flat distractors, at most 2 mm high) up to
  ``height_m``. A pose collides when ``getClosestPoints(robot, body, 0)`` finds a
  contact with a body whose bounding box overlaps the robot's; a motion is checked at
  samples at most 1 cm and 1 deg apart along its arc (:meth:`Collider.sweep`), so no
  obstacle (5 cm and larger) is jumped over.
"""

from __future__ import annotations

import math

import numpy as np

from smallobstacle.planning.control import (  # noqa: F401  (re-exported: sim's API)
    Driver,
    Robot,
    arc,
    pure_pursuit,
    sweep_times,
)
from smallobstacle.sim.scenes import Scene


class Collider:
    """The scene's true geometry for collision queries, in its own pybullet client.

    ``contacts(state)`` lists the indices into ``scene.parts`` of the bodies the robot's
    footprint touches at ``state``; ``sweep(states)`` finds the first colliding state of a
    motion. ``occupancy`` rasterises the bodies' bounding boxes (for the episode's
    passability check)."""

    def __init__(self, scene: Scene, robot: Robot | None = None) -> None:
        import pybullet as p

        self.robot = robot or Robot()
        self.scene = scene
        self._p = p
        self._client = p.connect(p.DIRECT)
        kw = dict(physicsClientId=self._client)
        r = self.robot
        self._z = (r.clearance_m + r.height_m) / 2  # the footprint box's centre height
        box = p.createCollisionShape(p.GEOM_BOX, halfExtents=[
            r.length_m / 2, r.width_m / 2, (r.height_m - r.clearance_m) / 2], **kw)
        self._robot = p.createMultiBody(0, box, -1, [0.0, 0.0, self._z], **kw)
        uids, parts, boxes = [], [], []
        for i, part in enumerate(scene.parts):
            if part.walkable or part.shape == "flat":
                continue
            uid = p.createMultiBody(0, self._shape(part), -1, list(part.position),
                                    list(part.orientation), **kw)
            lo, hi = p.getAABB(uid, **kw)
            if hi[2] <= r.clearance_m or lo[2] >= r.height_m:  # out of the robot's reach
                p.removeBody(uid, **kw)
                continue
            uids.append(uid)
            parts.append(i)
            boxes.append([lo[0], lo[1], hi[0], hi[1]])
        self._uids = np.asarray(uids, np.int64)
        self.parts = np.asarray(parts, np.int64)     # scene.parts index of each body
        self.boxes = np.asarray(boxes, np.float64).reshape(-1, 4)  # x0, y0, x1, y1

    def _shape(self, part) -> int:
        p, kw = self._p, dict(physicsClientId=self._client)
        if part.shape == "box":
            return p.createCollisionShape(p.GEOM_BOX, halfExtents=[s / 2 for s in part.size],
                                          **kw)
        if part.shape == "cylinder":
            return p.createCollisionShape(p.GEOM_CYLINDER, radius=part.size[0],
                                          height=part.size[1], **kw)
        if part.shape == "sphere":
            return p.createCollisionShape(p.GEOM_SPHERE, radius=part.size[0], **kw)
        if part.shape == "mesh":
            return p.createCollisionShape(p.GEOM_MESH, fileName=part.mesh_file,
                                          meshScale=[part.size[0]] * 3, **kw)
        raise ValueError(f"unknown part shape {part.shape!r}")

    def footprint_box(self, state) -> np.ndarray:
        """``(4,)`` ``x0, y0, x1, y1``: the robot footprint's bounding box at ``state``."""
        x, y, yaw = (float(s) for s in state)
        c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
        hx = (c * self.robot.length_m + s * self.robot.width_m) / 2
        hy = (s * self.robot.length_m + c * self.robot.width_m) / 2
        return np.array([x - hx, y - hy, x + hx, y + hy])

    def contacts(self, state) -> list[int]:
        """Indices into ``scene.parts`` of the bodies touching the footprint at ``state``."""
        p, kw = self._p, dict(physicsClientId=self._client)
        x0, y0, x1, y1 = self.footprint_box(state)
        b = self.boxes
        near = np.nonzero((b[:, 0] <= x1) & (b[:, 2] >= x0) & (b[:, 1] <= y1)
                          & (b[:, 3] >= y0))[0]
        if len(near) == 0:
            return []
        yaw = float(state[2])
        p.resetBasePositionAndOrientation(
            self._robot, [float(state[0]), float(state[1]), self._z],
            [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)], **kw)
        return [int(self.parts[k]) for k in near
                if p.getClosestPoints(self._robot, int(self._uids[k]), 0.0, **kw)]

    def sweep(self, states: np.ndarray) -> tuple[int, list[int]] | None:
        """The first of ``states`` ``(N, 3)`` that collides, as ``(index, parts)``, or None."""
        for k, state in enumerate(np.asarray(states, np.float64).reshape(-1, 3)):
            hit = self.contacts(state)
            if hit:
                return k, hit
        return None

    def occupancy(self, x_range, y_range, cell_m: float = 0.02) -> np.ndarray:
        """``(ny, nx)`` bool grid over ``x_range x y_range`` (metres; row = y, column = x,
        cell centres at ``lo + (i + 0.5) cell_m``): True where a body the robot can touch
        has its bounding box (conservative for rotated and mesh bodies)."""
        nx = max(1, math.ceil((x_range[1] - x_range[0]) / cell_m))
        ny = max(1, math.ceil((y_range[1] - y_range[0]) / cell_m))
        grid = np.zeros((ny, nx), bool)
        b = self.boxes
        c0 = np.clip(np.floor((b[:, 0] - x_range[0]) / cell_m), 0, nx).astype(int)
        c1 = np.clip(np.ceil((b[:, 2] - x_range[0]) / cell_m), 0, nx).astype(int)
        r0 = np.clip(np.floor((b[:, 1] - y_range[0]) / cell_m), 0, ny).astype(int)
        r1 = np.clip(np.ceil((b[:, 3] - y_range[0]) / cell_m), 0, ny).astype(int)
        for a, bb, c, d in zip(r0, r1, c0, c1, strict=True):  # one slice per body
            grid[a:bb, c:d] = True
        return grid

    def close(self) -> None:
        """Disconnect the pybullet client (idempotent)."""
        if getattr(self, "_client", None) is not None:
            try:
                self._p.disconnect(physicsClientId=self._client)
            except Exception:  # already gone
                pass
            self._client = None

    def __enter__(self) -> Collider:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()
