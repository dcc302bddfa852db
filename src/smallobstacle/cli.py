"""The one entry point: ``smallobstacle <command> ...``.

Each sub-command lives in ``smallobstacle/commands/<name>.py`` with two functions,
``add_arguments(parser)`` and ``run(args) -> int``, and is imported only when used,
so ``smallobstacle plan`` does not pay for importing torch. Errors a user can fix
(:class:`~smallobstacle.frame.InputError`) print one line and exit with code 2.

Commands that report take ``--json`` and then print exactly one JSON object as the
last line of stdout; :func:`emit` does that.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

from smallobstacle import __version__
from smallobstacle.config import DEFAULT_CONFIG
from smallobstacle.frame import InputError

COMMANDS: dict[str, str] = {
    "demo": "the main job on the shipped default, writes overlays, video and metrics",
    "run": "the pipeline on a source (a dataset folder, sim:indoor, sim:outdoor)",
    "plan": "the back half alone on a binary road image",
    "generate": "write simulated RGB-D sequences in the dataset format",
    "export": "export the network to ONNX",
    "bench": "latency benchmarks (planning, model)",
}


def emit(result: dict, as_json: bool) -> None:
    """Print ``result``: one JSON line when ``as_json``, else ``key: value`` lines."""
    if as_json:
        print(json.dumps(result, separators=(",", ":")))
        return
    for key, value in result.items():
        print(f"{key}: {json.dumps(value) if isinstance(value, (list, dict)) else value}")


def output_dir(path: str | Path, config: dict | None = None) -> Path:
    """Create the output folder ``path`` (clear :class:`InputError` if it cannot be) and,
    given the resolved ``config``, write it beside the outputs as ``config.yaml``."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        if config is not None:
            import yaml

            (out / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    except OSError as e:
        raise InputError(f"{out}: cannot write the output folder: {e.strerror}") from None
    return out


def add_network_arguments(parser: argparse.ArgumentParser) -> None:
    """``--config``, ``--weights`` and ``--backbone-weights``, for every command that builds
    the two-stage network; read them back with :func:`network_config`."""
    parser.add_argument("--config", default=DEFAULT_CONFIG, help="bundled name or YAML path")
    parser.add_argument("--weights", default=None,
                        help="safetensors weights of the two-stage network (default: random)")
    parser.add_argument("--backbone-weights", default=None, metavar="FILE|DIR|hub",
                        help="ImageNet initialisation of the encoder branches: a torchvision "
                             ".pth/.safetensors file, a folder of them under torchvision's "
                             "names, or 'hub' (the torch hub cache); --weights load on top")


def network_config(args: argparse.Namespace) -> dict:
    """The config named by ``--config`` with ``--backbone-weights`` applied."""
    from smallobstacle.config import load_config, set_key

    cfg = load_config(args.config)
    if args.backbone_weights is not None:
        set_key(cfg, "model.backbone_weights", args.backbone_weights)
    return cfg


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s own arguments are loaded (all of them when None)."""
    parser = argparse.ArgumentParser(prog="smallobstacle", description=__doc__.splitlines()[0])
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
