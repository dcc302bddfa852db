"""Helpers every sub-command uses: output, output folders and the network's arguments.

Sub-commands import from here, never from :mod:`smallobstacle.cli` (the entry point).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from smallobstacle.config import DEFAULT_CONFIG
from smallobstacle.frame import InputError


def emit(result: dict, as_json: bool) -> None:
    """Print ``result``: one JSON line when ``as_json``, else ``key: value`` lines."""
    if as_json:
        print(json.dumps(result, separators=(",", ":")))
        return
    for key, value in result.items():
        print(f"{key}: {json.dumps(value) if isinstance(value, (list, dict)) else value}")


def output_dir(path: str | Path, config: dict | None = None,
               config_source: str | Path | None = None) -> Path:
    """Create the output folder ``path`` (clear :class:`InputError` if it cannot be) and,
    given the resolved ``config``, write it beside the outputs as ``config.yaml``.

    ``config_source``: the ``--config`` the command read; when that file *is*
    ``path/config.yaml`` it is never overwritten (an :class:`InputError` instead)."""
    out = Path(path)
    target = out / "config.yaml"
    if (config is not None and config_source is not None and target.is_file()
            and Path(config_source).is_file()
            and target.resolve() == Path(config_source).resolve()):
        raise InputError(f"{target}: that is the --config being read; writing the resolved "
                         "config would overwrite it (choose another --out)")
    try:
        out.mkdir(parents=True, exist_ok=True)
        if config is not None:
            import yaml

            target.write_text(yaml.safe_dump(config, sort_keys=False))
    except OSError as e:
        raise InputError(f"{out}: cannot write the output folder: {e.strerror}") from None
    return out


def output_file(path: str | Path, flag: str) -> Path:
    """Check before any work that the file ``path`` (an output the user named with
    ``flag``) can be written: its folder is created if missing and probed with a
    temporary file; a folder at ``path`` or an unwritable place is an :class:`InputError`."""
    import tempfile

    p = Path(path)
    if p.is_dir():
        raise InputError(f"{flag} {p}: that is a folder; name a file")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=p.parent, prefix=".write-test-"):
            pass
    except OSError as e:
        raise InputError(f"{flag} {p}: cannot write there: {e.strerror}") from None
    return p


def add_config_argument(parser: argparse.ArgumentParser) -> None:
    """The one ``--config NAME|PATH`` argument (a bundled config name or a YAML file)."""
    parser.add_argument("--config", default=DEFAULT_CONFIG, metavar="NAME|PATH",
                        help=f"bundled config name or YAML path (default: {DEFAULT_CONFIG})")


BACK_HALF_SECTIONS = ("postprocess", "planning")


def add_set_argument(parser: argparse.ArgumentParser,
                     sections: tuple[str, ...] | None = BACK_HALF_SECTIONS) -> None:
    """The one ``--set KEY=VALUE ...`` argument: config values (YAML) over the config's,
    only under ``sections`` (``None``: any key); read them back with :func:`apply_sets`."""
    if sections is None:
        text = ("override config values, e.g. train.lr_stage2=0.001 "
                "train.stage2_class_weights=[1,6,1] (YAML values; the written config.yaml "
                "and the model carry them)")
    else:
        text = (f"override the back half's config values ({', '.join(sections)} keys), e.g. "
                "postprocess.mode=ground planning.fallback=none (YAML values; the network's "
                "own keys come with the model)")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", help=text)


def apply_sets(cfg: dict, items: list[str],
               sections: tuple[str, ...] | None = BACK_HALF_SECTIONS) -> dict:
    """A copy of ``cfg`` with each ``KEY=VALUE`` of ``items`` set (``VALUE`` read as YAML);
    an :class:`InputError` for a malformed item or a key outside ``sections``."""
    import copy

    import yaml

    from smallobstacle.config import set_key

    cfg = copy.deepcopy(cfg)
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise InputError(f"--set {item!r}: expected KEY=VALUE, e.g. "
                             f"{'postprocess.mode=ground' if sections else 'train.epochs=10'}")
        if sections is not None and key.split(".")[0] not in sections:
            raise InputError(f"--set {key}: only {', '.join(k + '.*' for k in sections)} keys "
                             "here (the network's keys come with the model)")
        try:
            set_key(cfg, key, yaml.safe_load(value))
        except yaml.YAMLError:
            raise InputError(f"--set {item!r}: the value is not valid YAML") from None
    return cfg


def add_network_arguments(parser: argparse.ArgumentParser, runtime: bool = True) -> None:
    """``--model``, ``--config``, ``--weights``, ``--backbone-weights`` and ``--roi-crop``,
    for every command that runs the two-stage network, and with ``runtime`` ``--precision``
    and ``--onnx-dir`` (the graphs onnxruntime runs); read them back with
    :func:`network_segmenter`."""
    parser.add_argument("--model", default=None, metavar="FILE",
                        help="a model file (weights with their config inside; default: the "
                             "shipped model, unless --config or --weights name another "
                             "network)")
    add_config_argument(parser)
    parser.add_argument("--weights", default=None,
                        help="safetensors weights for --config's network")
    parser.add_argument("--backbone-weights", default=None, metavar="FILE|DIR|hub",
                        help="ImageNet initialisation of the encoder branches: a torchvision "
                             ".pth/.safetensors file, a folder of them under torchvision's "
                             "names, or 'hub' (the torch hub cache); --weights load on top")
    parser.add_argument("--roi-crop", default=None, metavar="WxH|none",
                        help="stage 2 on the road ROI's box cut from the full-resolution "
                             "frame, resized to this pixel budget (model.stage2.roi_crop, "
                             "e.g. 480x240); 'none': the whole frame at the network's input "
                             "size, as the paper (default: the model's or config's own)")
    parser.add_argument("--one-stage", action="store_true",
                        help="stage 1's road alone (non-road inside its ROI = obstacle), "
                             "stage 2 not run: the ablation's one-stage row (model.stages=1)")
    parser.add_argument("--obstacle-min-height-m", default=None, metavar="M|none",
                        help="stage 2's obstacle pixels whose reading lies within M metres "
                             "of the ground plane become road (model.obstacle_min_height_m; "
                             "none: off; default: the model's or config's own)")
    parser.add_argument("--no-propagation", action="store_true",
                        help="do not propagate the previous frame's features by the flow "
                             "(Eq. 1): each frame on its own (model.flow.propagate=false)")
    if runtime:
        parser.add_argument("--precision", choices=("fp32", "fp16", "int8"), default="fp32",
                            help="fp16: torch's float16 autocast (--backend torch, for a GPU); "
                                 "int8: onnxruntime's INT8 graphs (with --backend onnxruntime "
                                 "and --onnx-dir DIR written by smallobstacle export "
                                 "--precision int8)")
        parser.add_argument("--onnx-dir", default=None, metavar="DIR",
                            help="onnxruntime graphs of this model (smallobstacle export); "
                                 "default: float graphs exported to a temporary folder")


def network_segmenter(args: argparse.Namespace, random_ok: bool = False, **kwargs):
    """The :class:`~smallobstacle.segmenters.network.NetworkSegmenter` the arguments name:
    ``--weights`` for ``--config``'s network; else ``--model`` (default: the shipped model)
    unless a ``--config`` other than the default is named without weights, which builds a
    randomly initialised network when ``random_ok`` (benchmarks, export) and is an
    :class:`InputError` otherwise. ``kwargs`` go to the segmenter (backend, device, ...)."""
    from smallobstacle.segmenters.network import NetworkSegmenter, load_model

    if hasattr(args, "onnx_dir"):  # the run-time flags (add_network_arguments(runtime=True))
        kwargs = {"precision": args.precision, "onnx_dir": args.onnx_dir, **kwargs}
    if args.weights is not None and args.model is not None:
        raise InputError("--model carries its own weights: name --model or --weights")
    if args.weights is not None or (args.model is None and args.config != DEFAULT_CONFIG):
        if args.weights is None and not random_ok:
            raise InputError(f"--config {args.config} needs --weights (a randomly initialised "
                             "network measures nothing); or name a --model")
        return NetworkSegmenter(with_runtime_options(network_config(args), args),
                                weights=args.weights, **kwargs)
    if args.backbone_weights is not None:
        raise InputError("--backbone-weights initialises a new network: name --config too")
    config, net, sha = load_model(args.model)  # run-time options keep the weights
    return NetworkSegmenter(with_runtime_options(config, args), net=net, model_sha256=sha,
                            **kwargs)


def parse_size(text: str) -> tuple[int, int] | None:
    """``"WxH"`` (pixels, any case) → ``(h, w)``; None when ``text`` is not of that form."""
    w, sep, h = text.lower().partition("x")
    try:
        return (int(h), int(w)) if sep else None
    except ValueError:
        return None


def with_roi_crop(cfg: dict, text: str | None) -> dict:
    """``cfg`` with ``model.stage2.roi_crop`` set from ``--roi-crop WxH|none`` (a copy;
    ``cfg`` itself when ``text`` is None). Stage 2 is fully convolutional, so a model's
    weights run at any budget; the budget is checked by the model config."""
    import copy

    from smallobstacle.config import set_key

    if text is None:
        return cfg
    crop = None if text.strip().lower() == "none" else parse_size(text)
    if crop is None and text.strip().lower() != "none":
        raise InputError(f"--roi-crop {text}: expected WIDTHxHEIGHT in pixels (e.g. "
                         "480x240) or none")
    cfg = copy.deepcopy(cfg)
    set_key(cfg, "model.stage2.roi_crop", None if crop is None else list(crop))
    return cfg


def with_runtime_options(cfg: dict, args: argparse.Namespace) -> dict:
    """``cfg`` with the run-time network options of :func:`add_network_arguments` applied
    (``--roi-crop``, ``--obstacle-min-height-m``, ``--one-stage``, ``--no-propagation``; a
    copy when any is given): they change how the weights run, never the weights."""
    import copy

    from smallobstacle.config import set_key

    cfg = with_roi_crop(cfg, getattr(args, "roi_crop", None))
    keys = {}
    height = getattr(args, "obstacle_min_height_m", None)
    if height is not None:
        keys["model.obstacle_min_height_m"] = (None if height.strip().lower() == "none"
                                               else _metres(height))
    if getattr(args, "one_stage", False):
        keys["model.stages"] = 1
    if getattr(args, "no_propagation", False):
        keys["model.flow.propagate"] = False
    if keys:
        cfg = copy.deepcopy(cfg)
        for key, value in keys.items():
            set_key(cfg, key, value)
    return cfg


def _metres(text: str) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not (math.isfinite(value) and value >= 0):
        raise InputError(f"--obstacle-min-height-m {text}: expected metres >= 0 or none")
    return value


def network_config(args: argparse.Namespace) -> dict:
    """The config named by ``--config`` with ``--backbone-weights`` applied."""
    from smallobstacle.config import load_config, set_key

    cfg = load_config(args.config)
    if args.backbone_weights is not None:
        set_key(cfg, "model.backbone_weights", args.backbone_weights)
    return cfg


def check_device(name: str) -> str:
    """``name`` (``--device``) if torch can run on that device here, else an
    :class:`InputError`: not a device name (``banana``), or a CUDA device on a machine
    without one (or without that many)."""
    import torch

    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        raise InputError(f"--device {name}: not a torch device (cpu, cuda, cuda:N)") from None
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise InputError(f"--device {name}: no CUDA GPU is available here")
        if device.index is not None and device.index >= count:
            raise InputError(f"--device {name}: this machine has {count} CUDA GPU(s)")
    elif device.type != "cpu":
        raise InputError(f"--device {name}: only cpu and cuda devices are supported")
    return name
