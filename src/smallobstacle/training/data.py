"""Training data: every frame of the named sources cached once at training resolution.

Reading a ``smallobstacle-v1`` frame costs far more than a training step can wait for
(its ``.flo`` file alone is 2.5 MB, 90 % of the frame's bytes, and the PNG decoding and
resizing take about half a step per image), so :func:`build_cache` reads each source
once, resizes every map to the network's input size with the same rules as
:func:`smallobstacle.models.preprocess.to_tensors` (RGB bilinear, depth and labels nearest,
flow bilinear with its values rescaled), and stores them as ``.npy`` files that
:class:`TrainCache` memory-maps:

============ ===================== ==========================================
file         shape, dtype          contents
============ ===================== ==========================================
rgb          (N, h, w, 3) uint8    colour
depth        (N, h, w) float16     metres, 0 = no reading
hha          (N, h, w, 3) uint8    HHA (:mod:`smallobstacle.geometry.hha`) against ``plane``
scene        (N, h, w) uint8       stage-1 ids in the *model's* class list (255 ignore)
label        (N, h, w) uint8       stage 2: 0 road, 1 obstacle, 2 others, 255 ignore
flow         (N, h, w, 2) float16  ``[dx, dy]`` px current → previous (0 where invalid)
flow_valid   (N, h, w) bool
plane        (N, 4) float32        the HHA ground plane ``[n_x, n_y, n_z, d]``, camera frame
plane_source (N,) uint8             where it came from: index into ``hha.PLANE_SOURCES``
prev         (N,) int32            index of the previous frame of the sequence, -1 none
anchor       (N,) bool             a training sample (False: only some frame's previous one)
============ ===================== ==========================================

A source whose frames carry their previous video frame in ``extras["prev_rgb"]`` /
``["prev_depth"]`` (Cityscapes' ``leftImg8bit_sequence``) gets that frame cached too,
unlabelled (``anchor`` False), as the previous frame of the annotated one; its flow is
unknown (``flow_valid`` False), so the pair trains propagation but not the flow loss.
The same holds for a sequence without flow files (the geometry-labelled folders of
``smallobstacle label``): each frame is paired with its predecessor in the sequence,
with ``flow_valid`` False. A frame without a previous one (the first of a sequence, or
one after an unreadable frame) is paired with itself by
:func:`smallobstacle.training.trainer.to_batch`, whose flow, zero, is exact.

Scene ids are mapped from each source's ``scene_classes`` to the model's by name
(:func:`smallobstacle.labels.scene_lut`), so one cache serves a model over both
scenarios; a class the model lacks that the source's ``road_scene_classes`` do not name
(the geometry labels' ``"not road"``) becomes :data:`~smallobstacle.labels.NOT_ROAD`
(254), which the trainer reads as *not road* (``losses.not_road_loss``).

``cache.json`` records what a cache was built from: the source strings, the size, the
classes and a fingerprint of the data itself (every file under each source's path with
its size and modification time, :func:`data_fingerprint`). A cache whose record differs
is rebuilt, with a line on stderr saying why; it is never silently reused. The arrays
are written into ``ROOT/.building`` and moved into place when complete, ``cache.json``
last, so an interrupted build leaves no cache that looks complete.

The cache never deletes what it did not write: a folder that holds anything but a
cache's own files (``cache.json``, the ``.npy`` arrays above, ``.building``, the
validation cache ``val/``, the ``--mix`` data's cache ``mix/`` and stage 2's cut-outs
``crops/``, :mod:`smallobstacle.training.crops`)
is refused with one line, so ``--cache`` pointed at a dataset
or a folder of notes leaves it as it was.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import shutil
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np
from tqdm import tqdm

from smallobstacle.frame import InputError
from smallobstacle.geometry.hha import DEFAULT_MOUNTING, PLANE_SOURCES, hha, hha_ground
from smallobstacle.geometry.plane import GroundPlaneTracker
from smallobstacle.labels import IGNORE, SCENE_CLASSES, scene_lut

CACHE_VERSION = 5  # 4: frames without a flow file are paired too; 5: NOT_ROAD scene ids
ARRAYS = ("rgb", "depth", "hha", "scene", "label", "flow", "flow_valid")
PER_FRAME = ("plane", "plane_source", "prev", "anchor")
FILES = (*(f"{k}.npy" for k in (*ARRAYS, *PER_FRAME)), "cache.json")
BUILDING = ".building"  # where a cache is written before it is moved into place
VAL = "val"  # the validation cache, inside the training cache's folder
MIX = "mix"  # the cache of train --mix's data, inside the training cache's folder
CROPS = "crops"  # stage 2's ROI cut-outs (training.crops), inside either cache's folder


def _resize(image: np.ndarray, size: tuple[int, int], interpolation: int) -> np.ndarray:
    if image.shape[:2] == size:
        return image
    return cv2.resize(image, (size[1], size[0]), interpolation=interpolation)


def resize_flow_np(flow: np.ndarray, valid: np.ndarray, size: tuple[int, int]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Flow ``(H, W, 2)`` px and validity ``(H, W)`` → at ``size = (h, w)`` in pixels of
    ``size`` (bilinear, ``dx`` × w/W, ``dy`` × h/H; valid where the nearest source pixel is)."""
    h, w = size
    flow = np.where(valid[..., None], np.nan_to_num(flow), 0).astype(np.float32)
    out = _resize(flow, size, cv2.INTER_LINEAR) * np.array(
        [w / flow.shape[1], h / flow.shape[0]], np.float32)
    ok = _resize(valid.astype(np.uint8), size, cv2.INTER_NEAREST).astype(bool)
    return out, ok


