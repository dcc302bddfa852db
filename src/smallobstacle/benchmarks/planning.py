"""``smallobstacle bench planning``: latency of the back half at 640x480, and its speedup.

Masks: ``samples.road_mask`` of the kinds ``corridor``, ``scattered`` and
``blocked`` (``MASKS_PER_KIND`` seeds each, cycled). Every run times
:class:`~smallobstacle.planning.backhalf.BackHalf` (morphology, destination, APF, total;
``time.perf_counter``) after a short warm-up; ``median_ms`` pools all runs of all
kinds (a third of them are ``blocked`` masks, whose APF step is nearly free),
``per_mask`` gives each kind's medians and plan statuses.

What is compared: the reference (``reference_median_ms``) does the same job on
the same masks with the literal implementations of ``planning/reference.py``,
the ones the test suite checks the fast path against (equal outputs):

* morphology: ``refine_road_reference``, closing a1, erosion a2 and dilation a3
  as square min/max filters, row by row and then column by column in Python
  (numpy on each row), against ``postprocess.refine_road`` (three OpenCV calls);
* destination: ``local_destination_reference``, the progressive scan row by row,
  pixel by pixel (for the ``reachable`` rule with ``scipy.ndimage.label``), against
  ``planning.destination.local_destination`` (one flood fill, one erosion);
* APF: ``plan_path_reference``, Eqs. 13-15 step by step with a Python loop over
  the obstacles, each one's nearest pixel by ``argmin`` over all its pixels, and
  the footprint sliced out of the road image at every sample, against
  ``planning.apf.plan_path`` (boundary pixels, one ``reduceat`` per step, an
  inflated map per plan).

The route the configured planner falls back on when the APF fails
(``planning.fallback: route``, ``planning/route.py``) is one scikit-image search with
no literal twin: both sides call the same :func:`~smallobstacle.planning.route.
with_fallback` on their own refined map, APF plan and destination.

It runs ``--reference-runs`` times per kind, and its plans (destination, status,
path within 1e-6 px) are checked against the fast path's (``reference_agrees``).
``speedup_vs_reference`` = reference total median / fast total median, for the
configured destination rule; ``speedup_per_step`` the same ratio for each step's
median; ``speedup_paper_rule`` the total ratio with the paper's rule on both sides.

``metric`` repeats the configured rule's timings and reference check with the
robot's ``robot_width_m`` square on the ground (``GROUND``: fx = fy = 525 px at
640x480, camera 1.2 m high, pitched 15 deg down; ``plan_path_reference`` takes the
same ground model), as the pipeline plans on frames with a known mounting:
``median_ms``, ``reference_median_ms``, ``speedup_vs_reference`` (total medians),
``reference_agrees`` and ``statuses`` (plan statuses of the timed runs, all kinds).
The footprint is then 0.5 m wide at the bottom row (153 px), wider than the road
at the start of most sample masks, so many of these plans are ``blocked`` at once.
``route`` times the route fallback alone (``planning/route.py``) where it runs: on
``ROUTE_SEEDS`` seeds of every ``samples`` kind, image-plane and metric footprint, each
mask on which the APF does not reach a destination it has and the robot's footprint is
free at the start (so the route searches). ``median_ms`` / ``p90_ms`` at
the configured ``route_cell_px`` and at full resolution (``route_cell_px: 1``), and
``status_agreement``: the share of those masks on which the two plans' statuses
(reached / blocked / oscillating) are the same.
``demo`` (with ``--demo DIR``, a ``smallobstacle demo --out DIR`` folder): the back half
of the config on the demo's own frames, the network's stage-2 output and the true
labels (``DIR/masks``), each with its frame's camera model (the metric footprint):
``median_ms`` per step and ``statuses`` per source over ``--demo-runs`` passes, planned
as the config plans (``planned_at``: ``planning.plan_width_px``, 320 wide in the
compact config), and in ``full_resolution`` the same at the frames' own resolution.
Everything above ``demo`` times the algorithms against their literal twins at 640x480
itself (``plan_width_px: null``), where the reference is defined.
Timings are wall-clock on whatever else the machine is running:
``load_average_1min`` says how busy it was.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from smallobstacle.benchmarks.machine import cpu_info
from smallobstacle.commands._common import add_config_argument
from smallobstacle.config import load_config, planning_config, postprocess_config

KINDS = ("corridor", "scattered", "blocked")
MASKS_PER_KIND = 4
WIDTH, HEIGHT = 640, 480
WARMUP = 5
ROUTE_SEEDS = 40  # seeds per samples kind for the route block


def _ground():
    """The ground model of the ``metric`` block (module docstring)."""
    from smallobstacle.frame import CameraIntrinsics
    from smallobstacle.geometry.ground import GroundModel

    return GroundModel(CameraIntrinsics(525.0, 525.0, 319.5, 239.5), 1.2, 15.0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=200,
                        help="timed runs per mask kind (default 200)")
    parser.add_argument("--reference-runs", type=int, default=10,
                        help="timed runs of the reference per mask kind (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="first seed of the masks")
    parser.add_argument("--demo", default=None, metavar="DIR",
                        help="also time the back half on a `smallobstacle demo --out DIR` "
                             "folder's frames (network output and true labels, metric)")
    parser.add_argument("--demo-runs", type=int, default=20,
                        help="passes over the demo frames (default 20)")
    add_config_argument(parser)


def _median(values) -> float:
    return round(float(np.median(values)), 4)


def _reference_back_half(raw: np.ndarray, post_cfg, plan_cfg, ground=None):
    """One run of the literal references; returns (plan, timings_ms per step)."""
    from smallobstacle.planning.reference import (
        local_destination_reference,
        plan_path_reference,
        refine_road_reference,
    )
    from smallobstacle.planning.route import with_fallback

    t0 = time.perf_counter()
    road = refine_road_reference(raw, post_cfg)
    t1 = time.perf_counter()
    destination = local_destination_reference(road, plan_cfg.alpha, plan_cfg.destination)
    t2 = time.perf_counter()
    plan = with_fallback(plan_path_reference(road, destination, plan_cfg, ground), road,
                         destination, plan_cfg, ground)
    t3 = time.perf_counter()
    return plan, {"morphology": (t1 - t0) * 1e3, "destination": (t2 - t1) * 1e3,
                  "apf": (t3 - t2) * 1e3, "total": (t3 - t0) * 1e3}


def _same_plan(a, b) -> bool:
    return (a.status == b.status and a.destination == b.destination
            and a.path_px.shape == b.path_px.shape
            and bool(np.allclose(a.path_px, b.path_px, rtol=0, atol=1e-6)))


def _demo_masks(folder: str) -> list[tuple[dict, dict[str, np.ndarray]]]:
    """Each demo frame's camera (``meta.json``) and stage-2 classes per source."""
    import json
    from pathlib import Path

    import cv2

    from smallobstacle.frame import InputError

    masks = Path(folder) / "masks"
    try:
        cameras = json.loads((masks / "meta.json").read_text())["frames"]
    except (OSError, ValueError, KeyError, TypeError):
        raise InputError(f"--demo {folder}: no masks/meta.json (write the folder with "
                         "smallobstacle demo --out DIR)") from None
    frames = []
    for k, camera in enumerate(cameras):
        classes = {}
        for source, prefix in (("network", "stage2"), ("ground_truth", "true")):
            path = masks / f"{prefix}_{k:06d}.png"
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if image is None or image.ndim != 2:
                raise InputError(f"--demo {folder}: {path.name} is missing or not a class map")
            classes[source] = image
        frames.append((camera, classes))
    return frames


