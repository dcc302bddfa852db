"""``smallobstacle export``: the two-stage network as ONNX graphs
(see smallobstacle.deployment.export).

Writes ``stage1_encoder.onnx``, ``flow.onnx``, ``stage1_decoder.onnx``, ``stage2.onnx`` and
``manifest.json`` to ``--out`` for the config's network resolution, then checks that
onnxruntime reproduces torch's logits on a test input: ``max_abs_diff`` per part, and
``compared_magnitude``, the size of what was compared (``flow``: the largest flow vector
in network-input pixels; ``stage1``, ``stage2``: the largest ``|logit|``).

``--precision int8`` writes INT8 graphs instead (:mod:`smallobstacle.deployment.quantize`),
calibrated on ``--calibration-frames`` frames of ``--calibration DATA``; the report gives float
against INT8 (``max_abs_diff`` per graph on calibration inputs), what stayed in float,
and with ``--eval-data`` the change of ODR, NOFP and mIoU2 on ``--eval-frames`` frames of
each dataset (INT8 minus float, the back half of the model's config).

Without ``--weights`` the network is randomly initialised, its flow and scale heads
included (:func:`smallobstacle.deployment.export.randomize_flow_heads`): a zero flow would make
the warp the identity and leave it out of the parity check.
"""

from __future__ import annotations

import argparse
import logging

from smallobstacle.commands._common import add_network_arguments, emit, network_segmenter
from smallobstacle.deployment.quantize import (
    CALIBRATION_FRAMES,
    CALIBRATION_METHOD,
    CALIBRATION_METHODS,
    DEFAULT_FLOAT_GRAPHS,
    FLOAT_GRAPHS,
    MAX_FLOAT_GROUPS,
    REDUCE_RANGE,
    TARGET_SQNR_DB,
)
from smallobstacle.frame import InputError

SCORES = ("odr", "nofp", "miou2")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from smallobstacle.deployment.export import GRAPHS
    add_network_arguments(parser, runtime=False)
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--precision", choices=("fp32", "int8"), default="fp32",
                        help="int8: onnxruntime static quantisation (QDQ, per-channel "
                             "weights), calibrated on --calibration")
    parser.add_argument("--calibration", nargs="+", default=None, metavar="DATA",
                        help="--precision int8: datasets or readers whose frames calibrate "
                             "the quantisation (run-time preprocessing)")
    parser.add_argument("--calibration-frames", type=int, default=CALIBRATION_FRAMES,
                        metavar="N",
                        help="calibration frames in all, in consecutive pairs spread over "
                             "the data, shared as evenly as the datasets allow (a short one "
                             "gives all it has, the longer ones the rest; default %(default)s)")
    parser.add_argument("--eval-data", nargs="+", default=None, metavar="DATA",
                        help="--precision int8: labelled datasets on which to report the "
                             "change of ODR, NOFP and mIoU2 from float to INT8")
    parser.add_argument("--eval-frames", type=int, default=100, metavar="N",
                        help="frames of each --eval-data (default 100)")
    parser.add_argument("--min-sqnr-db", type=float, default=TARGET_SQNR_DB, metavar="DB",
                        help="--precision int8: a graph whose outputs keep less than this "
                             "signal-to-quantisation-noise ratio against float gives module "
                             "groups back to float (default %(default)s)")
    parser.add_argument("--max-float-groups", type=int, default=MAX_FLOAT_GROUPS, metavar="N",
                        help="--precision int8: module groups a graph may give back to "
                             "float (default %(default)s)")
    parser.add_argument("--reduce-range", action=argparse.BooleanOptionalAction,
                        default=REDUCE_RANGE,
                        help="--precision int8: 7-bit weights, for x86 CPUs without VNNI "
                             "(AVX2 only), whose 8-bit kernels can saturate; with the "
                             "default search it held the accuracy on VNNI too (default on)")
    parser.add_argument("--calibration-method", choices=tuple(CALIBRATION_METHODS),
                        default=CALIBRATION_METHOD,
                        help="--precision int8: how the activations' ranges are calibrated: "
                             "minmax (their extremes), percentile (99.999th percentile) or "
                             "entropy (default %(default)s)")
    parser.add_argument("--keep-float", nargs="+", default=list(DEFAULT_FLOAT_GRAPHS),
                        metavar="GRAPH",
                        choices=["none", *(g for g in GRAPHS if g not in FLOAT_GRAPHS)],
                        help="--precision int8: graphs to keep in float whole (the flow "
                             "graph always is; default %(default)s; none: every other "
                             "graph in INT8)")
    parser.add_argument("--threads", type=int, default=2, help="onnxruntime threads")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