def source_scene_classes(source, frame) -> tuple[str, ...] | None:
    """The scene class names a source's ``scene`` ids refer to, if it says."""
    classes = getattr(source, "scene_classes", None) or frame.extras.get("scene_classes")
    return tuple(classes) if classes else None


@dataclass
class MappedCache:
    """The arrays of a built cache (memory-mapped, read-only, the names in ``KEYS``) and
    its description (``cache.json``)."""

    root: Path
    info: dict
    arrays: dict[str, np.ndarray]
    KEYS: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def open(cls, root: str | Path):
        root = Path(root)
        info_path = root / "cache.json"
        if not info_path.is_file():
            raise InputError(f"{info_path}: missing (not a training cache)")
        info = json.loads(info_path.read_text())
        return cls(root, info, {k: np.load(root / f"{k}.npy", mmap_mode="r") for k in cls.KEYS})


@dataclass
class TrainCache(MappedCache):
    """The frame cache: the arrays of the module docstring."""

    KEYS: ClassVar[tuple[str, ...]] = (*ARRAYS, *PER_FRAME)

    def __len__(self) -> int:
        return len(self.arrays["prev"])

    @property
    def anchors(self) -> np.ndarray:
        """Indices of the training samples (every labelled frame)."""
        return np.flatnonzero(self.arrays["anchor"])

    def sample(self, i: int) -> dict[str, np.ndarray]:
        """Frame ``i`` (and its previous frame, when it has one) as an augmentation sample:
        ``rgb``, ``depth`` (float32 m), ``hha`` (uint8), ``scene``, ``label`` and, with a
        previous frame, ``rgb_prev``, ``depth_prev``, ``hha_prev``, ``flow`` (float32),
        ``flow_valid``."""
        a = self.arrays
        out = {"rgb": np.array(a["rgb"][i]), "depth": a["depth"][i].astype(np.float32),
               "hha": np.array(a["hha"][i]),
               "scene": np.array(a["scene"][i]), "label": np.array(a["label"][i])}
        p = int(a["prev"][i])
        if p >= 0:
            out.update(rgb_prev=np.array(a["rgb"][p]),
                       depth_prev=a["depth"][p].astype(np.float32),
                       hha_prev=np.array(a["hha"][p]),
                       flow=a["flow"][i].astype(np.float32),
                       flow_valid=np.array(a["flow_valid"][i]))
        return out


def _spec_path(spec: str) -> Path | None:
    """The file or folder an ``open_source`` string reads (None: ``sim:`` and live)."""
    if Path(spec).exists():
        return Path(spec)
    for prefix in ("tum:", "sunrgbd:", "cityscapes:"):
        if spec.startswith(prefix):
            rest = spec[len(prefix):]
            for candidate in (rest, rest.rsplit(":", 1)[0]):
                if Path(candidate).exists():
                    return Path(candidate)
    return None


def data_fingerprint(spec: str) -> str:
    """SHA-256 over every file under the path ``spec`` reads (relative path, size and
    modification time, in sorted order): replacing or editing a dataset in place changes
    it. A spec without a path (``sim:indoor:3``, made by the code from its seed) is its
    own fingerprint."""
    path = _spec_path(str(spec))
    if path is None:
        return hashlib.sha256(str(spec).encode()).hexdigest()
    entries = []
    files = [path] if path.is_file() else sorted(
        Path(d) / f for d, _, names in os.walk(path) for f in names)
    for f in files:
        st = f.stat()
        entries.append(f"{f.relative_to(path) if f != path else f.name}\t{st.st_size}"
                       f"\t{st.st_mtime_ns}")
    return hashlib.sha256("\n".join(entries).encode()).hexdigest()


