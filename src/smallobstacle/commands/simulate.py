"""``smallobstacle simulate``: closed-loop episodes in the simulated world, per perception mode.

Each episode (:mod:`smallobstacle.sim.episode`) puts the robot, camera 1.2 m up, at the
start of a corridor (indoor) or sidewalk (outdoor) with 3-10 small obstacles and flat
distractors and a goal line 10-20 m ahead; each step renders RGB-D through the sensor
model (with motion blur unless ``--no-blur``), runs the pipeline, drives the plan's first
steps with a unicycle (:mod:`smallobstacle.sim.drive`) and checks the robot's footprint
against the true geometry. Episode ``i`` uses seed ``--seed + i``, the same for every
mode, so the modes drive the same episodes.

Perception modes (``--perception``, comma-separated):

* ``oracle``: the true labels (:class:`~smallobstacle.segmenters.ground_truth.
  GroundTruthSegmenter`), the planner's own ceiling;
* ``range``: the range-only baseline (:class:`~smallobstacle.segmenters.range.
  RangeSegmenter`);
* ``ours``: the two-stage network (``--model FILE``, default the shipped model; or
  ``--config C --weights W``);
* ``fused``: the network's obstacles united with the range detector's confident ones
  within the sensor's reliable range (:mod:`smallobstacle.segmenters.fused`; the range
  is where three sigma of the scenario's depth noise stay under 5 cm).

Prints a markdown table (one row per scenario and mode) and, with ``--json``, one JSON
object last. ``--out DIR`` writes ``episodes.jsonl`` (every episode with its trajectory),
``summary.json`` and ``config.yaml``; ``--video PATH`` writes the first episode of each
scenario and mode as an MP4 with the overlay (``PATH`` itself when there is one of them,
else ``PATH`` with ``_SCENARIO_MODE`` before the suffix).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from smallobstacle.commands._common import (
    add_network_arguments,
    check_device,
    emit,
    network_config,
    network_segmenter,
    output_dir,
)
from smallobstacle.frame import InputError

MIN_HEIGHT_M = 0.05  # the fused rule's confident obstacles stand this high (and the noise)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="indoor,outdoor", metavar="indoor|outdoor",
                        help="scenario(s), comma-separated (default: indoor,outdoor)")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per scenario")
    parser.add_argument("--perception", default="oracle,range,ours,fused",
                        metavar="ours|range|fused|oracle",
                        help="perception mode(s), comma-separated (default: all four)")
    add_network_arguments(parser)  # the network of ours and fused; --config: the back half too
    parser.add_argument("--backend", choices=("torch", "onnxruntime"), default="torch")
    parser.add_argument("--device", default="cpu", help="torch device for the network")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument("--size", default="320x240", metavar="WxH",
                        help="rendered image size (default: 320x240, the compact network's)")
    parser.add_argument("--blur", action=argparse.BooleanOptionalAction, default=True,
                        help="render motion blur at the robot's speed (default: on)")
    parser.add_argument("--partial", choices=("follow", "turn"), default="follow",
                        help="plans not reached: follow their free steps when they reach "
                             "far enough (default), or always turn (the paper's rule)")
    parser.add_argument("--heading-limit-deg", type=float, default=90.0,
                        help="recovery turns reverse rather than face further than this from "
                             "the goal's direction (default: 90; 0: no limit)")
    parser.add_argument("--goal-m", default="10,20", metavar="LO,HI",
                        help="goal distance range in metres (default: 10,20)")
    parser.add_argument("--obstacles", default="3,10", metavar="LO,HI",
                        help="small obstacles per episode (default: 3,10)")
    parser.add_argument("--video", default=None, metavar="PATH",
                        help="MP4 of the first episode (per scenario and mode) with the overlay")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="write episodes.jsonl, summary.json and config.yaml here")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


def _choices(text: str, allowed: tuple[str, ...], what: str) -> list[str]:
    names = [t.strip() for t in str(text).split(",") if t.strip()]
    bad = [n for n in names if n not in allowed]
    if bad or not names:
        raise InputError(f"unknown {what} {(bad or [text])[0]!r} (expected one or more of "
                         f"{', '.join(allowed)}, comma-separated)")
    return list(dict.fromkeys(names))


def _pair(text: str, kind, flag: str) -> tuple:
    try:
        values = [kind(t) for t in str(text).split(",")]
    except ValueError:
        raise InputError(f"{flag} {text!r}: expected LO,HI (or one value)") from None
    if len(values) not in (1, 2):
        raise InputError(f"{flag} {text!r}: expected LO,HI (or one value)")
    return (values[0], values[-1])


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise InputError(f"--size {text!r}: expected WxH, e.g. 320x240") from None
    if not (32 <= w <= 1280 and 24 <= h <= 960):
        raise InputError(f"--size {text!r}: outside 32x24 .. 1280x960")
    return w, h


def episode_config(args: argparse.Namespace):
    """The :class:`~smallobstacle.sim.episode.EpisodeConfig` the arguments name."""
    from smallobstacle.sim.episode import EpisodeConfig

    width, height = _size(args.size)
    if not args.heading_limit_deg >= 0:
        raise InputError(f"--heading-limit-deg must be >= 0, got {args.heading_limit_deg}")
    return EpisodeConfig(width=width, height=height, blur=args.blur, partial=args.partial,
                         heading_limit_deg=args.heading_limit_deg or None,
                         goal_m=_pair(args.goal_m, float, "--goal-m"),
                         obstacles=_pair(args.obstacles, int, "--obstacles"))


def _segmenter(mode: str, seed: int, network, reliable_m: float):
    """A fresh segmenter of ``mode`` for one episode (the network itself is reused)."""
    from smallobstacle.ground_plane import GroundPlaneTracker
    from smallobstacle.segmenters.fused import FusedSegmenter
    from smallobstacle.segmenters.ground_truth import GroundTruthSegmenter
    from smallobstacle.segmenters.range import RangeSegmenter

    if mode == "oracle":
        return GroundTruthSegmenter()
    geometric = RangeSegmenter(tracker=GroundPlaneTracker(rng=seed))
    if mode == "range":
        return geometric
    if mode == "ours":
        return network
    return FusedSegmenter(network, geometric, reliable_range_m=reliable_m,
                          min_height_m=MIN_HEIGHT_M)


def _video_path(path: str, scenario: str, mode: str, single: bool) -> Path:
    p = Path(path)
    return p if single else p.with_name(f"{p.stem}_{scenario}_{mode}{p.suffix or '.mp4'}")


def overlay(frame, result, plan, state, mode: str) -> np.ndarray:
    """One video frame: the paper's overlay (road contour, obstacles, path, status) and a
    line with the mode, the time and the distance along the route."""
    import cv2

    from smallobstacle.viz import draw_overlay

    road = result.refined_road if result is not None else np.zeros(frame.depth.shape, np.uint8)
    image = draw_overlay(frame.rgb, road, plan)
    text = f"{mode}  t {frame.timestamp:4.1f} s  x {state[0]:4.1f} m"
    scale = max(0.35, frame.width / 900)
    cv2.putText(image, text, (4, frame.height - 6), cv2.FONT_HERSHEY_SIMPLEX, scale,
                (255, 255, 255), 1, cv2.LINE_AA)
    return image


def _targets(summaries: dict) -> dict:
    """The issue's targets where the modes they compare were run (None where not)."""
    out = {}
    for scenario, modes in summaries.items():
        ours, fused, rng = modes.get("ours"), modes.get("fused"), modes.get("range")
        small_gap = None
        if ours and rng and ours["small_only_success_rate"] is not None \
                and rng["small_only_success_rate"] is not None:
            small_gap = 100.0 * (ours["small_only_success_rate"] - rng["small_only_success_rate"])
        out[scenario] = {
            "ours_success_ge_95": None if not ours else ours["success_rate"] >= 0.95,
            "fused_ge_ours": (None if not (ours and fused)
                              else fused["success_rate"] >= ours["success_rate"]),
            "small_only_ours_minus_range_pp": small_gap,
            "hits_ge_10cm": {m: s["collisions_by_kind"].get("obstacle>=10cm", 0)
                             for m, s in modes.items()},
        }
    return out


