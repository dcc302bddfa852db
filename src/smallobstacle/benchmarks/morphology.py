"""``smallobstacle bench morphology --data DIR``: which true obstacles survive Sec. 3.3.

On a dataset's ground-truth labels (no network), for each ``--k1`` (default the config's,
1/80): the closing a1, erosion a2 and dilation a3 of :func:`refine_road`, then per true
obstacle whether it is *kept* (still has a non-road pixel: the planner still avoids it)
and whether Eq. 16's rule still *detects* it (a separate predicted component, > 50 % on
it; among those detected on the raw labels). Reported by size and distance bin as
fractions with counts (obstacle-frames), size and distance estimated as
:func:`smallobstacle.evaluation.evaluator.obstacle_geometry` does.
"""

from __future__ import annotations

import argparse

import numpy as np
from tqdm import tqdm

from smallobstacle.config import PostprocessConfig
from smallobstacle.evaluation.evaluator import (
    SIZE_BIN_LABELS,
    SIZE_BINS_M,
    obstacle_geometry,
    predicted_obstacles,
)
from smallobstacle.evaluation.metrics import instance_scores
from smallobstacle.frame import InputError
from smallobstacle.labels import IGNORE, ROAD, obstacle_instances
from smallobstacle.pipeline import ground_model
from smallobstacle.planning.morphology import element_sizes, refine_road

DISTANCE_EDGES_M = (0, 2, 4, 5, 6, 8, 10, 15, np.inf)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="a smallobstacle-v1 dataset folder")
    parser.add_argument("--k1", type=float, nargs="+", default=[1 / 80],
                        help="closing coefficients to compare (default 1/80, the paper's)")
    parser.add_argument("--max-frames", type=int, default=None)


def _table(rows: np.ndarray, column: int, keep: np.ndarray) -> dict:
    size = np.searchsorted(SIZE_BINS_M, rows[:, 0], side="right") - 1
    dist = np.searchsorted(DISTANCE_EDGES_M, rows[:, 1], side="right") - 1
    names = [f"{a:g}-{b:g}m" if np.isfinite(b) else f"{a:g}m+"
             for a, b in zip(DISTANCE_EDGES_M[:-1], DISTANCE_EDGES_M[1:], strict=True)]
    table = {}
    for i, size_name in enumerate(SIZE_BIN_LABELS):
        cells = {}
        for j, dist_name in enumerate(names):
            m = (size == i) & (dist == j) & keep
            if m.any():
                cells[dist_name] = {"fraction": round(float(rows[m, column].mean()), 3),
                                    "n": int(m.sum())}
        table[size_name] = cells
    return table


def run(args: argparse.Namespace) -> dict:
    from smallobstacle.sources import open_source

    if any(not 0 < k < 1 for k in args.k1):
        raise InputError(f"--k1 values must lie in (0, 1), got {args.k1}")
    rows: dict[float, list[np.ndarray]] = {k1: [] for k1 in args.k1}
    size = None
    for frame in tqdm(open_source(args.data, args.max_frames), desc="bench morphology",
                      unit="frame", leave=False):
        label = frame.extras["label"]
        size = (frame.width, frame.height)
        road = (label == ROAD).astype(np.uint8)
        ids, n = obstacle_instances(label, frame.extras.get("instance"))
        sizes, dists = obstacle_geometry(ids, n, frame.depth, frame.intrinsics,
                                         frame.camera_pitch_deg, ground_model(frame))
        ignore = label == IGNORE
        raw = instance_scores(predicted_obstacles(road), ids, ignore)["detected"]
        for k1 in args.k1:
            refined = refine_road(road, PostprocessConfig(k1=k1))
            kept = np.bincount(ids[refined == 0], minlength=n + 1)[1:] > 0
            detected = instance_scores(predicted_obstacles(refined), ids, ignore)["detected"]
            rows[k1].append(np.stack([sizes, dists, raw, kept, detected], 1).astype(float))
    if size is None:
        raise InputError(f"{args.data}: no frames")
    report = {"data": args.data, "frames": None, "results": []}
    for k1 in args.k1:
        t = np.concatenate(rows[k1]) if rows[k1] else np.zeros((0, 5))
        report["results"].append({
            "k1": k1, "elements_px": list(element_sizes(*size, PostprocessConfig(k1=k1))),
            "obstacles": len(t), "kept_fraction": round(float(t[:, 3].mean()), 3) if len(t)
            else None,
            "kept": _table(t, 3, np.ones(len(t), bool)),
            "detected_after_of_detected_before": _table(t, 4, t[:, 2] == 1)})
    report["frames"] = len(rows[args.k1[0]])
    return report