def _read_info(root: Path) -> dict | None:
    """``root/cache.json`` when it is a cache record of ours, else None."""
    try:
        info = json.loads((root / "cache.json").read_text())
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) and "version" in info and "frames" in info else None


def claim_cache_folder(root: Path) -> dict | None:
    """Check that ``root`` may hold a cache (new, empty, or only a cache's own files)
    and return its cache record, if any. Anything else is an :class:`InputError`: the
    cache never deletes or overwrites what it did not write."""
    if not root.exists():
        return None
    if not root.is_dir():
        raise InputError(f"{root}: --cache names a file, not a folder")
    info = _read_info(root)
    foreign = sorted(p.name for p in root.iterdir()
                     if p.name not in (*FILES, BUILDING, VAL, MIX, CROPS))
    if foreign and info is None:
        raise InputError(f"{root}: not a training cache and not empty (holds {foreign[0]!r}"
                         f"{f' and {len(foreign) - 1} more' if len(foreign) > 1 else ''}); "
                         "name a new or empty folder with --cache")
    return info


class _HHAEncoder:
    """HHA of each frame at the cache size, against the ground plane the run-time rule
    gives (:func:`smallobstacle.geometry.hha.hha_ground`: the tracker over the sequence,
    the frame's mounting, the default), so training sees the tracker's errors."""

    def __init__(self, size: tuple[int, int], default_mounting: tuple[float, float]) -> None:
        self.size, self.default_mounting = size, default_mounting
        self.tracker = GroundPlaneTracker()

    def __call__(self, depth: np.ndarray, small_depth: np.ndarray, frame) -> dict:
        plane, source = hha_ground(depth, frame.intrinsics, self.tracker,
                                   (frame.camera_height_m, frame.camera_pitch_deg),
                                   self.default_mounting)
        h, w = self.size
        k = frame.intrinsics.scaled(w / depth.shape[1], h / depth.shape[0])
        return {"hha": hha(small_depth, k, plane),
                "plane": np.array([*plane.normal, plane.offset], np.float32),
                "plane_source": PLANE_SOURCES.index(source)}