def _demo_block(folder: str, post_cfg, plan_cfg, runs: int) -> dict:
    """The ``demo`` block of the report (module docstring)."""
    from dataclasses import replace

    from smallobstacle.frame import CameraIntrinsics
    from smallobstacle.geometry.ground import GroundModel
    from smallobstacle.labels import OBSTACLE, ROAD
    from smallobstacle.planning.backhalf import STEPS, BackHalf, plan_shape

    frames = _demo_masks(folder)

    def timed(back_half: BackHalf) -> dict:
        out = {}
        for source in ("network", "ground_truth"):
            timings, statuses = [], {}
            for i in range(WARMUP + runs):
                for camera, classes in frames:
                    ground = None if camera.get("camera_height_m") is None else GroundModel(
                        CameraIntrinsics.from_dict(camera["intrinsics"]),
                        float(camera["camera_height_m"]), float(camera["camera_pitch_deg"]))
                    c = classes[source]
                    plan, _, t = back_half.run((c == ROAD).view(np.uint8), ground, c == OBSTACLE)
                    if i >= WARMUP:
                        timings.append(t)
                        statuses[plan.status] = statuses.get(plan.status, 0) + 1
            out[source] = {"median_ms": {step: _median([t[step] for t in timings])
                                         for step in STEPS},
                           "p90_total_ms": round(float(np.percentile(
                               [t["total"] for t in timings], 90)), 4),
                           "statuses": dict(sorted(statuses.items()))}
        return out

    shape = frames[0][1]["network"].shape
    planned = plan_shape(shape, plan_cfg.plan_width_px)
    block = {"folder": str(folder), "frames": len(frames), "runs": runs,
             "morphology_mode": post_cfg.mode, "resolution": [shape[1], shape[0]],
             "planned_at": [planned[1], planned[0]], **timed(BackHalf(post_cfg, plan_cfg))}
    if planned != shape:
        block["full_resolution"] = timed(BackHalf(post_cfg, replace(plan_cfg,
                                                                     plan_width_px=None)))
    return block


