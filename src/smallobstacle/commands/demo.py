"""``smallobstacle demo``: the main job on the shipped default, with overlays, video and metrics.

A walk through a simulated world (:mod:`smallobstacle.sim`, the test split, so
meshes and floors the training split never shows) goes frame by frame through the
:class:`~smallobstacle.pipeline.Pipeline`: the shipped two-stage network (or ``--model``)
and the back half (morphology, local destination, APF). ``--segmenter ground-truth``
plans on the world's true road with a little speckle instead (``--speckle``), which shows
the back half alone. Each frame is drawn like the paper's last figure, one panel per
frame with the columns (a) image, (b) segmentation, (c) morphological processing,
(d) path.

Outputs in ``--out``: ``frame_NNNNNN.png`` panels, ``demo.mp4`` (H.264), ``plans.jsonl``
(one plan per frame), ``metrics.json`` (the segmenter and the model's SHA-256, the
paper's metrics over these frames (:class:`~smallobstacle.evaluation.evaluator.Evaluator`),
statuses, latencies, how many true obstacles the morphology kept, whether a path crosses
a true obstacle, per-frame results), ``config.yaml`` (the resolved config) and
``masks/``: per frame the segmenter's stage-2 classes ``stage2_NNNNNN.png`` and the true
ones ``true_NNNNNN.png`` (0 road, 1 obstacle, 2 others, 255 ignore) with ``meta.json``
(each frame's camera model), the inputs ``bench planning --demo DIR`` times the back
half on.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter

import numpy as np
from tqdm import tqdm

from smallobstacle.commands._common import add_config_argument, emit, output_dir
from smallobstacle.config import load_config, planning_config, postprocess_config
from smallobstacle.evaluation.evaluator import Evaluator, planning_range_m
from smallobstacle.evaluation.metrics import polyline_touches
from smallobstacle.frame import InputError
from smallobstacle.labels import OBSTACLE, SCENE_CLASSES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="demo_out", help="output folder (default: demo_out)")
    parser.add_argument("--frames", type=int, default=12, help="frames to run (default: 12)")
    parser.add_argument("--scenario", choices=("indoor", "outdoor"), default="indoor")
    parser.add_argument("--segmenter", choices=("network", "ground-truth"), default="network",
                        help="the shipped network (default) or the world's true labels")
    parser.add_argument("--model", default=None, metavar="FILE",
                        help="a model file (default: the shipped model)")
    add_config_argument(parser)
    parser.add_argument("--seed", type=int, default=0, help="world and speckle seed")
    parser.add_argument("--speckle", type=float, default=0.002,
                        help="ground-truth segmenter: fraction of pixels flipped (0.002)")
    parser.add_argument("--fps", type=float, default=4.0, help="video frame rate (default: 4)")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


EXECUTED_STEPS = 5  # "five steps calculated in one calculation" (Sec. 4.4), then re-plan


def obstacle_record(instance: np.ndarray, label: np.ndarray, refined: np.ndarray,
                    path_px: np.ndarray) -> dict:
    """Per frame: true obstacle instances in view, how many still show non-road pixels
    after the morphology (the k1 trade-off of Sec. 3.3: the closing fills the smallest,
    which at 640x480 are the far ones), and whether the planned path crosses a true
    obstacle: anywhere, and within the steps the robot executes before re-planning."""
    ids = instance.astype(np.int64)
    true = np.unique(ids[ids > 0])
    kept = np.unique(ids[(ids > 0) & (refined == 0)])
    obstacle = label == OBSTACLE
    return {"true_obstacles": int(true.size), "kept_by_morphology": int(kept.size),
            "path_on_obstacle": polyline_touches(obstacle, path_px),
            "executed_steps_on_obstacle": polyline_touches(obstacle,
                                                           path_px[:EXECUTED_STEPS + 1])}


def run(args: argparse.Namespace) -> int:
    from smallobstacle.pipeline import Pipeline
    from smallobstacle.planning.backhalf import BackHalf
    from smallobstacle.segmenters.ground_truth import GroundTruthSegmenter
    from smallobstacle.sources import open_source
    from smallobstacle.viz import VideoWriter, draw_overlay, panel, road_mask_image, save_png

    if args.frames < 1:
        raise InputError(f"--frames must be at least 1, got {args.frames}")
    if args.fps <= 0:
        raise InputError(f"--fps must be positive, got {args.fps}")
    if args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    if args.segmenter == "network":
        pipeline = Pipeline.default(args.model)
        cfg, model_sha = pipeline.segmenter.config, pipeline.segmenter.model_sha256
        segmenter_name = "network"
    else:
        cfg, model_sha = load_config(args.config), None
        pipeline = Pipeline(GroundTruthSegmenter(args.speckle, args.seed),
                            BackHalf(postprocess_config(cfg), planning_config(cfg)))
        segmenter_name = f"ground truth with {args.speckle:.2%} speckle"
    frames = open_source(f"sim:{args.scenario}:{args.seed}:test", args.frames)
    evaluator = Evaluator(SCENE_CLASSES[args.scenario],
                          getattr(pipeline.segmenter, "scene_classes", None),
                          range_m=planning_range_m(args.scenario))
    out = output_dir(args.out, cfg, args.config)

    started = time.perf_counter()
    records, cameras = [], []
    with (VideoWriter(out / "demo.mp4", fps=args.fps) as video,
          open(out / "plans.jsonl", "w") as jsonl):
        for k, frame in enumerate(tqdm(frames, total=args.frames, desc="demo", unit="frame",
                                       leave=False)):
            result = pipeline.step(frame)
            evaluator.update(frame, result)
            plan, refined = result.plan, result.refined_road
            overlay = draw_overlay(frame.rgb, refined, plan)
            strip = panel([frame.rgb, road_mask_image(result.seg.road),
                           road_mask_image(refined), overlay],
                          ["(a) image", "(b) segmentation", "(c) morphology", "(d) path"])
            save_png(out / f"frame_{k:06d}.png", strip)
            save_png(out / "masks" / f"stage2_{k:06d}.png", result.seg.stage2)
            save_png(out / "masks" / f"true_{k:06d}.png", frame.extras["label"])
            cameras.append({"intrinsics": frame.intrinsics.to_dict(),
                            "camera_height_m": frame.camera_height_m,
                            "camera_pitch_deg": frame.camera_pitch_deg})
            video.write(strip)
            records.append({
                "frame": k, "name": frame.name, **plan.to_json(),
                **obstacle_record(frame.extras["instance"], frame.extras["label"], refined,
                                  plan.path_px),
                "latency_ms": {key: round(v, 3) for key, v in result.timings_ms.items()}})
            jsonl.write(json.dumps({k: v for k, v in records[-1].items()
                                    if k not in ("true_obstacles", "kept_by_morphology")})
                        + "\n")

    latency = {key: round(float(np.median([r["latency_ms"][key] for r in records])), 3)
               for key in ("segmentation", "morphology", "destination", "apf", "back_half",
                           "total")}
    statuses = dict(Counter(r["status"] for r in records))
    obstacles = {key: sum(r[key] for r in records)
                 for key in ("true_obstacles", "kept_by_morphology")}
    obstacles["frames_with_path_on_obstacle"] = sum(r["path_on_obstacle"] for r in records)
    obstacles["frames_with_executed_steps_on_obstacle"] = sum(
        r["executed_steps_on_obstacle"] for r in records)
    summary = {"frames": len(records), "scenario": args.scenario, "config": cfg.get("name"),
               "segmenter": segmenter_name, "model_sha256": model_sha,
               "metrics": evaluator.report(), "statuses": statuses, "obstacles": obstacles,
               "median_latency_ms": latency}
    (out / "metrics.json").write_text(json.dumps({**summary, "per_frame": records}, indent=1))
    (out / "masks" / "meta.json").write_text(json.dumps({"frames": cameras}, indent=1))
    emit({**summary, "out": str(out), "video": str(out / "demo.mp4"),
          "plans": str(out / "plans.jsonl"), "metrics_file": str(out / "metrics.json"),
          "wall_s": round(time.perf_counter() - started, 2)}, args.json)
    return 0
