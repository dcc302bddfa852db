"""``smallobstacle eval --data DIR``: the paper's Tables 1-3 on a ``smallobstacle-v1`` dataset.

Every frame goes through the :class:`~smallobstacle.pipeline.Pipeline` (segmenter and back
half, reset at each sequence start) and is scored by
:class:`~smallobstacle.evaluation.evaluator.Evaluator`: mIoU1, mIoU2, ODR and NOFP (Eqs. 16-17) on
the segmenter's road image and on the refined road the planner sees, ODR by obstacle size
and distance, the Hausdorff distance of the planned path (Table 3), temporal consistency
and the frame rate. Prints a table (percentages as in the paper) and, with ``--json``, one
JSON object last (fractions 0-1; ``null`` for what the data cannot support), with the
``--set`` overrides applied (``overrides``, ``{key: value}``) and ``config_sha256``, the
SHA-256 of the resolved config the back half ran (runs of different settings differ).

Segmenters: ``network`` (``--model FILE``: a model file with its config inside;
``--config C --weights W``: a config and safetensors weights; neither: the shipped
default model), ``range`` (the range-only baseline,
:class:`~smallobstacle.segmenters.range.RangeSegmenter`), ``fused`` (the network's
obstacles united with the range detector's confident ones within 3 m,
:class:`~smallobstacle.segmenters.fused.FusedSegmenter`) and ``ground-truth`` (the data's
own labels: the back half alone).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from tqdm import tqdm

from smallobstacle.commands._common import (
    add_backend_argument,
    add_network_arguments,
    add_set_argument,
    apply_sets,
    config_sha256,
    emit,
    network_config,
    network_segmenter,
    set_values,
)
from smallobstacle.config import planning_config, postprocess_config
from smallobstacle.evaluation.evaluator import Evaluator, planning_range_m
from smallobstacle.frame import InputError

SEGMENTERS = ("network", "range", "fused", "ground-truth")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True,
                        help="a smallobstacle-v1 dataset folder, or a labelled reader: "
                             "sunrgbd:PATH[:test], cityscapes:PATH[:val]")
    add_network_arguments(parser)
    add_set_argument(parser)
    parser.add_argument("--segmenter", choices=SEGMENTERS, default="network")
    add_backend_argument(parser)
    parser.add_argument("--max-frames", type=int, default=None, help="stop after N frames")
    parser.add_argument("--range-m", type=float, default=None,
                        help="the headline ODR counts obstacles up to this far (default: "
                             "5 m indoor, 10 m outdoor, from meta.json's scenario)")
    parser.add_argument("--min-area-px", type=float, default=25.0,
                        help="minimum visible obstacle area for ODR and NOFP, in pixels at "
                             "640x480, scaled with the image area (default: 25)")
    parser.add_argument("--path-range-m", type=float, default=5.0,
                        help="compare planned and true paths up to this far ahead (metres)")
    parser.add_argument("--odometry-drift", nargs="?", const="0.01,0.5", default=None,
                        metavar="SCALE,DEG_PER_M",
                        help="perturb the frames' camera poses as a wheel odometry drifts "
                             "(a scale error of SCALE and DEG_PER_M degrees of heading per "
                             "metre, signs drawn per sequence; default 0.01,0.5): what the "
                             "flow from the motion meets on a robot "
                             "(smallobstacle.geometry.odometry_drift)")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


def open_dataset(path: str):
    """The dataset at ``path``, checked: each sequence has ``rgb/``, ``depth/`` and ``label/``
    and at least one complete frame (an :class:`InputError` names what is missing)."""
    from smallobstacle.sources.smallobs import REQUIRED_DIRS, SmallObsDataset

    dataset = SmallObsDataset(path)
    for seq in dataset.sequences:
        for sub in REQUIRED_DIRS:
            if not (seq.dir / sub).is_dir():
                raise InputError(f"{seq.dir / sub}: missing (every sequence needs "
                                 f"{', '.join(f'{d}/' for d in REQUIRED_DIRS)})")
        if len(seq) == 0:
            raise InputError(f"{seq.dir}: no complete frame (000000.png is missing from "
                             "rgb/, depth/ or label/)")
    if not dataset.sequences:
        raise InputError(f"{dataset.root}: no sequences")
    return dataset


def data_scene_classes(dataset, unavailable: dict) -> list[str] | None:
    """The dataset's scene class names (one list for every sequence with ``scene/``)."""
    lists = {tuple(s.meta.get("scene_classes") or ()) for s in dataset.sequences
             if s.has("scene")}
    if len(lists) > 1:
        unavailable.setdefault("miou1", "sequences name different scene_classes")
    return list(lists.pop()) if len(lists) == 1 and "miou1" not in unavailable else None


