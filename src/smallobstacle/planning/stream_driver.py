"""The robot's driver over a stream of camera frames (beyond the paper): how ``run`` on a
recording with odometry and the ROS 2 node command a robot, one implementation for both.

* **Poses**: ``base_link``'s odometry-frame poses ``(x, y, yaw)`` (metres, radians) go into
  a :class:`~smallobstacle.geometry.poses.PoseHistory` (:meth:`StreamDriver.pose`: the
  node's odometry messages, ``run``'s frames' poses); a **jump** (``PoseHistory.add``'s
  rule) clears the memory and any recovery, with a warning, counted in ``jumps``.
  :meth:`StreamDriver.at` is the pose nearest a frame's stamp; the driver is given the
  pose of the frame under the camera (:func:`~smallobstacle.geometry.poses.compose_pose`
  with the frame's :func:`~smallobstacle.geometry.poses.camera_offset`), which its plan,
  footprint and memory are in.
* **Control rate**: the :class:`~smallobstacle.planning.control.GuardedDriver` steps once
  every ``1 / hz`` seconds of the frames' stamps (its driver's ``dt``): on the first frame
  at or after each step's due time (up to :data:`EARLY_FRACTION` of a step early, for the
  jitter of camera stamps), the due times ``1 / hz`` apart, so a camera at any rate gives
  ``hz`` steps a second; every other frame gets the last step's command (held). A frame
  after a gap of more than a step steps once and the due times go on from it (no burst of
  steps to catch up); a stamp before the last step's (a replay from the start) steps at
  once. Each step passes the frame's stamp (seconds) as the driver's time ``t``.
* **Sequences**: :meth:`StreamDriver.reset` forgets the poses, the memory, the recovery
  and the step times; a driver built from a frame's ground model (``build``: ``run``'s
  :func:`~smallobstacle.planning.control.camera_driver`, its look-ahead from the nearest
  ground the camera sees) is built again from the next sequence's first posed frame,
  whose mounting may differ.
* **Counters** (``run --json``'s ``driving``): ``frames`` commanded, driver ``steps``,
  ``guarded`` (steps whose command the memory's guard changed), ``jumps``, ``unposed``
  (steps without a pose, so without the memory; said once).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

from smallobstacle.frame import Frame, InputError
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.geometry.poses import Pose, PoseHistory, camera_offset, compose_pose
from smallobstacle.planning.apf import Plan
from smallobstacle.planning.control import GuardedDriver

log = logging.getLogger(__name__)

EARLY_FRACTION = 0.1  # a frame this fraction of a step before its due time still steps


class StreamDriver:
    """A :class:`GuardedDriver` over a stream of frames at their stamps (module docstring).

    Args:
        hz: the control rate (steps a second), ``1 / dt`` of the driver.
        poses: the :class:`PoseHistory` the poses go into.
        driver: the driver, or None to ``build`` one from the first posed frame with a
            ground model (and again after each :meth:`reset`).
        build: ``(ground, width, height) -> GuardedDriver``.
        goal_yaw: the goal's direction in the odometry frame (rad), for the driver's
            heading limit; None: no limit.
        who: the name the warnings start with (``run``, ``smallobstacle-ros2``).
    """

    def __init__(self, hz: float, poses: PoseHistory, driver: GuardedDriver | None = None,
                 build: Callable[[GroundModel, int, int], GuardedDriver] | None = None,
                 goal_yaw: float | None = None, who: str = "run") -> None:
        if not (math.isfinite(hz) and hz > 0):
            raise InputError(f"control rate must be positive, got {hz}")
        if (driver is None) == (build is None):
            raise InputError("stream driver: give a driver or a way to build one, not both")
        self.period_ns = round(1e9 / hz)
        self.poses, self.driver, self.build = poses, driver, build
        self.goal_yaw, self.who = goal_yaw, who
        self.frames = self.steps = self.guarded = self.jumps = self.unposed = 0
        self.held: tuple[float, float] | None = None  # the last step's command
        self.step_ns: int | None = None  # the last step's stamp ...
        self.due_ns: int | None = None  # ... and the next one's due time

    def reset(self) -> None:
        """A new sequence: forget the poses, the memory, any recovery and the step times; a
        built driver is built again from the next posed frame (its mounting)."""
        self.poses.reset()
        if self.build is not None:
            self.driver = None
        else:
            self.driver.reset()
        self.held = self.step_ns = self.due_ns = None

    def pose(self, stamp_ns: int, x: float, y: float, yaw: float) -> bool:
        """Take ``base_link``'s pose at ``stamp_ns``; True when it jumped (the memory and
        the recovery are then cleared, with a warning)."""
        if not self.poses.add(stamp_ns, x, y, yaw):
            return False
        log.warning("%s: the odometry jumped (a reset?) at %.3f s: obstacle memory cleared",
                    self.who, stamp_ns * 1e-9)
        if self.driver is not None:
            self.driver.reset()
        self.jumps += 1
        return True

    def at(self, stamp_ns: int) -> Pose | None:
        """``base_link``'s pose nearest ``stamp_ns`` (within the history's age), or None."""
        return self.poses.at(stamp_ns)

    def command(self, frame: Frame, plan: Plan, road, ground: GroundModel | None,
                stamp_ns: int, pose: Pose | None) -> tuple[float, float] | None:
        """The ``(v m/s, w rad/s)`` the robot is given at this frame (``road`` ``(H, W)``
        the segmenter's binary road, ``ground`` the frame's model or None, ``pose``
        ``base_link``'s or None): a driver step when one is due, else the last step's
        command; None before a driver is built (no posed frame with a ground model yet)."""
        if self.driver is None:
            if pose is None or ground is None:
                return None
            self.driver = self.build(ground, frame.width, frame.height)
        self.frames += 1
        if not self._due(int(stamp_ns)):
            return self.held
        if pose is None:
            if self.unposed == 0:
                log.warning("%s: frame %s: no odometry pose within %.1f s of its stamp: "
                            "planning without the obstacle memory (counted)", self.who,
                            frame.name, self.poses.max_age_ns * 1e-9)
            self.unposed += 1
        else:
            pose = compose_pose(pose, camera_offset(frame))  # the frame under the camera
        heading = None
        if pose is not None and self.goal_yaw is not None:
            heading = math.remainder(pose[2] - self.goal_yaw, 2 * math.pi)
        guarded = self.driver.guarded
        self.held = self.driver.command(plan, pose, road, frame.depth, ground,
                                        stamp_ns * 1e-9, heading=heading)
        self.guarded += self.driver.guarded - guarded
        self.steps += 1
        return self.held

    def _due(self, stamp_ns: int) -> bool:
        """Whether a step is due at ``stamp_ns`` (module docstring); if so, it is taken."""
        early = EARLY_FRACTION * self.period_ns
        back = self.step_ns is not None and stamp_ns < self.step_ns
        if self.due_ns is not None and not back and stamp_ns < self.due_ns - early:
            return False
        due = stamp_ns if self.due_ns is None or back else self.due_ns
        self.due_ns = due + self.period_ns
        if self.due_ns - early <= stamp_ns:  # after a gap: on from this frame, no burst
            self.due_ns = stamp_ns + self.period_ns
        self.step_ns = stamp_ns
        return True

    def to_json(self) -> dict:
        return {"frames": self.frames, "steps": self.steps, "guarded": self.guarded,
                "jumps": self.jumps, "unposed": self.unposed}
