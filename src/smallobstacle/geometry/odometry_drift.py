"""Camera poses perturbed as a wheel odometry drifts: what the motion flow meets on a robot.

A dataset's or the simulator's poses are exact; a robot's odometry is not. The model
(issue 35), per sequence, systematic as a wheel radius or wheel base that is a little off:

* a **scale error**: every step's translation is ``1 + s`` times the true one, ``s =
  ±scale`` (1 % by default, the sign drawn per sequence);
* a **heading drift**: every step turns ``r`` times the distance driven more than it did
  about the world's vertical axis (z up, as the simulated world's), ``r = ±deg_per_m``
  (0.5° per metre by default, the sign drawn per sequence).

The first pose of a sequence is kept; pose ``k`` is the perturbed pose ``k - 1`` times the
perturbed step (``inv(T_{k-1}) T_k`` of the true poses, its translation scaled and its
rotation turned about the vertical seen from camera ``k - 1``). What the flow reads is the
step, so the error it meets is 1 % of a frame's motion plus ``r`` times its length, the
same on every frame: the accumulated drift of the absolute pose does not enter.
"""

from __future__ import annotations

import copy

import numpy as np
from scipy.spatial.transform import Rotation

from smallobstacle.frame import Frame, InputError

UP = np.array([0.0, 0.0, 1.0])     # the world's vertical (the simulated world's z)


def parse_drift(text: str) -> tuple[float, float]:
    """``"SCALE,DEG_PER_M"`` (e.g. ``"0.01,0.5"``) → ``(scale, deg_per_m)``, each >= 0."""
    try:
        scale, rate = (float(v) for v in str(text).split(","))
    except ValueError:
        raise InputError(f"odometry drift {text!r}: expected SCALE,DEG_PER_M, e.g. "
                         "0.01,0.5 (1 % of the distance, 0.5 degrees per metre)") from None
    if not (0 <= scale < 1 and 0 <= rate < 90):
        raise InputError(f"odometry drift {text!r}: expected 0 <= SCALE < 1 and "
                         "0 <= DEG_PER_M < 90")
    return scale, rate


class OdometryDrift:
    """Perturbs each sequence's camera poses (module docstring); ``reset()`` at a
    sequence's start draws its signs (seeded: the same signs for the same ``seed``)."""

    def __init__(self, scale: float = 0.01, deg_per_m: float = 0.5, seed: int = 0) -> None:
        self.scale, self.deg_per_m = float(scale), float(deg_per_m)
        self.rng = np.random.default_rng(seed)
        self.reset()

    def reset(self) -> None:
        signs = self.rng.choice((-1.0, 1.0), size=2)
        self.s = signs[0] * self.scale
        self.rate = np.deg2rad(signs[1] * self.deg_per_m)
        self._true: np.ndarray | None = None
        self._drifted: np.ndarray | None = None

    def perturb(self, pose: np.ndarray) -> np.ndarray:
        """The drifted pose of the next frame whose true pose is ``pose`` ``(4, 4)``."""
        pose = np.asarray(pose, np.float64)
        if self._true is None:
            out = pose.copy()
        else:
            step = np.linalg.inv(self._true) @ pose
            length = float(np.linalg.norm(step[:3, 3]))
            up = self._true[:3, :3].T @ UP                      # the vertical in camera k-1
            turn = Rotation.from_rotvec(self.rate * length * up).as_matrix()
            drifted = np.eye(4)
            drifted[:3, :3] = turn @ step[:3, :3]
            drifted[:3, 3] = (1.0 + self.s) * step[:3, 3]
            out = self._drifted @ drifted
        self._true, self._drifted = pose, out
        return out

    def frame(self, frame: Frame, starts: bool) -> Frame:
        """``frame`` with its pose drifted (``starts``: a new sequence); a frame without a
        pose passes unchanged."""
        if starts:
            self.reset()
        if frame.pose is None:
            return frame
        out = copy.copy(frame)                # the images shared, not copied
        out.pose = self.perturb(frame.pose)
        return out