def build_segmenter(args: argparse.Namespace):
    """The segmenter ``--segmenter`` names (network: :func:`network_segmenter`)."""
    if args.segmenter == "ground-truth":
        from smallobstacle.segmenters.ground_truth import GroundTruthSegmenter

        return GroundTruthSegmenter()
    if args.segmenter == "range":
        from smallobstacle.segmenters.range import RangeSegmenter

        return RangeSegmenter()
    if args.segmenter == "fused":
        from smallobstacle.segmenters.fused import FusedSegmenter

        return FusedSegmenter(network_segmenter(args, backend=args.backend))
    return network_segmenter(args, backend=args.backend)


def labelled_source(data: str, max_frames: int | None = None) -> tuple:
    """The frames ``data`` names (a dataset folder or a labelled reader), checked to carry
    labels before any work (an :class:`InputError` in one line otherwise). Returns
    ``(source, unavailable, scene_classes, scenario, total)``: the metrics the data cannot
    support (``{metric: why}``), its scene class names, its scenario and its frame count
    up to ``max_frames`` (None: unknown)."""
    from smallobstacle.sources import open_source

    if ":" in data and not Path(data).exists():  # a reader: sunrgbd:PATH, ...
        source = open_source(data, max_frames)
        carried = getattr(source, "ground_truth", frozenset())
        if "label" not in carried:
            raise InputError(f"{data}: no labels to evaluate against")
        unavailable = {metric: f"{data} carries no {need}" for metric, need in (
            ("miou1", "scene"), ("hausdorff", "path_mean"), ("temporal_consistency", "flow"))
            if need not in carried}
        scene_classes = list(getattr(source, "scene_classes", None) or []) or None
        scenario = "outdoor" if data.startswith("cityscapes:") else "indoor"
        total = max_frames or len(source) if hasattr(source, "__len__") else None
    else:
        dataset = open_dataset(data)
        unavailable = dataset.unavailable_metrics()
        scene_classes = data_scene_classes(dataset, unavailable)
        scenario = dataset.meta.get("scenario")
        source = open_source(data, max_frames)
        total = min(len(dataset), max_frames or len(dataset))
    return source, unavailable, scene_classes, scenario, total


def evaluate(segmenter, cfg: dict, data: str, max_frames: int | None = None,
             range_m: float | None = None, min_area_px: float = 25.0,
             path_range_m: float = 5.0, progress: bool = True,
             odometry_drift: tuple[float, float] | None = None) -> tuple[dict, Evaluator]:
    """``segmenter`` and the back half of ``cfg`` scored on ``data`` (a dataset folder or a
    labelled reader), at most ``max_frames`` frames; ``odometry_drift`` ``(scale,
    deg_per_m)`` perturbs the frames' poses (:class:`~smallobstacle.geometry.
    odometry_drift.OdometryDrift`, seed 0). Returns ``(report, evaluator)``:
    :meth:`Evaluator.report` with ``model``, ``data``, ``skipped`` and ``odometry_drift``."""
    from smallobstacle.geometry.odometry_drift import OdometryDrift
    from smallobstacle.pipeline import Pipeline
    from smallobstacle.planning.backhalf import BackHalf
    from smallobstacle.sources.base import with_sequence_starts

    source, unavailable, scene_classes, scenario, total = labelled_source(data, max_frames)
    if scenario is None and range_m is None:
        print(f"eval: {data} names no scenario (meta.json 'scenario'): the headline ODR "
              f"counts obstacles within {planning_range_m(None):g} m, the indoor range; "
              "give --range-m to choose", file=sys.stderr)
    pipeline = Pipeline(segmenter, BackHalf(postprocess_config(cfg), planning_config(cfg)))
    evaluator = Evaluator(scene_classes, getattr(segmenter, "scene_classes", ()),
                          range_m=range_m or planning_range_m(scenario),
                          min_area_px=min_area_px, path_range_m=path_range_m,
                          unavailable=list(unavailable))
    frames = tqdm(source, desc="eval", unit="frame", total=total, leave=False,
                  disable=not progress)
    drift = None if odometry_drift is None else OdometryDrift(*odometry_drift)
    for starts, frame in with_sequence_starts(frames):
        if drift is not None:
            frame = drift.frame(frame, starts)
        if starts:
            pipeline.reset()
        if starts or frame.extras.get("after_skip"):
            evaluator.reset()  # no consecutive pair across a sequence start or a skipped frame
        evaluator.update(frame, pipeline.step(frame))
    skip_log = getattr(source, "skip_log", None)
    skipped = [] if skip_log is None else skip_log.skips
    mc = getattr(segmenter, "model_config", None)
    network = None if mc is None else {  # how the weights ran (run-time options included)
        "depth_encoding": mc.depth_encoding, "stages": mc.stages,
        "propagate": segmenter.flow_config.propagate and segmenter.net.flow is not None,
        "roi_crop": None if mc.stage2.roi_crop is None else list(mc.stage2.roi_crop),
        "obstacle_min_height_m": mc.obstacle_min_height_m,
        "flow_source": segmenter.flow_config.source,     # configured; what ran, per frame:
        "flow_sources": dict(getattr(segmenter, "flow_sources", {})),
        "motion_fallbacks": dict(getattr(segmenter, "motion_fallbacks", {}))}
    result = {**evaluator.report(), "model": getattr(segmenter, "model_sha256", None),
              "network": network, "data": str(data),
              "odometry_drift": None if odometry_drift is None else {
                  "scale": odometry_drift[0], "deg_per_m": odometry_drift[1]},
              "skipped": {"count": len(skipped),
                          "frames": [f"{k.name}: {k.detail}" for k in skipped[:20]]}}
    return result, evaluator