def build_cache(specs: list[str], root: str | Path, size: tuple[int, int],
                model_scene: str, progress: bool = True,
                hha_mounting: tuple[float, float] = DEFAULT_MOUNTING) -> TrainCache:
    """Read every frame of the sources ``specs`` (``open_source`` strings) into a cache at
    ``root`` for a network input ``size = (h, w)`` and the stage-1 classes of
    ``model_scene`` (a key of :data:`smallobstacle.labels.SCENE_CLASSES`); reuse the cache
    already there when it was built from the same inputs and the same data (see the
    module docstring), else rebuild it and say why on stderr. ``hha_mounting``: the
    config's ``model.hha_mounting``, the HHA plane where none is tracked or known."""
    from smallobstacle.sources import open_source

    root = Path(root)
    want = {"version": CACHE_VERSION, "sources": [str(s) for s in specs],
            "size": list(size), "scene_classes": list(SCENE_CLASSES[model_scene]),
            "data": [data_fingerprint(str(s)) for s in specs],
            "hha_mounting": [float(v) for v in hha_mounting]}
    info = claim_cache_folder(root)
    if info is not None:
        changed = [k for k in want if info.get(k) != want[k]]
        if not changed:
            return TrainCache.open(root)
        why = {"version": "another cache version", "sources": "other sources",
               "size": "another input size", "scene_classes": "other scene classes",
               "data": "the data changed on disk", "hha_mounting": "another hha_mounting"}
        print(f"cache {root}: rebuilt ({', '.join(why[k] for k in changed)})",
              file=sys.stderr)
    sources = [open_source(s) for s in specs]  # every spec is checked before any reading
    frames: list[dict] = []
    skipped: dict[str, int] = {}
    h, w = size
    model_classes = SCENE_CLASSES[model_scene]
    for spec, source in zip(specs, sources, strict=True):
        luts: dict[tuple[str, ...], np.ndarray] = {}
        previous_sequence, previous_index = object(), -1
        encode = _HHAEncoder(size, hha_mounting)
        for frame in tqdm(source, desc=f"cache {Path(str(spec)).name}", unit="frame",
                          disable=not progress, leave=False):
            ex = frame.extras
            if ex.get("label") is None:
                raise InputError(f"{spec}: frame {frame.name} has no stage-2 label; "
                                 "training needs labelled data")
            scene = ex.get("scene")
            classes = source_scene_classes(source, frame)
            if scene is not None and classes is not None:
                if classes not in luts:
                    luts[classes] = scene_lut(classes, model_classes,
                                              getattr(source, "road_scene_classes", None))
                scene = luts[classes][scene]
            else:
                scene = np.full(ex["label"].shape, IGNORE, np.uint8)
            if ex.get("flow") is not None and ex.get("flow_valid") is not None:
                flow, valid = resize_flow_np(ex["flow"], ex["flow_valid"], size)
            else:
                flow, valid = np.zeros((h, w, 2), np.float32), np.zeros((h, w), bool)
            sequence = ex.get("sequence", frame.name)
            # a frame follows its predecessor in the sequence, flow file or not (without
            # one, flow_valid is all False: the pair trains propagation, not the flow term)
            same = sequence == previous_sequence and not ex.get("after_skip")
            if sequence != previous_sequence:
                encode.tracker.reset()
            if ex.get("prev_rgb") is not None:  # the previous video frame, unlabelled
                prev = np.zeros(frame.depth.shape, np.float32) if ex.get(
                    "prev_depth") is None else np.nan_to_num(ex["prev_depth"])
                small = _resize(prev, size, cv2.INTER_NEAREST)
                frames.append({
                    "rgb": _resize(ex["prev_rgb"], size, cv2.INTER_LINEAR), "depth": small,
                    **encode(prev, small, frame),
                    "scene": np.full(size, IGNORE, np.uint8),
                    "label": np.full(size, IGNORE, np.uint8),
                    "flow": np.zeros((h, w, 2), np.float32), "flow_valid": np.zeros(size, bool),
                    "prev": -1, "anchor": False})
                same, previous_index = True, len(frames) - 1
            depth = np.nan_to_num(frame.depth)
            small = _resize(depth, size, cv2.INTER_NEAREST)
            frames.append({
                "rgb": _resize(frame.rgb, size, cv2.INTER_LINEAR), "depth": small,
                **encode(depth, small, frame),
                "scene": _resize(scene, size, cv2.INTER_NEAREST),
                "label": _resize(ex["label"], size, cv2.INTER_NEAREST),
                "flow": flow, "flow_valid": valid,
                "prev": previous_index if same and previous_index >= 0 else -1,
                "anchor": True})
            previous_sequence, previous_index = sequence, len(frames) - 1
        skip_log = getattr(source, "skip_log", None)
        if skip_log is not None and skip_log.skips:
            first = skip_log.skips[0]
            skipped[str(spec)] = len(skip_log.skips)
            print(f"cache {root}: skipped {len(skip_log.skips)} unreadable frame(s) of {spec} "
                  f"(first: {first.name}: {first.detail})", file=sys.stderr)
    if not frames:
        raise InputError(f"no frames in {', '.join(map(str, specs))}")
    dtypes = {"rgb": np.uint8, "depth": np.float16, "hha": np.uint8, "scene": np.uint8,
              "label": np.uint8, "flow": np.float16, "flow_valid": bool}
    arrays = ((key, np.stack([f[key] for f in frames]).astype(dtypes[key])) for key in ARRAYS)
    per_frame = ((key, np.array([f[key] for f in frames], dtype)) for key, dtype in (
        ("plane", np.float32), ("plane_source", np.uint8), ("prev", np.int32),
        ("anchor", bool)))
    write_cache(root, itertools.chain(arrays, per_frame),
                {**want, "frames": len(frames), "skipped": skipped})
    return TrainCache.open(root)


def write_cache(root: Path, arrays: Iterable[tuple[str, np.ndarray]], record: dict) -> None:
    """Write a cache into ``root``: each ``(name, array)`` as ``name.npy`` (saved as it
    comes, so only one stacked array need be in memory) and ``record`` as ``cache.json``,
    all in ``root/.building`` first and moved into place when complete, ``cache.json``
    last (the module docstring: an interrupted build leaves no complete-looking cache)."""
    tmp = root / BUILDING
    shutil.rmtree(tmp, ignore_errors=True)  # a build of ours that was interrupted
    tmp.mkdir(parents=True)
    names = []
    for name, array in arrays:
        np.save(tmp / f"{name}.npy", array)
        names.append(f"{name}.npy")
    (tmp / "cache.json").write_text(json.dumps(record, indent=1))
    (root / "cache.json").unlink(missing_ok=True)  # no complete-looking cache meanwhile
    for name in (*names, "cache.json"):  # cache.json last
        (tmp / name).replace(root / name)
    tmp.rmdir()