def _route_block(post_cfg, plan_cfg, ground, seed: int) -> dict:
    """The ``route`` block of the report (module docstring)."""
    from dataclasses import replace

    from smallobstacle.planning.apf import footprint_half_sides, plan_path
    from smallobstacle.planning.destination import local_destination
    from smallobstacle.planning.morphology import refine_road
    from smallobstacle.planning.route import robot_collides, route_plan
    from smallobstacle.planning.samples import KINDS as ALL_KINDS
    from smallobstacle.planning.samples import road_mask

    full = replace(plan_cfg, route_cell_px=1)
    times: dict[str, list[float]] = {"configured": [], "full_resolution": []}
    same = []
    for kind in ALL_KINDS:
        for i in range(ROUTE_SEEDS):
            road = refine_road(road_mask(kind, WIDTH, HEIGHT, seed + i), post_cfg)
            destination = local_destination(road, plan_cfg.alpha, plan_cfg.destination)
            for g in (None, ground):
                if destination is None:
                    continue
                apf = plan_path(road, destination, plan_cfg, g)
                if apf.status == "reached" or robot_collides(
                        road, *footprint_half_sides(road.shape, plan_cfg, g)):
                    continue  # no search: the route returns at once
                statuses = []
                for name, pcfg in (("configured", plan_cfg), ("full_resolution", full)):
                    t = time.perf_counter()
                    plan = route_plan(road, destination, pcfg, g, apf) or apf
                    times[name].append((time.perf_counter() - t) * 1e3)
                    statuses.append(plan.status)
                same.append(statuses[0] == statuses[1])
    return {"route_cell_px": plan_cfg.route_cell_px, "masks": len(same),
            **{name: {"median_ms": _median(v), "p90_ms": round(float(np.percentile(v, 90)), 4)}
               for name, v in times.items() if v},
            "status_agreement": round(float(np.mean(same)), 4) if same else None}


