"""``smallobstacle export``: the two-stage network as ONNX graphs (see smallobstacle.export).

Writes ``stage1_encoder.onnx``, ``flow.onnx``, ``stage1_decoder.onnx``, ``stage2.onnx`` and
``manifest.json`` to ``--out`` for the config's network resolution, then checks that
onnxruntime reproduces torch's logits on a test input: ``max_abs_diff`` per part, and
``compared_magnitude``, the size of what was compared (``flow``: the largest flow vector
in network-input pixels; ``stage1``, ``stage2``: the largest ``|logit|``).

Without ``--weights`` the network is randomly initialised, its flow and scale heads
included (:func:`smallobstacle.export.randomize_flow_heads`): a zero flow would make
the warp the identity and leave it out of the parity check.
"""

from __future__ import annotations

import argparse
import logging

from smallobstacle.commands._common import add_network_arguments, emit, network_segmenter


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_network_arguments(parser)
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


def run(args: argparse.Namespace) -> int:
    from smallobstacle.export import export_onnx, parity, randomize_flow_heads

    log = logging.getLogger(__name__)
    seg = network_segmenter(args, random_ok=True)
    cfg, mc, net = seg.config, seg.model_config, seg.net
    if seg.model_sha256 is None:
        log.warning("no --weights: exporting a randomly initialised network")
        randomize_flow_heads(net)
    manifest = export_onnx(net, mc.size, args.out, mc.stage2_size)
    report = parity(net, args.out)
    if report["compared_magnitude"].get("flow", 1.0) == 0.0:
        log.warning("the flow is 0 on the test frames: the parity check did not exercise "
                    "the warp")
    emit({"out": str(args.out), "config": cfg.get("name", str(args.config)),
          "size": manifest["size"], "opset": manifest["opset"],
          "graphs": {k: g["file"] for k, g in manifest["graphs"].items()}, **report},
         args.json)
    return 0
