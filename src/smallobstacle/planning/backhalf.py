"""The back half of the paper on one road mask: morphology -> destination -> APF (Secs. 3.3-3.4).

``BackHalf(post_cfg, plan_cfg).run(raw_road, ground=None, obstacles=None)`` refines
stage 2's binary road image (closing a1, erosion a2, dilation a3; ``post_cfg.mode``
picks how the closing treats small obstacles, planning/morphology.py), sets the local
destination by the progressive scan (``plan_cfg.destination`` picks the
``"reachable"`` or the ``"paper"`` rule) and plans the APF path to it. When there
is no destination (the bottom row is already too narrow) or the APF finds no
collision-free path, the plan is ``"blocked"`` and carries the paper's recovery,
``rotate_deg = +-plan_cfg.rotate_deg`` towards the side with more road
(``planning.apf.plan_path`` hands a missing destination to ``apf.blocked_plan``).
With ``plan_cfg.fallback == "route"`` (ours) an APF plan that is not ``"reached"``
although there is a destination is replaced by the least-cost route towards it on
the inflated map when that gets nearer (``planning.route``; its time counts as
``"apf"``).

Each step is timed with ``time.perf_counter``; the timings are milliseconds.
"""

from __future__ import annotations

import time

import numpy as np

from smallobstacle.config import PlanningConfig, PostprocessConfig
from smallobstacle.frame import InputError
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.planning.apf import Plan, plan_path
from smallobstacle.planning.destination import local_destination
from smallobstacle.planning.morphology import refine_road
from smallobstacle.planning.route import with_fallback

STEPS = ("morphology", "destination", "apf", "total")


def validate_road(road: np.ndarray, what: str = "road mask") -> np.ndarray:
    """Return ``road`` if it is a non-empty 2-D ``uint8`` or ``bool`` array, else raise
    :class:`InputError` naming ``what`` and the problem."""
    if not isinstance(road, np.ndarray):
        raise InputError(f"{what}: expected a numpy array, got {type(road).__name__}")
    if road.ndim != 2:
        raise InputError(f"{what}: expected a 2-D (single-channel) mask, got shape {road.shape}")
    if road.size == 0:
        raise InputError(f"{what}: empty mask {road.shape}")
    if road.dtype not in (np.uint8, np.bool_):
        raise InputError(f"{what}: expected an 8-bit (uint8 or bool) mask, got {road.dtype}")
    return road


class BackHalf:
    """Morphology, local destination and APF on one binary road image, with timings."""

    def __init__(self, post_cfg: PostprocessConfig | None = None,
                 plan_cfg: PlanningConfig | None = None) -> None:
        self.post_cfg = post_cfg or PostprocessConfig()
        self.plan_cfg = plan_cfg or PlanningConfig()  # its values checked on construction

    def run(self, raw_road: np.ndarray, ground: GroundModel | None = None,
            obstacles: np.ndarray | None = None) -> tuple[Plan, np.ndarray, dict[str, float]]:
        """Plan on ``raw_road``: ``(H, W)`` ``uint8``/``bool``, nonzero = road.

        Returns ``(plan, refined_road, timings_ms)``: the :class:`~smallobstacle.planning.
        apf.Plan`, the refined ``(H, W)`` ``uint8`` road (1 = road) it was planned on,
        and ``{"morphology", "destination", "apf", "total"}`` in milliseconds.
        ``ground`` gives metric paths (``plan.path_m``) and the robot's width per row
        (and the closing's size per row in mode ``"ground"``); ``obstacles`` ``(H, W)``,
        nonzero where stage 2 said obstacle, is what mode ``"keep_obstacles"`` keeps.
        """
        validate_road(raw_road)
        cfg = self.plan_cfg
        t0 = time.perf_counter()
        road = refine_road(raw_road, self.post_cfg, ground, obstacles)
        t1 = time.perf_counter()
        destination = local_destination(road, cfg.alpha, cfg.destination)
        t2 = time.perf_counter()
        plan = plan_path(road, destination, cfg, ground)  # blocked_plan when None
        plan = with_fallback(plan, road, destination, cfg, ground)
        t3 = time.perf_counter()
        timings = {"morphology": (t1 - t0) * 1e3, "destination": (t2 - t1) * 1e3,
                   "apf": (t3 - t2) * 1e3, "total": (t3 - t0) * 1e3}
        return plan, road, timings
