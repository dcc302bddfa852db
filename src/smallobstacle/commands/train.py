"""``smallobstacle train``: train the two-stage network (Sec. 4.1) from a config.

    smallobstacle train --config compact --stage joint --data DIR [DIR ...] --out runs/x
                        [--val DIR] [--epochs N | --minutes M] [--resume] [--init MODEL]
                        [--mix DATA:SHARE] [--keep W]

Every ``--data`` source (a ``smallobstacle-v1`` folder, or any ``--source`` string with
labels) is read once into a cache at the network's input size (``--cache``, default
``OUT/cache``); training then reads only the cache. ``OUT`` gets ``checkpoint/``
(resumable with ``--resume``, also after ``kill -9``), ``metrics.csv``, ``curves.png``,
``model.safetensors`` (the model so far, with its config inside, fp16) and
``summary.json``. Under ``torchrun --nproc_per_node N -m smallobstacle train ...`` it
runs DistributedDataParallel (see :mod:`smallobstacle.training.trainer`).

The output folder is checked before the first step: it must be writable and its disk
must hold the cache and two checkpoints.

Fine-tuning on geometry labels (``smallobstacle label``'s folders: 255 wherever the
geometry is unsure, no flow files): ``--init MODEL`` starts from a trained model, 255 is
out of every loss (:mod:`smallobstacle.training.trainer`), and ``--mix DATA:SHARE`` (one
per run) draws ``SHARE`` (0 <= SHARE < 1) of every batch's samples, over the run, from
another labelled dataset (cached in ``CACHE/mix``; :func:`~smallobstacle.training.trainer.mix_count`
says how a small batch is rounded), so the model keeps what geometry cannot teach.
``--keep W`` keeps it another way: where a label is 255, the outputs are pulled towards
the starting model's own (distillation, weight ``W``;
:func:`~smallobstacle.training.losses.keep_loss`).
"""

from __future__ import annotations

import argparse
import logging
import shutil
import sys
from pathlib import Path