def run(args: argparse.Namespace) -> int:
    from smallobstacle.config import planning_config, postprocess_config
    from smallobstacle.pipeline import Pipeline
    from smallobstacle.planning.backhalf import BackHalf
    from smallobstacle.segmenters.fused import reliable_range_m
    from smallobstacle.sim.episode import (
        PERCEPTIONS,
        SCENARIOS,
        format_table,
        make_episode,
        run_episode,
        summarize,
    )
    from smallobstacle.sim.sensor import DepthSensor
    from smallobstacle.viz import VideoWriter

    scenarios = _choices(args.scenario, SCENARIOS, "scenario")
    modes = _choices(args.perception, PERCEPTIONS, "perception mode")
    if args.episodes < 1:
        raise InputError(f"--episodes must be at least 1, got {args.episodes}")
    if args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    episode_cfg = episode_config(args)
    network = None
    if {"ours", "fused"} & set(modes):
        network = network_segmenter(args, backend=args.backend,
                                    device=check_device(args.device))
    # One back half for every mode: the network's config (a model file carries its own).
    cfg = getattr(network, "config", None) or network_config(args)
    back_half = BackHalf(postprocess_config(cfg), planning_config(cfg))
    out = output_dir(args.out, cfg) if args.out else None
    order = sorted(modes, key=lambda m: m != "oracle")  # the oracle first: path ratios
    summaries: dict[str, dict[str, dict]] = {}
    rows, videos, records = [], [], []
    for scenario in scenarios:
        camera = episode_cfg.camera(scenario)
        sensor = DepthSensor.for_scenario(scenario, camera.intrinsics.fx)
        reliable = reliable_range_m(sensor.sigma, MIN_HEIGHT_M, sensor.max_range_m)
        specs = [make_episode(scenario, args.seed + i, episode_cfg)
                 for i in tqdm(range(args.episodes), desc=f"{scenario} setup", leave=False)]
        oracle = {}
        summaries[scenario] = {}
        for mode in order:
            results = []
            for i, spec in enumerate(tqdm(specs, desc=f"{scenario} {mode}", unit="episode",
                                          leave=False)):
                pipeline = Pipeline(_segmenter(mode, spec.seed, network, reliable), back_half)
                video, hook = None, None
                if args.video and i == 0:
                    path = _video_path(args.video, scenario, mode,
                                       len(scenarios) * len(modes) == 1)
                    video = VideoWriter(path, fps=episode_cfg.control_hz)
                    videos.append(str(path))

                    def hook(frame, result, plan, state, video=video, mode=mode):
                        video.write(overlay(frame, result, plan, state, mode))
                try:
                    result = run_episode(spec, pipeline, mode, episode_cfg, on_step=hook)
                finally:
                    if video is not None:
                        video.close()
                results.append(result)
                records.append(result.to_json())
            if mode == "oracle":
                oracle = {(r.scenario, r.seed): r for r in results}
            summaries[scenario][mode] = summarize(results, oracle or None)
        rows += [(scenario, m, summaries[scenario][m]) for m in modes]
    table = format_table(rows)
    print(table)
    report = {"scenarios": scenarios, "perception": modes, "episodes": args.episodes,
              "seed": args.seed, "size": list(_size(args.size)), "blur": args.blur,
              "partial": args.partial, "heading_limit_deg": args.heading_limit_deg,
              "config": cfg.get("name"),
              "model": getattr(network, "model_sha256", None), "summary": summaries,
              "targets": _targets(summaries), "videos": videos,
              "out": None if out is None else str(out)}
    if out is not None:
        with open(out / "episodes.jsonl", "w") as f:
            f.writelines(json.dumps(r) + "\n" for r in records)
        (out / "summary.json").write_text(json.dumps({**report, "table": table}, indent=1))
    if args.json:
        emit(report, True)
    return 0
