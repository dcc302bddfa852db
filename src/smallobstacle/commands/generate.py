"""``smallobstacle generate``: write simulated RGB-D sequences in the dataset format.

Either a benchmark split, ``--split sim-indoor-test --out DIR`` (the table in
``smallobstacle.sim.generate``; ``shift-adapt`` / ``shift-eval``: the shift world's
unlabelled recording and its evaluation split), or a free-form set, ``--scenario indoor
--sequences 4 --frames 30 --seed 7 [--width 640 --height 480] [--world-split
test|shift] [--blur]``.
Rerunning the same command resumes an interrupted run.
"""

from __future__ import annotations

import argparse

from smallobstacle.commands._common import emit
from smallobstacle.frame import InputError

FREE_FORM = ("scenario", "sequences", "frames", "seed", "width", "height", "world_split",
             "blur")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--split", help="benchmark split: sim-{indoor,outdoor}-{train,test},"
                        " sim-{indoor,outdoor}-test-blur, or the shift world's shift-adapt "
                        "(unlabelled) and shift-eval")
    parser.add_argument("--out", required=True, help="output dataset folder")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--scenario", help="free-form: indoor or outdoor")
    parser.add_argument("--sequences", type=int, help="free-form: sequences (default 2)")
    parser.add_argument("--frames", type=int, help="free-form: frames per sequence (default 30)")
    parser.add_argument("--seed", type=int, help="free-form: seed (default 0)")
    parser.add_argument("--width", type=int, help="free-form: image width (default 640)")
    parser.add_argument("--height", type=int, help="free-form: image height (default 480)")
    parser.add_argument("--world-split", help="free-form: train, test or shift world "
                        "(default train)")
    parser.add_argument("--blur", action="store_true", default=None,
                        help="free-form: physically rendered motion blur")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


def run(args: argparse.Namespace) -> int:
    from smallobstacle.sim.generate import SPLITS, generate

    given = [name for name in FREE_FORM if getattr(args, name) is not None]
    if args.split is not None:
        if args.split not in SPLITS:
            raise InputError(f"unknown split {args.split!r}; expected one of "
                             f"{', '.join(SPLITS)}")
        if given:
            raise InputError(f"--split fixes its own settings; drop --{given[0].replace('_', '-')}"
                             " (or use --scenario for a free-form set)")
        sp = SPLITS[args.split]
        settings = dict(scenario=sp.scenario, sequences=sp.sequences, frames=sp.frames,
                        seed=sp.seed, split_kind=sp.world_split, width=sp.width,
                        height=sp.height, blur=sp.blur, labelled=sp.labelled)
    elif args.scenario is not None:
        settings = dict(scenario=args.scenario,
                        sequences=2 if args.sequences is None else args.sequences,
                        frames=30 if args.frames is None else args.frames,
                        seed=0 if args.seed is None else args.seed,
                        split_kind=args.world_split or "train",
                        width=640 if args.width is None else args.width,
                        height=480 if args.height is None else args.height,
                        blur=bool(args.blur))
    else:
        raise InputError("give --split NAME or --scenario indoor|outdoor")
    result = generate(args.out, workers=args.workers, split=args.split,
                      progress_bar=not args.no_progress, **settings)
    emit({"out": result.out, "split": args.split, "frames_written": result.frames_written,
          "frames_skipped": result.frames_skipped, "seconds": round(result.seconds, 3),
          "fps": round(result.fps, 3)}, args.json)
    return 0
