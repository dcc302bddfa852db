"""``smallobstacle adapt --source SRC --out MODEL``: label a user's recording, fine-tune on it.

One command for a user with a recording and no labels (issue 34):

1. **label**: every frame of ``--source`` labelled from geometry alone, carried back from
   nearer views where the frames have poses (``smallobstacle label``, into ``WORK/labels``);
2. **hold back** the last fifth of the labelled recording
   (:func:`smallobstacle.labelling.holdout.split_holdout`: ``WORK/train``, ``WORK/holdout``);
3. **before**: the starting model (``--init``, default the shipped one) scored on the
   held-back frames against their geometry labels (:func:`smallobstacle.commands.eval.evaluate`);
4. **fine-tune**: ``smallobstacle train --stage joint --init MODEL --data WORK/train``
   (255 out of every loss; ``--mix DATA:SHARE`` draws that share of every batch from a
   labelled dataset; ``--keep W`` pulls the outputs where a label is 255 towards the
   starting model's, :func:`smallobstacle.training.losses.keep_loss`), in ``WORK/train-run``;
5. **after**: the fine-tuned model scored as in 3; ``--out`` written as the shipped
   model is (:func:`smallobstacle.segmenters.network.save_model`: the config inside,
   ``MODEL.sha256`` beside it), which ``--model`` takes everywhere.

The held-back frames are judged against geometry labels because a user has nothing else:
the scores say how far the model agrees with what geometry is sure of (the near field,
the floor and what stands on it), not how it does where geometry labels nothing (ignore,
255: the far field, flat non-road). The summary says so.

``--minutes M`` is the budget of everything after the labelling: the training cache,
both scorings and the fine-tuning, whose own minutes are what is left of M after the
cache, twice the first scoring and ``RESERVE_S`` (the training ends its last step and
saves past its own minutes; the second scoring may take a little longer than the first;
at least ``MIN_TRAIN_MINUTES``). ``WORK`` (default
``MODEL`` without its suffix + ``.adapt/``) keeps each step's output and ``adapt.json``,
the record of the steps done; ``--resume`` continues an interrupted run of the same
command from the step it stopped in (the labelling and the training resume inside).
``WORK`` must be new, empty or an earlier adapt run; ``--out`` must not exist unless
``--resume`` (it is written last).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from pathlib import Path

from smallobstacle.commands._common import emit, output_file
from smallobstacle.commands.label import SOURCE_HELP, add_label_options
from smallobstacle.frame import InputError

GENERATOR = "smallobstacle adapt"
MIN_TRAIN_MINUTES = 0.1
# seconds of --minutes kept back from the fine-tuning (measured: the training ran 1.3 s
# past its minutes, the whole run 1.6 s past a 30-minute budget without it)
RESERVE_S = 20.0
STEPS = ("label", "split", "before", "train", "after", "model")
# the fine-tuning recipe (train --set values over the starting model's config): from a
# trained model, a third of its learning rates and a short warm-up
RECIPE = {"lr_stage1": 1.0 / 3.0, "lr_stage2": 1.0 / 3.0}
WARMUP_STEPS = 20
# --keep's default weight: where the geometry labels are 255, the starting model's outputs
# are kept (losses.keep_loss). Measured (docs/adapt.md): in the shift world it held NOFP
# under the shipped model's (1.74 without it, 0.94 with it, shipped 1.05) at ODR 99.6 %;
# outdoors it kept the shipped model's ODR (83.0 % without it, 86.1 with it, shipped 86.1)
# and cut NOFP 0.44 -> 0.39.
KEEP = 1.0
WORSE_BY = 0.01      # an IoU or ODR this much lower after than before: said (worse_scores)
WORSE_NOFP = 0.1     # false obstacles per frame this much higher after than before
JUDGED = ("miou2", "odr", "nofp", "odr_refined", "nofp_refined")
CAVEAT = ("judged on the held-back last fifth of the recording against its geometry labels "
          "(a user has nothing else to judge by): how far the model agrees with what geometry "
          "is sure of, not how it does where geometry labels nothing (255)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--source", required=True, help=SOURCE_HELP)
    parser.add_argument("--out", required=True, metavar="MODEL",
                        help="the adapted model file to write (e.g. my-robot.safetensors)")
    parser.add_argument("--minutes", type=float, default=30.0, metavar="M",
                        help="budget after the labelling: cache, scoring and fine-tuning "
                             "(default 30)")
    parser.add_argument("--mix", default=None, metavar="DATA:SHARE",
                        help="draw SHARE (0 <= SHARE < 1) of every batch from the labelled "
                             "dataset DATA (e.g. simulated frames: what geometry cannot teach)")
    parser.add_argument("--keep", type=float, default=KEEP, metavar="W",
                        help="where a label is 255 (the far field), pull the outputs towards "
                             f"the starting model's, weight W (default {KEEP:g}; 0: off)")
    parser.add_argument("--init", default=None, metavar="MODEL",
                        help="the model to start from (default: the shipped model)")
    parser.add_argument("--work", default=None, metavar="DIR",
                        help="working folder (default: MODEL without suffix + '.adapt')")
    parser.add_argument("--resume", action="store_true",
                        help="continue an interrupted run of the same command")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads (default: torch's own choice)")
    add_label_options(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


# ----------------------------------------------------------------------- the record


def _settings(args: argparse.Namespace, init_sha: str) -> dict:
    """What must be equal for ``--resume`` to continue a run."""
    keep = ("source", "minutes", "mix", "keep", "every", "max_frames", "scenario", "sensor",
            "obstacle_height_m", "carry", "horizon_s", "fx", "fy", "cx", "cy", "rgb_topic",
            "depth_topic", "info_topic", "max_time_diff", "tum_depth_scale", "odom_topic",
            "odom_frame", "robot_frame")
    return {"init_sha256": init_sha, **{k: getattr(args, k) for k in keep}}


def claim_work(work: Path, resume: bool, settings: dict) -> dict:
    """The record of ``work`` (``adapt.json``): a fresh one for a new or empty folder; an
    earlier run's with ``resume`` and the same settings; anything else is refused and
    nothing is deleted."""
    record_path = work / "adapt.json"
    fresh = {"generator": GENERATOR, "settings": settings, "done": {}}
    if not work.exists() or (work.is_dir() and not any(work.iterdir())):
        return fresh
    if not work.is_dir():
        raise InputError(f"--work {work}: a file, not a folder")
    try:
        record = json.loads(record_path.read_text())
    except (OSError, ValueError):
        record = None
    if not isinstance(record, dict) or record.get("generator") != GENERATOR:
        raise InputError(f"--work {work}: not empty and not an earlier `smallobstacle adapt` "
                         "run; nothing was changed: name a new or empty --work folder")
    if not resume:
        raise InputError(f"--work {work}: holds an earlier adapt run; add --resume to "
                         "continue it, or name another --out / --work")
    for key in sorted(set(settings) | set(record.get("settings", {}))):
        if settings.get(key) != record.get("settings", {}).get(key):
            raise InputError(f"--work {work}: the earlier run was made with other settings "
                             f"({key} differs); --resume continues only the same command")
    return record


def _save(work: Path, record: dict) -> None:
    work.mkdir(parents=True, exist_ok=True)
    tmp = work / "adapt.json.partial"
    tmp.write_text(json.dumps(record, indent=1) + "\n")
    tmp.replace(work / "adapt.json")


def _judged(report: dict) -> dict:
    return {k: report.get(k) for k in JUDGED} | {
        "road_iou": (report.get("iou2") or {}).get("road"),
        "obstacle_iou": (report.get("iou2") or {}).get("obstacle"),
        "frames": report.get("frames"), "seconds": report.get("seconds")}


def worse_scores(before: dict, after: dict) -> list[str]:
    """The judged scores on which the fine-tuned model agrees *less* with the held-back
    geometry labels than the starting model: an IoU or an ODR down by more than
    :data:`WORSE_BY` (fractions), a NOFP up by more than :data:`WORSE_NOFP` (per frame).
    Scores missing on either side are left out."""
    worse = []
    for key in ("miou2", "road_iou", "obstacle_iou", "odr", "odr_refined"):
        b, a = before.get(key), after.get(key)
        if b is not None and a is not None and a < b - WORSE_BY:
            worse.append(key)
    for key in ("nofp", "nofp_refined"):
        b, a = before.get(key), after.get(key)
        if b is not None and a is not None and a > b + WORSE_NOFP:
            worse.append(key)
    return worse


def _table(before: dict, after: dict) -> str:
    rows = [("mIoU2", "miou2", 100, 1), ("road IoU", "road_iou", 100, 1),
            ("obstacle IoU", "obstacle_iou", 100, 1), ("ODR (%)", "odr", 100, 1),
            ("NOFP (per frame)", "nofp", 1, 2), ("ODR refined (%)", "odr_refined", 100, 1),
            ("NOFP refined", "nofp_refined", 1, 2)]

    def cell(d: dict, key: str, scale: float, digits: int) -> str:
        v = d.get(key)
        return "-" if v is None else f"{v * scale:.{digits}f}"
    width = max(len(r[0]) for r in rows)
    lines = [f"  {'':<{width}}  {'before':>8}  {'after':>8}"]
    lines += [f"  {name:<{width}}  {cell(before, k, s, d):>8}  {cell(after, k, s, d):>8}"
              for name, k, s, d in rows]
    return "\n".join(lines)


# ------------------------------------------------------------------------------ steps


def _label_args(args: argparse.Namespace, out: Path, resume: bool) -> argparse.Namespace:
    values = {k: v for k, v in vars(args).items() if k not in ("out", "resume", "json")}
    return argparse.Namespace(**{**values, "out": str(out), "resume": resume, "json": False,
                                 "overlays": 3})


def _score(model: str | None, data: Path, progress: bool) -> dict:
    from smallobstacle.commands.eval import evaluate
    from smallobstacle.segmenters.network import NetworkSegmenter

    segmenter = NetworkSegmenter.from_model(model)
    t0 = time.perf_counter()
    report, evaluator = evaluate(segmenter, segmenter.config, str(data), progress=progress)
    iou = evaluator.stage2.iou()[:3]                 # road, obstacle, others (NaN: absent)
    names = ("road", "obstacle", "others")
    return {**report, "iou2": {name: None if math.isnan(v) else round(float(v), 4)
                               for name, v in zip(names, iou, strict=True)},
            "seconds": round(time.perf_counter() - t0, 1)}


def _train_args(args: argparse.Namespace, config: Path, init: str, data: Path, out: Path,
                minutes: float, resume: bool) -> argparse.Namespace:
    return argparse.Namespace(config=str(config), stage="joint", data=[str(data)], val=None,
                              out=str(out), cache=None, epochs=None, minutes=minutes,
                              resume=resume, set=[], init=init, init_parts=None,
                              mix=[args.mix] if args.mix else None, keep=args.keep,
                              device="cpu",
                              threads=args.threads, no_progress=args.no_progress, json=False)


def fine_tune_config(config: dict) -> dict:
    """The starting model's config with the fine-tuning recipe (:data:`RECIPE`)."""
    import copy

    cfg = copy.deepcopy(config)
    train = cfg.setdefault("train", {})
    for key, factor in RECIPE.items():
        train[key] = float(train.get(key, 1e-3)) * factor
    train["warmup_steps"] = min(int(train.get("warmup_steps", 0)), WARMUP_STEPS)
    return cfg


