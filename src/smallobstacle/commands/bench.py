"""``smallobstacle bench planning|model``: latency benchmarks, figures for the README.

Each target lives in ``smallobstacle/benchmarks/<target>.py`` with
``add_arguments(parser)`` and ``run(args) -> dict``; the dict is the JSON report.
Only the chosen target is imported, so ``bench planning`` never loads torch.
"""

from __future__ import annotations

import argparse
import importlib

from smallobstacle.commands._common import emit

TARGETS = {
    "planning": "the back half (morphology, destination, APF) at 640x480",
    "model": "the two-stage network (stage 1, flow + warp, ROI, stage 2)",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("target", choices=TARGETS,
                        help="; ".join(f"{k}: {v}" for k, v in TARGETS.items()))
    parser.add_argument("options", nargs=argparse.REMAINDER,
                        help="the target's own options (smallobstacle bench TARGET --help)")


def run(args: argparse.Namespace) -> int:
    module = importlib.import_module(f"smallobstacle.benchmarks.{args.target}")
    parser = argparse.ArgumentParser(prog=f"smallobstacle bench {args.target}",
                                     description=TARGETS[args.target])
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    module.add_arguments(parser)
    options = parser.parse_args(args.options)
    emit(module.run(options), options.json)
    return 0