def run(args: argparse.Namespace) -> dict:
    from dataclasses import replace

    from tqdm import tqdm

    from smallobstacle.frame import InputError
    from smallobstacle.planning.backhalf import STEPS, BackHalf
    from smallobstacle.planning.samples import road_mask

    if args.runs < 1 or args.reference_runs < 1 or args.demo_runs < 1:
        raise InputError("--runs, --reference-runs and --demo-runs must be at least 1")
    if args.demo is not None:
        _demo_masks(args.demo)  # a bad folder fails before any timing
    cfg = load_config(args.config)
    post_cfg, configured = postprocess_config(cfg), planning_config(cfg)
    plan_cfg = replace(configured, plan_width_px=None)  # the algorithms, at 640x480
    paper_cfg = replace(plan_cfg, destination="paper")
    masks = {kind: [road_mask(kind, WIDTH, HEIGHT, args.seed + i) for i in range(MASKS_PER_KIND)]
             for kind in KINDS}
    total_steps = len(KINDS) * (3 * (args.runs + WARMUP) + 3 * args.reference_runs)
    progress = tqdm(total=total_steps, desc="bench planning", unit="run", leave=False)

    timings = {rule: {kind: [] for kind in KINDS} for rule in ("configured", "paper")}
    statuses = {kind: {} for kind in KINDS}
    reference = {rule: {kind: [] for kind in KINDS} for rule in ("configured", "paper")}
    agrees = True
    for rule, pcfg in (("configured", plan_cfg), ("paper", paper_cfg)):
        back_half = BackHalf(post_cfg, pcfg)
        for kind in KINDS:
            for i in range(WARMUP + args.runs):
                plan, _, t = back_half.run(masks[kind][i % MASKS_PER_KIND])
                progress.update()
                if i >= WARMUP:
                    timings[rule][kind].append(t)
                    if rule == "configured":
                        statuses[kind][plan.status] = statuses[kind].get(plan.status, 0) + 1
            for i in range(args.reference_runs):
                raw = masks[kind][i % MASKS_PER_KIND]
                plan, t = _reference_back_half(raw, post_cfg, pcfg)
                agrees &= _same_plan(plan, back_half.run(raw)[0])
                reference[rule][kind].append(t)
                progress.update()
    ground = _ground()
    metric, metric_ref, metric_statuses = [], [], {}
    metric_agrees = True
    back_half = BackHalf(post_cfg, plan_cfg)
    for kind in KINDS:
        for i in range(WARMUP + args.runs):
            plan, _, t = back_half.run(masks[kind][i % MASKS_PER_KIND], ground)
            progress.update()
            if i >= WARMUP:
                metric.append(t)
                metric_statuses[plan.status] = metric_statuses.get(plan.status, 0) + 1
        for i in range(args.reference_runs):
            raw = masks[kind][i % MASKS_PER_KIND]
            plan, t = _reference_back_half(raw, post_cfg, plan_cfg, ground)
            metric_agrees &= _same_plan(plan, back_half.run(raw, ground)[0])
            metric_ref.append(t)
            progress.update()
    route = _route_block(post_cfg, plan_cfg, ground, args.seed)
    demo = None if args.demo is None else _demo_block(args.demo, post_cfg, configured,
                                                      args.demo_runs)
    progress.close()

    def medians(runs: list[dict]) -> dict:
        return {step: _median([t[step] for t in runs]) for step in STEPS}

    def pooled(runs: dict) -> dict:
        return {rule: medians([t for kind in KINDS for t in runs[rule][kind]]) for rule in runs}

    fast, ref = pooled(timings), pooled(reference)
    median_ms = fast["configured"]
    return {
        "resolution": [WIDTH, HEIGHT],
        "runs": args.runs * len(KINDS),
        "median_ms": median_ms,
        "reference_median_ms": ref["configured"],
        "speedup_vs_reference": round(ref["configured"]["total"] / median_ms["total"], 1),
        "destination_rule": plan_cfg.destination,
        "speedup_paper_rule": round(ref["paper"]["total"] / fast["paper"]["total"], 1),
        "speedup_per_step": {step: round(ref["configured"][step] / median_ms[step], 1)
                             for step in STEPS[:-1]},
        "reference_runs": args.reference_runs * len(KINDS),
        "reference_agrees": bool(agrees),
        "per_mask": {kind: {"median_ms": medians(timings["configured"][kind]),
                            "reference_median_ms": medians(reference["configured"][kind]),
                            "statuses": statuses[kind]} for kind in KINDS},
        "metric": {"median_ms": medians(metric), "reference_median_ms": medians(metric_ref),
                   "speedup_vs_reference": round(medians(metric_ref)["total"]
                                                 / medians(metric)["total"], 1),
                   "reference_agrees": bool(metric_agrees),
                   "statuses": dict(sorted(metric_statuses.items()))},
        "route": route,
        **({} if demo is None else {"demo": demo}),
        "config": cfg.get("name"),
        "cpu": cpu_info(),
        "cpu_count": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 2),
    }
