"""The one entry point: ``smallobstacle <command> ...``.

Each sub-command lives in ``smallobstacle/commands/<name>.py`` with two functions,
``add_arguments(parser)`` and ``run(args) -> int``, and is imported only when used,
so ``smallobstacle plan`` does not pay for importing torch. Errors a user can fix
(:class:`~smallobstacle.frame.InputError`) print one line and exit with code 2.

Commands that report take ``--json`` and then print exactly one JSON object as the
last line of stdout (:func:`smallobstacle.commands._common.emit`). Helpers the
sub-commands share live in :mod:`smallobstacle.commands._common`; nothing imports this
module but the console script.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from smallobstacle import __version__
from smallobstacle.frame import InputError

DESCRIPTION = ("Small obstacle avoidance from RGB-D semantic segmentation (Hua, Nan & Lian): "
               "the two-stage network, morphology, local destination and APF path.")
COMMANDS: dict[str, str] = {
    "demo": "the main job on the shipped default, writes overlays, video and metrics",
    "run": "the pipeline on a source (a dataset folder, sim:indoor, sim:outdoor)",
    "plan": "the back half alone on a binary road image",
    "generate": "write simulated RGB-D sequences in the dataset format",
    "label": "label any RGB-D source from its geometry alone (a dataset for fine-tuning)",
    "adapt": "label a recording and fine-tune the model on it, judged before / after",
    "export": "export the network to ONNX",
    "eval": "the paper's tables (mIoU, ODR, NOFP, Hausdorff) on a dataset",
    "train": "train the two-stage network on datasets (checkpoints, --resume)",
    "bench": "latency benchmarks (planning, model)",
    "simulate": "closed-loop episodes in the simulated world, per perception mode",
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s own arguments are loaded (all of them when None)."""
    parser = argparse.ArgumentParser(prog="smallobstacle", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"smallobstacle {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="command")
    for name, help_text in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if command in (None, name):
            importlib.import_module(f"smallobstacle.commands.{name}").add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv[0] if argv and argv[0] in COMMANDS else "")
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    module = importlib.import_module(f"smallobstacle.commands.{args.command}")
    try:
        return int(module.run(args) or 0)
    except InputError as e:
        print(f"smallobstacle {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"smallobstacle {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
