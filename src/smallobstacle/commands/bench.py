"""``smallobstacle bench planning|model``: latency benchmarks, figures for the README.

Each target lives in ``smallobstacle/benchmarks/<target>.py`` with
``add_arguments(parser)`` and ``run(args) -> dict``; the dict is the JSON report.
Only the chosen target is imported, so ``bench planning`` never loads torch.
``--json`` goes before or after the target (``bench --json planning`` or
``bench planning --json``); ``bench`` without a target is a one-line usage error that
lists the targets (exit code 2).
"""

from __future__ import annotations

import argparse
import importlib

from smallobstacle.commands._common import emit
from smallobstacle.frame import InputError

TARGETS = {
    "planning": "the back half (morphology, destination, APF) at 640x480",
    "model": "the two-stage network (stage 1, flow + warp, ROI, stage 2)",
    "morphology": "which true obstacles the morphology keeps, by size and distance",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    parser.add_argument("target", nargs="?", choices=TARGETS,
                        help="; ".join(f"{k}: {v}" for k, v in TARGETS.items()))
    parser.add_argument("options", nargs=argparse.REMAINDER,
                        help="the target's own options (smallobstacle bench TARGET --help)")


def run(args: argparse.Namespace) -> int:
    if args.target is None:
        raise InputError("which benchmark? usage: smallobstacle bench {" + ",".join(TARGETS)
                         + "} [--json] [options] — "
                         + "; ".join(f"{k}: {v}" for k, v in TARGETS.items()))
    module = importlib.import_module(f"smallobstacle.benchmarks.{args.target}")
    parser = argparse.ArgumentParser(prog=f"smallobstacle bench {args.target}",
                                     description=TARGETS[args.target])
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    module.add_arguments(parser)
    options = parser.parse_args(args.options)
    emit(module.run(options), options.json or args.json)
    return 0