def _pct(x: float | None, scale: float = 100.0, digits: int = 1) -> str:
    return "-" if x is None else f"{x * scale:.{digits}f}"


def format_table(result: dict, evaluator: Evaluator) -> str:
    """The metrics as rows, like the paper's Tables 1-3 (mIoU and ODR in percent)."""
    e = evaluator
    filt = f"<= {e.range_m:g} m, >= {e.min_area_px:g} px @640x480"
    haus = result["hausdorff_m"] or {}
    net = result.get("network") or {}
    rows = [("mIoU1 (%)", _pct(result["miou1"])),
            ("mIoU2 (%)", _pct(result["miou2"])),
            (f"ODR (%) [{filt}]", _pct(result["odr"])),
            ("NOFP (per frame)", _pct(result["nofp"], 1, 2)),
            ("ODR refined (%)", _pct(result["odr_refined"])),
            ("NOFP refined (per frame)", _pct(result["nofp_refined"], 1, 2))]
    for column, title in (("size", "size"), ("distance", "distance")):
        raw, refined = e.by_bins(column), e.by_bins(column, refined=True)
        for name, b in raw.items():
            rows.append((f"ODR {title} {name} (%): raw / refined [n]",
                         f"{_pct(b['odr'])} / {_pct(refined[name]['odr'])} [{b['TI']}]"))
    rows += [("Hausdorff median / mean (m) [frames]",
              f"{_pct(haus.get('median'), 1, 3)} / {_pct(haus.get('mean'), 1, 3)} "
              f"[{haus.get('frames', 0)}]"),
             ("frames with no path (%); median, no path = failure (m)",
              f"{_pct(haus.get('no_path'))}; {_pct(haus.get('median_failed_inf'), 1, 3)}"),
             ("temporal consistency", _pct(result["temporal_consistency"], 1, 3)),
             ("FPS (segmenter + back half)", _pct(result["fps"], 1, 1)),
             ("flow propagated: motion / network (frames)",
              " / ".join(str((net.get("flow_sources") or {}).get(k, 0))
                         for k in ("motion", "network")) if net else "-"),
             ("frames (unreadable, skipped)",
              f"{result['frames']} ({result.get('skipped', {}).get('count', 0)})")]
    width = max(len(r[0]) for r in rows)
    head = (f"eval: {result['data']}  segmenter {result['segmenter']}  "
            f"model {(result['model'] or '-')[:12]}")
    return "\n".join([head, *(f"  {name:<{width}}  {value}" for name, value in rows)])


def run(args: argparse.Namespace) -> int:

    if args.max_frames is not None and args.max_frames < 1:
        raise InputError(f"--max-frames must be at least 1, got {args.max_frames}")
    for flag, value in (("--range-m", args.range_m), ("--path-range-m", args.path_range_m)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise InputError(f"{flag} must be a positive number, got {value}")
    if not (math.isfinite(args.min_area_px) and args.min_area_px >= 0):
        raise InputError(f"--min-area-px must be >= 0, got {args.min_area_px}")
    from smallobstacle.geometry.odometry_drift import parse_drift

    drift = None if args.odometry_drift is None else parse_drift(args.odometry_drift)
    segmenter = build_segmenter(args)
    cfg = apply_sets(getattr(segmenter, "config", None) or network_config(args), args.set)
    result, evaluator = evaluate(segmenter, cfg, args.data, args.max_frames, args.range_m,
                                 args.min_area_px, args.path_range_m,
                                 odometry_drift=drift)
    result["segmenter"] = args.segmenter
    result["overrides"] = set_values(args.set)
    result["config_sha256"] = config_sha256(cfg)
    print(format_table(result, evaluator))
    if args.json:
        emit(result, True)
    return 0
