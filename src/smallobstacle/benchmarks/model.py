"""``smallobstacle bench model``: per-part latency of the two-stage network, FPS, parameters.

Runs :class:`smallobstacle.segmenters.network.NetworkSegmenter` (randomly initialised
unless ``--weights``: latency does not depend on the weights) on a synthetic sequence of
``--frame-size`` frames (default 640x480, the sensor's) whose frames move by two pixels
each, so every timed frame after the first propagates the previous frame's features
(encoding: resizing, and HHA with its plane fit when the config uses it; stage 1, flow +
warp, ROI, stage 2, on the ROI cut-out with ``model.stage2.roi_crop``). Reports the
median of ``--runs`` timed steps after ``--warmup`` untimed ones. With
``--no-propagation`` (or a network without flow) no frame propagates: the loop is timed
without the flow and warp (``"propagation": false`` in the report). With ``--poses`` the
frames carry the camera's pose (walking forward at 1 m/s) and the flow comes from the
motion (:mod:`smallobstacle.geometry.motion_flow`, ``model.flow.source`` ``auto`` or
``motion``); ``"flow_source"`` says which flow the timed frames propagated by.

``--precision fp32 int8`` times each precision in the same run (onnxruntime; INT8:
``--onnx-dir``'s graphs, from ``smallobstacle export --precision int8``; ``fp32 fp16``
with the torch backend, fp16 under float16 autocast, on a GPU with ``--device cuda``,
docs/scripts/gpu-bench.sh): the first
one's figures at the top level and every one's under ``by_precision``. ``loop_fps`` adds
the back half of the config (morphology, destination, APF, with the frames' camera
model) to the segmenter: the whole loop a robot runs. ``cpu`` names the processor and
whether it has the 8-bit dot-product extensions (AVX-512 VNNI, AVX-VNNI) onnxruntime's
INT8 kernels use.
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

from smallobstacle.benchmarks.machine import cpu_info
from smallobstacle.commands._common import (
    add_backend_argument,
    add_network_arguments,
    check_device,
    check_precision,
    network_segmenter,
    parse_size,
)
from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.labels import OBSTACLE
from smallobstacle.segmenters.base import PARTS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_network_arguments(parser, runtime=False)
    parser.add_argument("--precision", nargs="+", choices=("fp32", "fp16", "int8"),
                        default=["fp32"],
                        help="one or more, timed in this order in the same run (fp16: "
                             "--backend torch, float16 autocast, on a CUDA GPU: --device "
                             "cuda; int8: "
                             "--backend onnxruntime)")
    parser.add_argument("--onnx-dir", default=None, metavar="DIR",
                        help="the INT8 graphs (smallobstacle export --precision int8)")
    add_backend_argument(parser)
    parser.add_argument("--runs", type=int, default=20, help="timed frames")
    parser.add_argument("--warmup", type=int, default=3, help="untimed frames first")
    parser.add_argument("--threads", type=int, default=2, help="torch / onnxruntime threads")
    parser.add_argument("--device", default="cpu", help="torch device (torch backend)")
    parser.add_argument("--poses", action="store_true",
                        help="the frames carry the camera's pose (walking at 1 m/s): the "
                             "flow comes from the motion, not the flow network "
                             "(model.flow.source auto or motion; \"flow_source\" says which)")
    parser.add_argument("--frame-size", default="640x480", metavar="WxH",
                        help="the camera frames' size (default 640x480); the network "
                             "resizes them to its own input")


def synthetic_sequence(n: int, size: tuple[int, int], step_px: int = 2,
                       poses: bool = False) -> list[Frame]:
    """``n`` frames ``size = (h, w)``: a smooth textured scene panning ``step_px`` per frame;
    with ``poses`` each carries the camera's pose, walking forward at ``WALK_MPS`` (the
    flow then comes from the motion: :mod:`smallobstacle.geometry.motion_flow`)."""
    h, w = size
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (h // 8 + 1, (w + step_px * n) // 8 + 2, 3), dtype=np.uint8)
    big = cv2.resize(base, (base.shape[1] * 8, base.shape[0] * 8), interpolation=cv2.INTER_CUBIC)
    depth = np.tile(np.linspace(6.0, 0.5, h, dtype=np.float32)[:, None], (1, w))
    cam = CameraIntrinsics.default(w, h)
    def pose(i: int) -> np.ndarray | None:
        if not poses:
            return None
        m = np.eye(4)
        m[2, 3] = WALK_MPS * i / FPS
        return m
    return [Frame(np.ascontiguousarray(big[:h, i * step_px:i * step_px + w]), depth, cam,
                  timestamp=i / FPS, pose=pose(i)) for i in range(n)]


FPS = 30.0       # the synthetic camera's frame rate
WALK_MPS = 1.0   # and its walking speed with --poses


def _frame_size(text: str) -> tuple[int, int]:
    """``"WxH"`` → ``(h, w)``, each at least 32."""
    size = parse_size(text) or (0, 0)
    if min(size) < 32:
        raise InputError(f"--frame-size {text!r}: expected WxH pixels, each at least 32, "
                         "e.g. 640x480")
    return size


def _params(module: torch.nn.Module | None) -> int:
    return 0 if module is None else sum(p.numel() for p in module.parameters())


def run(args: argparse.Namespace) -> dict:
    if args.runs < 1 or args.warmup < 0 or args.threads < 1:
        raise InputError("--runs and --threads must be >= 1, --warmup >= 0")
    check_device(args.device)
    for precision in args.precision:  # every one before the first is timed
        check_precision(precision, args.backend, args.device, device_flag=True)
    torch.set_num_threads(args.threads)
    # no random-init notice
    logging.getLogger("smallobstacle.segmenters.network").setLevel(logging.ERROR)
    size = _frame_size(args.frame_size)
    runs = {}
    for precision in dict.fromkeys(args.precision):
        onnx_dir = args.onnx_dir if precision == "int8" else None
        seg = network_segmenter(args, random_ok=True, backend=args.backend, device=args.device,
                                threads=args.threads, precision=precision, onnx_dir=onnx_dir)
        runs[precision] = _time(seg, args, size, precision)
    first = next(iter(runs.values()))
    net = seg.net
    params = {"stage1": _params(net.stage1), "flow": _params(net.flow),
              "stage2": _params(net.stage2)}
    params["total"] = sum(params.values())
    h, w = seg.size
    report = {"config": seg.config.get("name", str(args.config)), "backend": args.backend,
              "precision": next(iter(runs)), "resolution": f"{w}x{h}",
              "frame_size": f"{size[1]}x{size[0]}",
              "depth_encoding": seg.model_config.depth_encoding,
              "propagation": _propagates(seg),
              "stage2_size": "x".join(map(str, seg.model_config.stage2_size[::-1])),
              **first, "params": params, "device": _device(args), "cpu": cpu_info(),
              "torch_threads": torch.get_num_threads()}
    if len(runs) > 1:
        report["by_precision"] = runs
    return report


def _propagates(seg) -> bool:
    """Whether ``seg`` propagates features between frames (Eq. 1): a flow network, and
    not ``model.flow.propagate: false`` (``--no-propagation``)."""
    return bool(seg.flow_config.propagate and seg.backend.has_flow)


def _time(seg, args: argparse.Namespace, size: tuple[int, int], precision: str) -> dict:
    """``{"median_ms", "fps", "back_half_ms", "loop_fps"}`` of ``seg`` on the synthetic
    sequence (the back half of ``seg``'s config on each frame's road)."""
    from tqdm import tqdm

    from smallobstacle.config import planning_config, postprocess_config
    from smallobstacle.geometry.ground import GroundModel
    from smallobstacle.planning.backhalf import BackHalf

    # the synthetic frames are no real video: a trained flow net may call them scene cuts;
    # time the propagating path on every frame (its cost does not depend on the flow);
    # without propagation (--no-propagation) every frame runs on its own
    seg.flow_config = dataclasses.replace(seg.flow_config, scene_cut=math.inf)
    back_half = BackHalf(postprocess_config(seg.config), planning_config(seg.config))
    frames = synthetic_sequence(args.warmup + args.runs + 1, size,
                                poses=getattr(args, "poses", False))
    before = dict(getattr(seg, "flow_sources", {}))
    ground = GroundModel(frames[0].intrinsics, 1.2, 15.0)
    seg.step(frames[0])  # the first frame has nothing to propagate
    times: dict[str, list[float]] = {k: [] for k in PARTS}
    back: list[float] = []
    for i, frame in enumerate(tqdm(frames[1:], desc=f"bench model {args.backend} {precision}",
                                   unit="frame", leave=False)):
        result = seg.step(frame)
        if result.propagated != _propagates(seg):
            raise RuntimeError("bench model: a moving sequence was not propagated")
        t = back_half.run(result.road, ground, result.stage2 == OBSTACLE)[2]["total"]
        if i >= args.warmup:
            for k in PARTS:
                times[k].append(result.timings_ms[k])
            back.append(t)
    median = {k: round(statistics.median(v), 2) for k, v in times.items()}
    back_ms = round(statistics.median(back), 2)
    used = {k: n for k, v in getattr(seg, "flow_sources", {}).items()
            if (n := v - before.get(k, 0)) > 0}
    return {"median_ms": median, "fps": round(1000.0 / median["total"], 2),
            "back_half_ms": back_ms, "loop_fps": round(1000.0 / (median["total"] + back_ms), 2),
            "flow_source": (max(used, key=used.get) if used else None)}


def _device(args: argparse.Namespace) -> str:
    if args.backend == "torch" and args.device.startswith("cuda") and torch.cuda.is_available():
        return torch.cuda.get_device_name(torch.device(args.device))
    return f"cpu ({platform.processor() or platform.machine()}, {args.threads} threads)"
