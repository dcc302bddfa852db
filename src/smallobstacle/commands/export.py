"""``smallobstacle export``: the two-stage network as ONNX graphs (see smallobstacle.export).

Writes ``stage1_encoder.onnx``, ``flow.onnx``, ``stage1_decoder.onnx``, ``stage2.onnx`` and
``manifest.json`` to ``--out`` for the config's network resolution, then checks that
onnxruntime reproduces torch's logits on a test input (max-abs difference reported).
"""

from __future__ import annotations

import argparse
import logging

from smallobstacle.commands._common import add_network_arguments, emit, network_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_network_arguments(parser)
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


def run(args: argparse.Namespace) -> int:
    from smallobstacle.export import export_onnx, parity
    from smallobstacle.models.config import model_config
    from smallobstacle.segmenters.network import build_two_stage, load_weights

    cfg = network_config(args)
    mc = model_config(cfg)
    net = build_two_stage(mc)
    if args.weights is None:
        logging.getLogger(__name__).warning("no --weights: exporting a randomly initialised "
                                            "network")
    else:
        load_weights(net, args.weights)
    manifest = export_onnx(net, mc.size, args.out)
    diffs = parity(net, args.out)
    emit({"out": str(args.out), "config": cfg.get("name", str(args.config)),
          "size": manifest["size"], "opset": manifest["opset"],
          "graphs": {k: g["file"] for k, g in manifest["graphs"].items()},
          "max_abs_diff": diffs}, args.json)
    return 0