def run(args: argparse.Namespace) -> int:
    import yaml

    from smallobstacle.commands.label import label_source
    from smallobstacle.commands.train import build_caches, parse_mix, train_model
    from smallobstacle.labelling.holdout import split_holdout
    from smallobstacle.models.config import model_config
    from smallobstacle.segmenters.network import DEFAULT_MODEL, load_model, save_model
    from smallobstacle.training.trainer import train_config

    if not (math.isfinite(args.minutes) and args.minutes > 0):
        raise InputError(f"--minutes must be positive, got {args.minutes}")
    if args.threads is not None and args.threads < 1:
        raise InputError(f"--threads must be at least 1, got {args.threads}")
    out = Path(args.out)
    if out.exists() and not args.resume:
        raise InputError(f"--out {out}: exists; name a new model file (or --resume)")
    init = str(args.init) if args.init else str(DEFAULT_MODEL)
    if out.resolve() == Path(init).resolve():
        raise InputError(f"--out {out}: that is the model adapt starts from")
    output_file(out, "--out")
    init_cfg, _, init_sha = load_model(init)           # a bad --init fails now
    parse_mix([args.mix] if args.mix else None)         # and a bad --mix
    work = Path(args.work) if args.work else out.with_name(out.stem + ".adapt")
    record = claim_work(work, args.resume, _settings(args, init_sha))
    done = record["done"]
    progress = not args.no_progress
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)

    def step(name: str, value: dict) -> None:
        done[name] = value
        _save(work, record)
        print(f"adapt: {name} done", file=sys.stderr)

    labels, train_dir, holdout = work / "labels", work / "train", work / "holdout"
    if "label" not in done:
        t0 = time.perf_counter()
        summary = label_source(_label_args(args, labels, resume=labels.is_dir()))
        step("label", {"seconds": round(time.perf_counter() - t0, 1),
                       **{k: summary[k] for k in ("frames_read", "frames_written",
                                                  "skipped_no_plane", "mounting", "carry",
                                                  "quality", "quality_carried")}})
    clock = time.perf_counter()                          # the --minutes budget from here
    spent = float(done.get("spent_s", 0.0))

    def elapsed() -> float:
        return spent + time.perf_counter() - clock

    if "split" not in done:
        step("split", split_holdout(labels, train_dir, holdout))
    run_dir = work / "train-run"
    config_path = work / "config.yaml"
    if "before" not in done:
        cfg = fine_tune_config(init_cfg)
        config_path.write_text(yaml.safe_dump(cfg, sort_keys=False))
        t0 = time.perf_counter()
        # built before the fine-tuning's budget is set, so that its time is known
        # (train finds it built)
        build_caches(_train_args(args, config_path, init, train_dir, run_dir, 1.0, False),
                     model_config(cfg), train_config(cfg), progress)
        cache_s = time.perf_counter() - t0
        before = _score(init, holdout, progress)
        record["spent_s"] = elapsed()
        step("before", {"report": before, "cache_seconds": round(cache_s, 1)})
    if "train" not in done:
        plan = done.get("train_minutes")
        if plan is None:                                 # what is left after two scorings
            left = (60.0 * args.minutes - elapsed() - done["before"]["report"]["seconds"]
                    - RESERVE_S)
            plan = done["train_minutes"] = round(max(MIN_TRAIN_MINUTES, left / 60.0), 3)
            _save(work, record)
        resume = (run_dir / "checkpoint").is_dir() and any((run_dir / "checkpoint").iterdir())
        summary = train_model(_train_args(args, config_path, init, train_dir, run_dir, plan,
                                          resume))
        record["spent_s"] = elapsed()
        step("train", summary)
    trained = run_dir / "model.safetensors"
    if "after" not in done:
        after = _score(str(trained), holdout, progress)
        record["spent_s"] = elapsed()
        step("after", {"report": after})
    if "model" not in done or not out.is_file():
        config, net, _ = load_model(trained)
        config["name"] = f"{config.get('name') or 'model'}, adapted to {args.source}"
        sha = save_model(net, config, out)
        step("model", {"path": str(out), "sha256": sha})
    before_j = _judged(done["before"]["report"])
    after_j = _judged(done["after"]["report"])
    print(f"adapt: {CAVEAT}\n{_table(before_j, after_j)}", file=sys.stderr)
    worse = worse_scores(before_j, after_j)
    if worse:
        logging.getLogger(__name__).warning(
            "the adapted model agrees less than the starting one with the held-back "
            "frames' geometry labels (%s): the fine-tuning may have lost more than it "
            "learned; keep the starting model, or compare both with `smallobstacle eval` "
            "on labelled frames of this world (a larger --mix share keeps more of it)",
            ", ".join(worse))
    emit({"model": str(out), "sha256": done["model"]["sha256"], "work": str(work),
          "init": init, "init_sha256": init_sha, "source": args.source,
          "label": done["label"], "split": done["split"],
          "train": {k: done["train"].get(k) for k in ("steps", "epochs", "stopped_by",
                                                      "elapsed_s", "images", "mix_images",
                                                      "keep")},
          "train_minutes": done["train_minutes"],
          "minutes": args.minutes, "spent_after_label_s": round(record["spent_s"], 1),
          "label_seconds": done["label"]["seconds"],
          "holdout": {"before": before_j, "after": after_j, "worse": worse,
                      "judged": CAVEAT}}, args.json)
    return 0
