"""``smallobstacle demo``: the main job on the shipped default, with overlays, video and metrics.

Until the network exists the front half is stood in for by generated road masks
(:mod:`smallobstacle.samples`, with a little extra pixel noise like a real
segmentation's, so the morphology has visible work): each frame goes through the
back half (:class:`smallobstacle.backhalf.BackHalf`: morphology, local destination,
APF) and is drawn like the paper's last figure, one panel per frame with the
columns (a) image, (b) segmentation, (c) morphological processing, (d) path.

Outputs in ``--out``: ``frame_NNNNNN.png`` panels, ``demo.mp4`` (H.264),
``metrics.json`` (statuses, latencies, per-frame results) and ``config.yaml``
(the resolved config). To run the real pipeline, replace :func:`sequence` by a
source of frames and the segmenter; :func:`run` stays as it is.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import yaml

from smallobstacle.cli import emit
from smallobstacle.config import load_config, planning_config, postprocess_config
from smallobstacle.frame import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="demo_out", help="output folder (default: demo_out)")
    parser.add_argument("--frames", type=int, default=12, help="frames to run (default: 12)")
    parser.add_argument("--config", default="compact",
                        help="bundled config name or YAML path (default: compact)")
    parser.add_argument("--size", type=int, nargs=2, default=(640, 480),
                        metavar=("W", "H"), help="frame size (default: 640 480)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the generated masks")
    parser.add_argument("--fps", type=float, default=4.0, help="video frame rate (default: 4)")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


def synthetic_rgb(road: np.ndarray, seed: int) -> np.ndarray:
    """``(H, W, 3)`` uint8 grey stand-in camera image: lighter road, darker rest, fine grain."""
    rng = np.random.default_rng(seed)
    h, w = road.shape
    shade = np.where(road != 0, 150.0, 85.0) + np.linspace(-15, 15, h)[:, None]
    grey = np.clip(shade + rng.normal(0, 6, (h, w)), 0, 255).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


def sequence(frames: int, width: int, height: int, seed: int = 0
             ) -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    """Yield ``(kind, rgb, raw_road)`` per frame: the stand-in for source + segmenter.

    ``raw_road`` is a generated road mask (``uint8``, 1 = road) cycling through
    ``samples.KINDS`` with 0.2 % of its pixels flipped; ``rgb`` is drawn from the
    clean mask.
    """
    from smallobstacle.samples import KINDS, road_mask

    rng = np.random.default_rng(seed)
    for k in range(frames):
        kind = KINDS[k % len(KINDS)]
        clean = road_mask(kind, width=width, height=height, seed=seed + k)
        flip = rng.random(clean.shape) < 0.002
        yield kind, synthetic_rgb(clean, seed + k), np.where(flip, 1 - clean, clean)


def _json_point(p) -> list[float] | None:
    return None if p is None else [float(v) for v in p]


def run(args: argparse.Namespace) -> int:
    from smallobstacle.backhalf import BackHalf
    from smallobstacle.viz import VideoWriter, draw_overlay, panel, road_mask_image, save_png

    if args.frames < 1:
        raise InputError(f"--frames must be at least 1, got {args.frames}")
    width, height = args.size
    cfg = load_config(args.config)
    back_half = BackHalf(postprocess_config(cfg), planning_config(cfg))
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{out}: cannot create output folder: {e.strerror}") from None
    (out / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))

    started = time.perf_counter()
    records = []
    with VideoWriter(out / "demo.mp4", fps=args.fps) as video:
        for k, (kind, rgb, raw) in enumerate(sequence(args.frames, width, height, args.seed)):
            plan, refined, timings = back_half.run(raw)
            overlay = draw_overlay(rgb, refined, plan)
            strip = panel([rgb, road_mask_image(raw), road_mask_image(refined), overlay],
                          ["(a) image", "(b) segmentation", "(c) morphology", "(d) path"])
            save_png(out / f"frame_{k:06d}.png", strip)
            video.write(strip)
            records.append({
                "frame": k, "kind": kind, "status": plan.status,
                "destination": _json_point(plan.destination),
                "rotate_deg": float(plan.rotate_deg), "path_points": len(plan.path_px),
                "latency_ms": {key: float(v) for key, v in timings.items()}})

    latency = {key: float(np.median([r["latency_ms"][key] for r in records]))
               for key in records[0]["latency_ms"]}
    statuses = dict(Counter(r["status"] for r in records))
    metrics = {"frames": len(records), "resolution": [width, height],
               "config": cfg.get("name"), "statuses": statuses,
               "median_latency_ms": latency, "per_frame": records}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    emit({"out": str(out), "frames": len(records), "statuses": statuses,
          "median_latency_ms": latency, "video": str(out / "demo.mp4"),
          "metrics": str(out / "metrics.json"),
          "wall_s": round(time.perf_counter() - started, 2)}, args.json)
    return 0
