"""``smallobstacle bench planning|model``: latency benchmarks, figures for the README.

Each target lives in ``smallobstacle/benchmarks/<target>.py`` with
``add_arguments(parser)`` and ``run(args) -> dict``; the dict is the JSON report.
"""

from __future__ import annotations

import argparse
import importlib

from smallobstacle.cli import emit

TARGETS = {
    "planning": "the back half (morphology, destination, APF) at 640x480",
    "model": "the two-stage network (stage 1, flow + warp, ROI, stage 2)",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="target", metavar="target", required=True)
    for name, help_text in TARGETS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--json", action="store_true", help="print one JSON object last")
        importlib.import_module(f"smallobstacle.benchmarks.{name}").add_arguments(p)


def run(args: argparse.Namespace) -> int:
    report = importlib.import_module(f"smallobstacle.benchmarks.{args.target}").run(args)
    emit(report, args.json)
    return 0