def run(args: argparse.Namespace) -> int:
    from smallobstacle.deployment.export import (
        check_export_dir,
        export_onnx,
        parity,
        randomize_flow_heads,
        writing,
    )

    log = logging.getLogger(__name__)
    if args.precision == "int8":
        check_int8_arguments(args)
    else:
        check_export_dir(args.out)
    seg = network_segmenter(args, random_ok=True)
    cfg, mc, net = seg.config, seg.model_config, seg.net
    if seg.model_sha256 is None:
        log.warning("no --weights: exporting a randomly initialised network")
        randomize_flow_heads(net)
    with writing(args.out):  # a rerun after a failure writes over what this one left
        if args.precision == "int8":
            report = export_int8(seg, args)
        else:
            manifest = export_onnx(net, mc.size, args.out, mc.stage2_size)
            report = parity(net, args.out)
    if args.precision == "int8":
        emit(report, args.json)
        return 0
    if report["compared_magnitude"].get("flow", 1.0) == 0.0:
        log.warning("the flow is 0 on the test frames: the parity check did not exercise "
                    "the warp")
    emit({"out": str(args.out), "config": cfg.get("name", str(args.config)),
          "size": manifest["size"], "opset": manifest["opset"],
          "graphs": {k: g["file"] for k, g in manifest["graphs"].items()}, **report},
         args.json)
    return 0


def check_int8_arguments(args: argparse.Namespace) -> None:
    """Every INT8 argument checked before any network is built (one-line errors): the
    calibration data and counts, ``--eval-data`` (labelled), ``--out`` (a folder that
    can be written, no finished export) and no ``--one-stage``."""
    from smallobstacle.commands.eval import labelled_source
    from smallobstacle.deployment.export import check_export_dir
    from smallobstacle.sources import open_source

    if not args.calibration:
        raise InputError("--precision int8 needs --calibration DATA (frames to calibrate on)")
    if args.one_stage:
        raise InputError("--one-stage: stage 2 would not run, so it would have no "
                         "calibration inputs; export the INT8 graphs without it (run "
                         "--one-stage then runs their stage 1 alone)")
    for flag, n, low in (("--calibration-frames", args.calibration_frames, 2),
                         ("--max-float-groups", args.max_float_groups, 0),
                         ("--eval-frames", args.eval_frames, 1), ("--threads", args.threads, 1)):
        if n < low:
            raise InputError(f"{flag} must be at least {low}, got {n}")
    available = 0
    for spec in args.calibration:
        source = open_source(spec)  # a missing dataset is an InputError here
        count = getattr(source, "count", None)  # None: a stream of unknown length
        available += args.calibration_frames if count is None else count
    if available < args.calibration_frames:
        raise InputError(f"--calibration: {available} frames in all, fewer than the "
                         f"{args.calibration_frames} asked (--calibration-frames)")
    for spec in args.eval_data or ():
        labelled_source(spec, args.eval_frames)  # unlabelled data: refused here, not after
    check_export_dir(args.out, finished_ok=False)


def export_int8(seg, args: argparse.Namespace) -> dict:
    """Float export, calibration, INT8 graphs in ``args.out``, and the report."""
    from smallobstacle.commands.eval import evaluate
    from smallobstacle.deployment.quantize import (
        calibration_frames,
        int8_parity,
        quantize_export,
        record_feeds,
    )
    from smallobstacle.segmenters.network import NetworkSegmenter
    from smallobstacle.sources import open_source

    def segmenter(**kw):
        return NetworkSegmenter(seg.config, net=seg.net, model_sha256=seg.model_sha256,
                                backend="onnxruntime", threads=args.threads, **kw)

    fp32 = segmenter()
    frames = calibration_frames([open_source(spec) for spec in args.calibration],
                                args.calibration_frames)
    feeds = record_feeds(fp32, frames)
    manifest = quantize_export(fp32, feeds, args.out, args.min_sqnr_db, args.max_float_groups,
                               args.reduce_range,
                               [g for g in args.keep_float if g != "none"],
                               args.calibration_method)
    int8 = segmenter(onnx_dir=args.out, precision="int8")
    report = {"out": str(args.out), "precision": "int8",
              "config": seg.config.get("name", str(args.config)), "model": seg.model_sha256,
              "calibration": {"data": list(args.calibration), "frames": len(frames)},
              "float": manifest["float"],
              "calibration_methods": manifest["calibration_methods"],
              **int8_parity(fp32.backend, int8.backend, feeds)}
    if args.eval_data:
        report["eval"] = []
        for spec in args.eval_data:
            scores = {}
            for name, s in (("fp32", fp32), ("int8", int8)):
                result, _ = evaluate(s, seg.config, spec, args.eval_frames, progress=False)
                scores[name] = {k: result[k] for k in SCORES}
            delta = {k: (None if scores["fp32"][k] is None or scores["int8"][k] is None
                         else round(scores["int8"][k] - scores["fp32"][k], 4)) for k in SCORES}
            report["eval"].append({"data": spec, "frames": args.eval_frames, **scores,
                                   "delta": delta})
    return report
