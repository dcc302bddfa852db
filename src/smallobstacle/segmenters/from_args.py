"""The network segmenter that command-line arguments name: ``--model``, ``--config``,
``--weights`` and the run-time options (``--roi-crop``, ``--one-stage``, ...,
``--backend``, ``--precision``, ``--onnx-dir``), read back into a
:class:`~smallobstacle.segmenters.network.NetworkSegmenter`.

Shared by the sub-commands (through :mod:`smallobstacle.commands._common`, which
re-exports these names) and the ROS 2 node (:mod:`smallobstacle.ros2.node`), so both
offer the same flags with the same meaning; it sits below both (argparse, the config
and the segmenters; the network module is imported only when a segmenter is built).
"""

from __future__ import annotations

import argparse

from smallobstacle.config import DEFAULT_CONFIG
from smallobstacle.frame import InputError

BACKENDS = ("torch", "onnxruntime")


def add_config_argument(parser: argparse.ArgumentParser) -> None:
    """The one ``--config NAME|PATH`` argument (a bundled config name or a YAML file)."""
    parser.add_argument("--config", default=DEFAULT_CONFIG, metavar="NAME|PATH",
                        help=f"bundled config name or YAML path (default: {DEFAULT_CONFIG})")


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
    parser.add_argument("--flow-source", choices=("network", "motion", "auto"), default=None,
                        help="the flow Eq. 1 propagates by: the flow network's, the camera's "
                             "motion where frames carry poses (else the network's), or auto "
                             "(motion where it can, without a notice; model.flow.source; "
                             "default: the model's or config's own, auto)")
    if runtime:
        parser.add_argument("--precision", choices=("fp32", "fp16", "int8"), default="fp32",
                            help="fp16: torch's float16 autocast (--backend torch on a CUDA GPU; "
                                 "refused on a CPU, where it is slower than fp32); "
                                 "int8: onnxruntime's INT8 graphs (with --backend onnxruntime "
                                 "and --onnx-dir DIR written by smallobstacle export "
                                 "--precision int8)")
        parser.add_argument("--onnx-dir", default=None, metavar="DIR",
                            help="onnxruntime graphs of this model (smallobstacle export); "
                                 "default: float graphs exported to a temporary folder")


def add_backend_argument(parser: argparse.ArgumentParser) -> None:
    """``--backend torch|onnxruntime``: which runtime runs the network's graphs (read back
    by :func:`network_segmenter` through the caller's ``backend=args.backend``)."""
    parser.add_argument("--backend", choices=BACKENDS, default="torch")


def check_precision(precision: str, backend: str = "torch", device: str = "cpu",
                    device_flag: bool = False) -> None:
    """An :class:`InputError` for ``--precision fp16`` on the torch backend without a CUDA
    device: torch's float16 autocast on a CPU runs slower than float32 (3.5 s a frame of
    the shipped model against a loop of 0.1 s), never what a robot wants. ``device_flag``:
    the command has ``--device`` (the message then names it)."""
    if precision != "fp16" or backend != "torch":
        return
    import torch

    if torch.device(device).type == "cuda" and torch.cuda.is_available():
        return
    hint = ("--device cuda on a machine with a CUDA GPU" if device_flag else
            "--precision fp32 (this command runs the torch backend on the CPU)")
    raise InputError(f"--precision fp16: torch's float16 autocast is for a CUDA GPU; on a "
                     f"CPU it is slower than fp32 (seconds a frame): use {hint}")


def network_segmenter(args: argparse.Namespace, random_ok: bool = False, **kwargs):
    """The :class:`~smallobstacle.segmenters.network.NetworkSegmenter` the arguments name:
    ``--weights`` for ``--config``'s network; else ``--model`` (default: the shipped model)
    unless a ``--config`` other than the default is named without weights, which builds a
    randomly initialised network when ``random_ok`` (benchmarks, export) and is an
    :class:`InputError` otherwise. ``kwargs`` go to the segmenter (backend, device, ...);
    ``--precision fp16`` without a CUDA device is refused (:func:`check_precision`)."""
    from smallobstacle.segmenters.network import NetworkSegmenter, load_model

    if hasattr(args, "onnx_dir"):  # the run-time flags (add_network_arguments(runtime=True))
        kwargs = {"precision": args.precision, "onnx_dir": args.onnx_dir, **kwargs}
    check_precision(kwargs.get("precision", "fp32"), kwargs.get("backend", "torch"),
                    kwargs.get("device", "cpu"), hasattr(args, "device"))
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
    (``--roi-crop``, ``--obstacle-min-height-m``, ``--one-stage``, ``--no-propagation``,
    ``--flow-source``; a copy when any is given): they change how the weights run, never
    the weights."""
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
    if getattr(args, "flow_source", None) is not None:
        keys["model.flow.source"] = args.flow_source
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