from smallobstacle.commands._common import (
    add_config_argument,
    add_set_argument,
    apply_sets,
    emit,
    output_dir,
)
from smallobstacle.frame import InputError

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser)
    parser.add_argument("--stage", default="joint", choices=("1", "2", "flow", "joint"),
                        help="what to train: stage 1, stage 2, the flow net, or all together")
    parser.add_argument("--data", nargs="+", required=True, metavar="SRC",
                        help="training data: smallobstacle-v1 folders (or labelled sources)")
    parser.add_argument("--val", nargs="*", default=None, metavar="SRC",
                        help="validation data scored at each checkpoint (curves.png)")
    parser.add_argument("--out", default="runs/train", help="output folder (default runs/train)")
    parser.add_argument("--cache", default=None, help="cache folder (default OUT/cache)")
    budget = parser.add_argument_group("budget (the first reached ends the run; default: "
                                       "the config's train.epochs)")
    budget.add_argument("--epochs", type=int, default=None)
    budget.add_argument("--minutes", type=float, default=None)
    parser.add_argument("--resume", action="store_true",
                        help="continue from OUT's last checkpoint")
    add_set_argument(parser, sections=None)
    parser.add_argument("--init", default=None, metavar="MODEL",
                        help="start from a model file (e.g. a stage-1 run's model.safetensors)")
    parser.add_argument("--init-parts", default=None, metavar="PARTS",
                        help="take only these parts (stage1, flow, stage2; comma-separated) "
                             "from --init MODEL, the rest start fresh; PART=FILE takes that "
                             "part from another model file, e.g. stage1=runs/a/model."
                             "safetensors,stage2=runs/b/model.safetensors joins two "
                             "stage-wise runs (default: every part of --init)")
    parser.add_argument("--mix", action="append", default=None, metavar="DATA:SHARE",
                        help="draw SHARE (0 <= SHARE < 1) of every batch's samples from the "
                             "labelled dataset DATA, e.g. simulated frames beside --data's "
                             "geometry labels (one --mix per run)")
    parser.add_argument("--keep", type=float, default=0.0, metavar="W",
                        help="with --init: where a label is 255 (the far field geometry does "
                             "not reach), pull the outputs towards the starting model's, "
                             "weight W (distillation; default 0: off)")
    parser.add_argument("--device", default="cpu", help="torch device (cpu, cuda, cuda:1)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads (default: torch's own choice)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


def _check_disk(out: Path, frames_hint: int, size: tuple[int, int]) -> None:
    """Fail before the first step when ``out`` is not writable or its disk too full."""
    probe = out / ".write-test"
    try:
        probe.write_bytes(b"0" * 4096)
        probe.unlink()
    except OSError as e:
        raise InputError(f"{out}: cannot write there: {e.strerror}") from None
    need = frames_hint * size[0] * size[1] * 13 + 400 * 2**20  # cache + checkpoints
    free = shutil.disk_usage(out).free
    if free < need:
        raise InputError(f"{out}: {free / 2**20:.0f} MiB free, training needs about "
                         f"{need / 2**20:.0f} MiB (cache and checkpoints)")


def run(args: argparse.Namespace) -> int:
    result = train_model(args)
    if result is not None:
        emit(result, args.json)
    return 0


def train_model(args: argparse.Namespace) -> dict | None:
    """The training run ``args`` describe; returns its summary (None on ranks other than
    0 of a distributed run)."""
    import torch

    from smallobstacle.config import load_config
    from smallobstacle.models.config import model_config
    from smallobstacle.segmenters.network import build_two_stage, load_model, load_weights
    from smallobstacle.sources import open_source
    from smallobstacle.training.data import VAL
    from smallobstacle.training.trainer import check_keep, distributed, train, train_config

    if args.epochs is not None and args.epochs < 1:
        raise InputError(f"--epochs must be at least 1, got {args.epochs}")
    if args.minutes is not None and not args.minutes > 0:
        raise InputError(f"--minutes must be positive, got {args.minutes}")
    keep = args.keep
    check_keep(keep)
    if keep and args.init is None and args.init_parts is None:
        raise InputError("--keep: distils the starting model, so it needs --init MODEL")
    if args.threads is not None:
        if args.threads < 1:
            raise InputError(f"--threads must be at least 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise InputError(f"--device {args.device}: no CUDA GPU is available here")
    cfg = load_config(args.config)
    cfg = apply_sets(cfg, args.set, sections=None)
    mc = model_config(cfg)
    train_config(cfg)  # a bad train section fails now, not after the cache
    sources = [open_source(s) for s in args.data]  # every --data is checked up front
    mix_data, mix_share, mix_frames = parse_mix(args.mix)  # and --mix
    for spec in args.val or ():
        open_source(spec)  # and every --val, before any cache is built
    tc = train_config(cfg)
    rank, world = distributed()
    known = [s.count for s in sources if getattr(s, "count", None) is not None]
    if len(known) == len(sources) and sum(known) < tc.batch_size * world:
        raise InputError(f"{sum(known)} frames in --data for {world} process(es): fewer than "
                         f"one batch of {tc.batch_size}; lower train.batch_size")
    out = Path(args.out)
    if args.resume and not out.is_dir():
        raise InputError(f"{out}: --resume, but there is no such folder")
    if rank == 0:
        output_dir(out, cfg, args.config)
        frames_hint = (sum(known) if len(known) == len(sources) else 2000) + (
            (mix_frames or 2000) if mix_data is not None else 0)
        _check_disk(out, frames_hint, mc.size)
    if world > 1:
        torch.distributed.init_process_group("nccl" if args.device.startswith("cuda")
                                             else "gloo")
    # rank 0 builds the caches; the others wait for it, then open them
    if rank == 0:
        cache, mix = build_caches(args, mc, tc, progress=not args.no_progress)
    if world > 1:
        torch.distributed.barrier()
    if rank != 0:
        cache, mix = build_caches(args, mc, tc, progress=False)
    val = None
    if args.val and rank == 0:  # inside the folder the user named
        val = cache_builder(args, mc, tc)(args.val, cache_root(args) / VAL,
                                          not args.no_progress)

    parts = _init_parts(args)
    if parts is not None:
        net = build_two_stage(mc)  # the parts not taken: ImageNet or random, as configured
        _take_parts(net, parts)
    elif args.init is not None:
        init_cfg, net, _ = load_model(args.init) if _is_model(args.init) else (None, None, None)
        if net is None:
            net = build_two_stage(mc)
            load_weights(net, args.init)
        elif model_config(init_cfg) != mc:
            raise InputError(f"{args.init}: a model of another architecture than "
                             f"--config {args.config} (--init-parts takes the parts that fit)")
    else:
        net = build_two_stage(mc)  # ImageNet encoders when model.backbone_weights says so
    summary = train(cfg, net, cache, out, stage=args.stage, epochs=args.epochs,
                    minutes=args.minutes, resume=args.resume, val=val, device=args.device,
                    progress=not args.no_progress, mix=mix, mix_share=mix_share, keep=keep)
    if world > 1:
        torch.distributed.destroy_process_group()
    if rank != 0:
        return None
    return {**summary, "out": str(out), "model": str(out / "model.safetensors"),
            "metrics": str(out / "metrics.csv"), "curves": str(out / "curves.png"),
            "frames": len(cache)}


def cache_root(args: argparse.Namespace) -> Path:
    """The run's cache folder: ``--cache``, else ``OUT/cache``."""
    return Path(args.cache) if args.cache else Path(args.out) / "cache"


def cache_builder(args: argparse.Namespace, mc, tc):
    """``build(specs, root, progress) -> cache`` for this run: the frames at the
    network's size (:func:`~smallobstacle.training.data.build_cache`), or with
    ``train.stage2_crops`` the ROI cut-outs (:mod:`smallobstacle.training.crops`, stage 2
    alone)."""
    from smallobstacle.training.data import build_cache

    if not tc.stage2_crops:
        return lambda specs, root, progress: build_cache(specs, root, mc.size, mc.scene,
                                                         progress=progress,
                                                         hha_mounting=mc.hha_mounting)
    if args.stage != "2" or mc.stage2.roi_crop is None:
        raise InputError("train.stage2_crops: trains stage 2 alone (--stage 2) on its "
                         "model.stage2.roi_crop cut-outs; this run has --stage "
                         f"{args.stage}, roi_crop {mc.stage2.roi_crop}")
    from smallobstacle.training.crops import CROPS, build_crop_cache

    return lambda specs, root, progress: build_crop_cache(
        specs, Path(root) / CROPS, mc.stage2.roi_crop, progress, mc.hha_mounting)


def build_caches(args: argparse.Namespace, mc, tc, progress: bool) -> tuple:
    """``(cache, mix)``: ``--data``'s cache and ``--mix``'s (None without it; cached in
    ``CACHE/mix``, read the way ``--data`` is), built or found up to date."""
    from smallobstacle.training.data import MIX

    build = cache_builder(args, mc, tc)
    root = cache_root(args)
    cache = build(args.data, root, progress)
    mix_data, _, _ = parse_mix(args.mix)
    mix = None if mix_data is None else build([mix_data], root / MIX, progress)
    return cache, mix


def parse_mix(values: list[str] | None) -> tuple[str | None, float, int | None]:
    """``--mix DATA:SHARE`` → ``(DATA, SHARE, frames)`` (frames: DATA's count, None when
    unknown), checked before any cache is built: one ``--mix``, ``0 <= SHARE < 1``, DATA a
    dataset with stage-2 label files; ``(None, 0.0, None)`` without ``--mix``. Mistakes
    are an :class:`InputError` in one line."""
    from smallobstacle.sources import open_source

    if not values:
        return None, 0.0, None
    if len(values) > 1:
        raise InputError(f"--mix given {len(values)} times: one mix dataset per run")
    text = values[0]
    data, sep, share = text.rpartition(":")  # DATA may hold colons itself (sim:indoor:3)
    if not sep or not data:
        raise InputError(f"--mix {text!r}: expected DATA:SHARE, e.g. data/sim-indoor:0.3")
    try:
        value = float(share)
    except ValueError:
        raise InputError(f"--mix {text!r}: SHARE {share!r} is not a number") from None
    if not 0.0 <= value < 1.0:
        raise InputError(f"--mix {text!r}: SHARE must be in [0, 1), got {share}")
    source = open_source(data)
    if "label" not in source.ground_truth or getattr(source, "count", None) == 0:
        raise InputError(f"--mix {data}: not a labelled dataset (no stage-2 label files)")
    return data, value, getattr(source, "count", None)


PARTS = ("stage1", "flow", "stage2")


def _init_parts(args: argparse.Namespace) -> dict[str, str] | None:
    """``{part: model file}`` from ``--init-parts`` (``PART`` takes ``--init``'s, ``PART=FILE``
    that file's); None: the whole ``--init`` model (or none)."""
    if args.init_parts is None:
        return None
    parts: dict[str, str] = {}
    for item in (p.strip() for p in args.init_parts.split(",")):
        if not item:
            continue
        part, sep, path = (s.strip() for s in item.partition("="))
        if part not in PARTS or (sep and not path):
            raise InputError(f"--init-parts {args.init_parts!r}: expected one or more of "
                             f"{', '.join(PARTS)} (or PART=MODEL), comma-separated")
        if not sep and args.init is None:
            raise InputError(f"--init-parts {part}: takes {part} from --init MODEL: name "
                             f"--init, or write {part}=MODEL")
        parts[part] = path if sep else args.init
    if not parts:
        raise InputError(f"--init-parts {args.init_parts!r}: expected one or more of "
                         f"{', '.join(PARTS)}, comma-separated")
    return parts


def _take_parts(net, parts: dict[str, str]) -> None:
    """Copy each part of its model file into ``net``; each must fit exactly."""
    from smallobstacle.segmenters.network import load_model

    models = {}
    for part, path in parts.items():
        if path not in models:
            if not _is_model(path):
                raise InputError(f"{path}: --init-parts needs a model file (weights with "
                                 "their config)")
            models[path] = load_model(path)[1]
        try:
            getattr(net, part).load_state_dict(getattr(models[path], part).state_dict())
        except RuntimeError:
            raise InputError(f"{path}: its {part} has another architecture than this "
                             "config's (take the parts that fit)") from None
    fresh = [p for p in PARTS if p not in parts]
    print("--init: " + "; ".join(f"{part} from {path}" for part, path in parts.items())
          + (f"; {', '.join(fresh)} start{'s' if len(fresh) == 1 else ''} fresh"
             if fresh else ""), file=sys.stderr)


def _is_model(path: str) -> bool:
    """Whether ``path`` is a model file (weights with their config), not bare weights."""
    from safetensors import safe_open

    from smallobstacle.segmenters.network import MODEL_FORMAT

    try:
        with safe_open(str(path), framework="pt") as f:
            return (f.metadata() or {}).get("format") == MODEL_FORMAT
    except Exception:
        return False
