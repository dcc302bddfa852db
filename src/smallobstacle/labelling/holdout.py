"""The last fifth of a recording held back: one ``smallobstacle-v1`` folder cut in two.

``adapt`` fine-tunes on the first part of a labelled recording and judges the model
before and after on the rest, which it never trained on. The frames are taken in the
recording's order (the sequences as ``meta.json`` lists them, each from its first frame):
the first ``n - ceil(fraction * n)`` frames go to ``train``, the rest to ``holdout``.
A sequence the cut falls inside is split there: its frames before the cut keep their
numbers in ``train``, those after are renumbered from 0 in ``holdout`` (the same sequence
name in both), with their rows of ``poses.txt`` and their entries of the sequence's
``meta.json`` ``source_frames``. Frame files are hard links where the file system allows
(no copy of the images), else copies; both folders are written anew each time.

Later frames are the fairer test of a recording: the robot's next minutes, not frames
interleaved with the ones trained on (neighbouring frames are near copies of each other).
"""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

from smallobstacle.frame import InputError
from smallobstacle.sources.smallobs import SmallObsDataset, frame_file

HOLDOUT_FRACTION = 0.2       # "the last fifth of the recording"
FRAME_DIRS = ("rgb", "depth", "label", "scene", "instance", "flow", "path")


def _link(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:          # another file system, or links not allowed: a copy
        shutil.copy2(src, dst)


def _pose_lines(seq_dir: Path) -> tuple[list[str], list[str]] | None:
    """``(comment lines, pose rows)`` of ``seq_dir/poses.txt`` (None without one)."""
    path = seq_dir / "poses.txt"
    if not path.is_file():
        return None
    lines = path.read_text().splitlines()
    return ([ln for ln in lines if ln.startswith("#")],
            [ln for ln in lines if ln.strip() and not ln.startswith("#")])


def _write_part(root: Path, dst: Path, meta: dict, parts: list[tuple[str, int, int]]) -> int:
    """Write ``dst`` from ``(sequence, first, stop)`` ranges of the dataset at ``root``;
    returns its frame count."""
    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    frames = 0
    for name, first, stop in parts:
        src_dir, out_dir = root / name, dst / name
        for k in range(first, stop):
            for sub in FRAME_DIRS:
                src = frame_file(src_dir, sub, k)
                if src.is_file():
                    _link(src, frame_file(out_dir, sub, k - first))
        frames += stop - first
        poses = _pose_lines(src_dir)
        if poses is not None:
            comments, rows = poses
            (out_dir / "poses.txt").write_text("\n".join(comments + rows[first:stop]) + "\n")
        seq_meta_path = src_dir / "meta.json"
        if seq_meta_path.is_file():
            seq_meta = json.loads(seq_meta_path.read_text())
            if isinstance(seq_meta.get("source_frames"), list):
                seq_meta["source_frames"] = seq_meta["source_frames"][first:stop]
            (out_dir / "meta.json").write_text(json.dumps(seq_meta, indent=2) + "\n")
    (dst / "meta.json").write_text(json.dumps(
        {**meta, "sequences": [name for name, _, _ in parts]}, indent=2) + "\n")
    return frames


def split_holdout(root: str | Path, train: str | Path, holdout: str | Path,
                  fraction: float = HOLDOUT_FRACTION) -> dict:
    """Cut the dataset at ``root`` into ``train`` and ``holdout`` folders (module
    docstring). Returns ``{"train_frames", "holdout_frames", "cut": {"sequence",
    "frame"}}`` (the first held-back frame). A dataset of fewer than 5 frames cannot be
    cut in five: an :class:`InputError`."""
    root, train, holdout = Path(root), Path(train), Path(holdout)
    if not 0.0 < fraction < 1.0:
        raise InputError(f"hold-out fraction {fraction}: expected 0 < fraction < 1")
    dataset = SmallObsDataset(root)
    counts = [(s.name, len(s)) for s in dataset.sequences if len(s)]
    total = sum(n for _, n in counts)
    if total < 5:
        raise InputError(f"{root}: {total} labelled frame(s); holding back the last fifth "
                         "needs at least 5")
    cut = total - math.ceil(fraction * total)
    before, after, seen, at = [], [], 0, None
    for name, n in counts:
        if seen + n <= cut:
            before.append((name, 0, n))
        elif seen >= cut:
            after.append((name, 0, n))
        else:
            before.append((name, 0, cut - seen))
            after.append((name, cut - seen, n))
        if at is None and seen + n > cut:
            at = {"sequence": name, "frame": cut - seen}
        seen += n
    meta = {k: v for k, v in dataset.meta.items() if k != "sequences"}
    return {"train_frames": _write_part(root, train, {**meta, "holdout": "train"}, before),
            "holdout_frames": _write_part(root, holdout, {**meta, "holdout": "held back"},
                                          after),
            "cut": at}
