"""``smallobstacle run --source SRC``: the pipeline on any source, frame by frame.

Writes to ``--out``: ``plans.jsonl`` (one JSON object per frame: frame, name,
propagated, destination, status, rotate_deg, path_px, path_m, latency_ms),
``overlay_NNNNNN.png`` (unless ``--no-images``), ``run.mp4`` and the resolved
``config.yaml``; prints a summary and, with ``--json``, one JSON object last. The
pipeline is reset at the start of each sequence of a dataset.

``--segmenter network`` runs the two-stage network (``--weights`` a safetensors file;
without one the network is randomly initialised and its plans mean nothing);
``--segmenter ground-truth`` plans on the source's true labels (simulated worlds and
annotated datasets), which measures the back half on its own; ``--segmenter range`` is
the range-only baseline (ground plane from the depth, :mod:`smallobstacle.segmenters.range`).
Where the source has ground-truth walking routes (``path/``), each frame's record carries
``hausdorff_m``, the Hausdorff distance of the planned path from the route in metres
(Table 3's measure), and the summary their median and mean.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

import numpy as np
from tqdm import tqdm

from smallobstacle.commands._common import add_network_arguments, emit, network_config, output_dir
from smallobstacle.config import planning_config, postprocess_config
from smallobstacle.evaluation import path_distance_m
from smallobstacle.frame import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--source", required=True,
                        help="sim:indoor | sim:outdoor[:SEED[:SPLIT]] | a dataset folder")
    add_network_arguments(parser)
    parser.add_argument("--segmenter", choices=("network", "range", "ground-truth"),
                        default="network")
    parser.add_argument("--backend", choices=("torch", "onnxruntime"), default="torch")
    parser.add_argument("--max-frames", type=int, default=None, help="stop after N frames")
    parser.add_argument("--out", default="runs/latest", help="output folder")
    parser.add_argument("--no-images", action="store_true", help="write no overlay PNGs")
    parser.add_argument("--fps", type=float, default=15.0, help="video frame rate")
    parser.add_argument("--path-range-m", type=float, default=5.0,
                        help="compare planned and true paths up to this far ahead (metres)")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


def _segmenter(args: argparse.Namespace, cfg: dict):
    if args.segmenter == "ground-truth":
        from smallobstacle.segmenters.ground_truth import GroundTruthSegmenter

        return GroundTruthSegmenter()
    if args.segmenter == "range":
        from smallobstacle.segmenters.range import RangeSegmenter

        return RangeSegmenter()
    from smallobstacle.segmenters.network import NetworkSegmenter

    return NetworkSegmenter(cfg, weights=args.weights, backend=args.backend)


def run(args: argparse.Namespace) -> int:
    from smallobstacle.pipeline import Pipeline
    from smallobstacle.planning.backhalf import BackHalf
    from smallobstacle.sources import open_source
    from smallobstacle.sources.base import with_sequence_starts
    from smallobstacle.viz import VideoWriter, draw_overlay, save_png

    if args.max_frames is not None and args.max_frames < 1:
        raise InputError(f"--max-frames must be at least 1, got {args.max_frames}")
    if args.fps <= 0:
        raise InputError(f"--fps must be positive, got {args.fps}")
    cfg = network_config(args)
    source = open_source(args.source, args.max_frames)
    pipeline = Pipeline(_segmenter(args, cfg),
                        BackHalf(postprocess_config(cfg), planning_config(cfg)))
    out = output_dir(args.out, cfg)

    statuses: Counter[str] = Counter()
    totals: list[float] = []
    distances: list[float] = []
    with open(out / "plans.jsonl", "w") as jsonl, VideoWriter(out / "run.mp4", args.fps) as video:
        frames = with_sequence_starts(source)
        for k, (starts, frame) in enumerate(tqdm(frames, desc="run", unit="frame",
                                                 total=args.max_frames, leave=False)):
            if starts:  # a new sequence: forget the last one's frames
                pipeline.reset()
            result = pipeline.step(frame)
            record = {"frame": k, "name": frame.name, "propagated": result.seg.propagated,
                      **result.plan.to_json(),
                      "latency_ms": {key: round(v, 3) for key, v in result.timings_ms.items()}}
            distance = path_distance_m(frame, result.plan, args.path_range_m)
            if distance is not None:
                record["hausdorff_m"] = round(distance, 4)
                distances.append(distance)
            jsonl.write(json.dumps(record) + "\n")
            statuses[result.plan.status] += 1
            totals.append(result.timings_ms["total"])
            overlay = draw_overlay(frame.rgb, result.refined_road, result.plan)
            video.write(overlay)
            if not args.no_images:
                save_png(out / f"overlay_{k:06d}.png", overlay)
    if not totals:
        raise InputError(f"source {args.source!r} yielded no frames")
    emit({"source": args.source, "segmenter": args.segmenter, "frames": len(totals),
          "statuses": dict(statuses), "median_total_ms": round(float(np.median(totals)), 3),
          "hausdorff_m": None if not distances else {
              "frames": len(distances), "range_m": args.path_range_m,
              "median": round(float(np.median(distances)), 4),
              "mean": round(float(np.mean(distances)), 4)},
          "out": str(out), "plans": str(out / "plans.jsonl"), "video": str(out / "run.mp4")},
         args.json)
    return 0
