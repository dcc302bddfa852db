"""``smallobstacle bench model``: per-part latency of the two-stage network, FPS, parameters.

Runs :class:`smallobstacle.segmenters.network.NetworkSegmenter` (randomly initialised
unless ``--weights``: latency does not depend on the weights) on a synthetic sequence of
``--frame-size`` frames (default 640x480, the sensor's) whose frames move by two pixels
each, so every timed frame after the first propagates the previous frame's features
(encoding: resizing, and HHA with its plane fit when the config uses it; stage 1, flow +
warp, ROI, stage 2, on the ROI cut-out with ``model.stage2.roi_crop``). Reports the
median of ``--runs`` timed steps after ``--warmup`` untimed ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import platform
import statistics

import cv2
import numpy as np
import torch

from smallobstacle.commands._common import (
    add_network_arguments,
    check_device,
    network_segmenter,
)
from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.segmenters.base import PARTS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_network_arguments(parser)
    parser.add_argument("--backend", choices=("torch", "onnxruntime"), default="torch")
    parser.add_argument("--runs", type=int, default=20, help="timed frames")
    parser.add_argument("--warmup", type=int, default=3, help="untimed frames first")
    parser.add_argument("--threads", type=int, default=2, help="torch / onnxruntime threads")
    parser.add_argument("--device", default="cpu", help="torch device (torch backend)")
    parser.add_argument("--frame-size", default="640x480", metavar="WxH",
                        help="the camera frames' size (default 640x480); the network "
                             "resizes them to its own input")


def synthetic_sequence(n: int, size: tuple[int, int], step_px: int = 2) -> list[Frame]:
    """``n`` frames ``size = (h, w)``: a smooth textured scene panning ``step_px`` per frame."""
    h, w = size
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (h // 8 + 1, (w + step_px * n) // 8 + 2, 3), dtype=np.uint8)
    big = cv2.resize(base, (base.shape[1] * 8, base.shape[0] * 8), interpolation=cv2.INTER_CUBIC)
    depth = np.tile(np.linspace(6.0, 0.5, h, dtype=np.float32)[:, None], (1, w))
    cam = CameraIntrinsics.default(w, h)
    return [Frame(np.ascontiguousarray(big[:h, i * step_px:i * step_px + w]), depth, cam,
                  timestamp=i / 30) for i in range(n)]


def _frame_size(text: str) -> tuple[int, int]:
    """``"WxH"`` → ``(h, w)``."""
    w, sep, h = text.lower().partition("x")
    try:
        size = (int(h), int(w))
    except ValueError:
        size = (0, 0)
    if not sep or min(size) < 32:
        raise InputError(f"--frame-size {text!r}: expected WxH pixels, each at least 32, "
                         "e.g. 640x480")
    return size


def _params(module: torch.nn.Module | None) -> int:
    return 0 if module is None else sum(p.numel() for p in module.parameters())


def run(args: argparse.Namespace) -> dict:
    if args.runs < 1 or args.warmup < 0 or args.threads < 1:
        raise InputError("--runs and --threads must be >= 1, --warmup >= 0")
    check_device(args.device)
    from tqdm import tqdm

    torch.set_num_threads(args.threads)
    # no random-init notice
    logging.getLogger("smallobstacle.segmenters.network").setLevel(logging.ERROR)
    seg = network_segmenter(args, random_ok=True, backend=args.backend, device=args.device,
                            threads=args.threads)
    cfg = seg.config
    # the synthetic frames are no real video: a trained flow net may call them scene cuts;
    # time the propagating path on every frame (its cost does not depend on the flow)
    seg.flow_config = dataclasses.replace(seg.flow_config, scene_cut=math.inf)
    frames = synthetic_sequence(args.warmup + args.runs + 1, _frame_size(args.frame_size))
    seg.step(frames[0])  # the first frame has nothing to propagate
    times: dict[str, list[float]] = {k: [] for k in PARTS}
    for i, frame in enumerate(tqdm(frames[1:], desc=f"bench model {args.backend}",
                                   unit="frame", leave=False)):
        result = seg.step(frame)
        if not result.propagated:
            raise RuntimeError("bench model: a moving sequence was not propagated")
        if i >= args.warmup:
            for k in PARTS:
                times[k].append(result.timings_ms[k])
    median = {k: round(statistics.median(v), 2) for k, v in times.items()}
    net = seg.net
    params = {"stage1": _params(net.stage1), "flow": _params(net.flow),
              "stage2": _params(net.stage2)}
    params["total"] = sum(params.values())
    h, w = seg.size
    fh, fw = frames[0].height, frames[0].width
    return {"config": cfg.get("name", str(args.config)), "backend": args.backend,
            "resolution": f"{w}x{h}", "frame_size": f"{fw}x{fh}",
            "depth_encoding": seg.model_config.depth_encoding,
            "stage2_size": "x".join(map(str, seg.model_config.stage2_size[::-1])),
            "median_ms": median,
            "fps": round(1000.0 / median["total"], 2), "params": params,
            "device": _device(args), "torch_threads": torch.get_num_threads()}


def _device(args: argparse.Namespace) -> str:
    if args.backend == "torch" and args.device.startswith("cuda") and torch.cuda.is_available():
        return torch.cuda.get_device_name(torch.device(args.device))
    return f"cpu ({platform.processor() or platform.machine()}, {args.threads} threads)"
