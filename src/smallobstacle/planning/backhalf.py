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

**Planning resolution** (ours; ``plan_cfg.plan_width_px``, 320 by default, ``None``
in the paper's config): a road image wider than that is planned at that width (height
in proportion, :func:`plan_shape`). The network sees 320x240 (stage 1) and the
simulated closed loop plans at 320x240 already; at 640x480 the same plan costs about
twice as long (the APF's steps are as many, over twice the boundary points, and the
morphology and scan see four times the pixels). The shrinking never loses an obstacle:
a planning pixel is road only when every camera pixel it covers is road
(``cv2.resize`` with ``INTER_AREA`` of the non-road image, any share counts), and one
that covers any obstacle pixel is obstacle. The ground model is the same camera's
(:meth:`CameraIntrinsics.scaled`), so the footprint and ``path_m`` are the same metres;
``path_px`` and the destination come back in the input's pixels (pixel centres mapped
as ``(p + 0.5) / s - 0.5``), the refined road is enlarged back (nearest), so callers
see the input's shape. Both resizings count as morphology time. The configs' pixel
values count the input's pixels and are scaled with it: ``step_px`` (times ``s``: a
plan keeps its metric step and its Hausdorff distance to the true route; 8 px steps at
320 wide, twice the metres, raised the median on ``sim-indoor-test`` from 0.24 to
0.32 m, docs/results.md) and ``postprocess.keep_min_area_px`` (times ``s^2``, rounded:
25 px kept at 320 wide would drop obstacles of up to 100 camera pixels, and the share
of true obstacles kept off the road outdoors fell from 94.0 to 92.7 %). Only
``route_cell_px`` is a cell of the planning image itself (the route's search grid).

Each step is timed with ``time.perf_counter``; the timings are milliseconds.
"""

from __future__ import annotations

import dataclasses
import time

import cv2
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


def plan_shape(shape: tuple[int, int], plan_width_px: int | None) -> tuple[int, int]:
    """The ``(h, w)`` the back half plans an ``(H, W)`` road image at: ``shape`` itself
    unless ``W > plan_width_px``, then ``(max(1, round(H * s)), plan_width_px)`` with
    ``s = plan_width_px / W``."""
    height, width = shape
    if plan_width_px is None or width <= plan_width_px:
        return height, width
    return max(1, round(height * plan_width_px / width)), plan_width_px


def _any_share(mask: np.ndarray, shape: tuple[int, int], op: int = cv2.CMP_NE
               ) -> np.ndarray:
    """``(h, w)`` bool: the pixels of ``mask`` (``(H, W)`` ``uint8`` or ``bool``, nonzero =
    set) resized to ``shape`` that cover any set pixel (area resampling of the 0/255
    image); with ``op=cv2.CMP_EQ``, those that cover any unset pixel."""
    full = cv2.compare(mask.view(np.uint8), 0, op)  # 255 where counted
    return cv2.resize(full, shape[::-1], interpolation=cv2.INTER_AREA) > 0


def _enlarged(road: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``road`` (``(h, w)`` ``uint8``) resized to ``shape`` by nearest neighbours, as
    ``cv2.resize(..., INTER_NEAREST)``; twice the size each way (the pipeline's 640x480
    planned at 320x240) as two repeats, a fifth of its time: each byte doubled as a
    ``uint16`` of two equal bytes, then each row."""
    h, w = road.shape
    if shape == (2 * h, 2 * w):
        return np.repeat(road.astype(np.uint16) * 257, 2, axis=0).view(np.uint8)
    return cv2.resize(road, shape[::-1], interpolation=cv2.INTER_NEAREST)


def _in_input_pixels(plan: Plan, sy: float, sx: float) -> Plan:
    """``plan`` (made on an image resized by ``(sy, sx)``) with ``path_px`` and the
    destination in the input image's pixels."""
    path = (plan.path_px + 0.5) / np.array([sy, sx]) - 0.5
    dest = plan.destination
    if dest is not None:
        dest = (round((dest[0] + 0.5) / sy - 0.5), round((dest[1] + 0.5) / sx - 0.5))
    return dataclasses.replace(plan, path_px=path, destination=dest)


class BackHalf:
    """Morphology, local destination and APF on one binary road image, with timings."""

    def __init__(self, post_cfg: PostprocessConfig | None = None,
                 plan_cfg: PlanningConfig | None = None) -> None:
        self.post_cfg = post_cfg or PostprocessConfig()
        self.plan_cfg = plan_cfg or PlanningConfig()  # its values checked on construction
        self._resized: dict[tuple[float, float], tuple[PostprocessConfig, PlanningConfig]] = {}

    def _scaled(self, sy: float, sx: float) -> tuple[PostprocessConfig, PlanningConfig]:
        """``(post_cfg, plan_cfg)`` with ``keep_min_area_px`` and ``step_px`` in the pixels
        of an image resized by ``(sy, sx)`` (module docstring; kept, as the planner's
        tables are cached per config)."""
        if (sy, sx) not in self._resized:
            post, plan = self.post_cfg, self.plan_cfg
            self._resized[sy, sx] = (
                dataclasses.replace(post, keep_min_area_px=round(post.keep_min_area_px * sx * sy)),
                dataclasses.replace(plan, step_px=plan.step_px * sx))
        return self._resized[sy, sx]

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
        post_cfg, cfg = self.post_cfg, self.plan_cfg
        t0 = time.perf_counter()
        full = raw_road.shape
        shape = plan_shape(full, cfg.plan_width_px)
        resized = shape != full
        if resized:  # module docstring: no obstacle pixel is lost
            sy, sx = shape[0] / full[0], shape[1] / full[1]
            raw_road = ~_any_share(raw_road, shape, cv2.CMP_EQ)
            obstacles = None if obstacles is None else _any_share(obstacles, shape)
            ground = None if ground is None else dataclasses.replace(
                ground, intrinsics=ground.intrinsics.scaled(sx, sy))
            post_cfg, cfg = self._scaled(sy, sx)
        road = refine_road(raw_road, post_cfg, ground, obstacles)
        t1 = time.perf_counter()
        destination = local_destination(road, cfg.alpha, cfg.destination)
        t2 = time.perf_counter()
        plan = plan_path(road, destination, cfg, ground)  # blocked_plan when None
        plan = with_fallback(plan, road, destination, cfg, ground)
        t3 = time.perf_counter()
        if resized:
            plan = _in_input_pixels(plan, sy, sx)
            road = _enlarged(road, full)
        t4 = time.perf_counter()
        timings = {"morphology": (t1 - t0 + t4 - t3) * 1e3, "destination": (t2 - t1) * 1e3,
                   "apf": (t3 - t2) * 1e3, "total": (t4 - t0) * 1e3}
        return plan, road, timings
