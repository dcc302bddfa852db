"""``smallobstacle label --source SRC --out DIR``: a labelled dataset from geometry alone.

Any source ``open_source`` takes (``sim:``, a ``smallobstacle-v1`` folder, ``tum:``, ROS
1/2 bags, ``realsense``) in; ``smallobstacle-v1`` frames out (docs/dataset-format.md):
``rgb/`` and ``depth/`` as read, ``label/`` the stage-2 labels and ``scene/`` the stage-1
ones of :func:`smallobstacle.labelling.geometry.geometry_labels` (255 = ignore; the
model's classes and one more, ``"not road"``, what stands above the floor), ``poses.txt``
where the source has poses. The labels never look at the source's own labels; where the
source has them, they are only used to score the made ones
(:class:`~smallobstacle.labelling.quality.LabelQuality`, the ``quality`` block of the
summary). docs/labels.md says what the labels are.

* Every frame read goes through the stream's ground-plane tracker (one plane per frame,
  :func:`smallobstacle.geometry.camera.ground_plane`, each frame's own fit with the last
  as its prior, unsmoothed); every ``--every``-th frame of each sequence is *tried*. A
  tried frame without a plane of its own (no fit, the tracker holding the last one over
  a miss, or a confidence below ``MIN_CONFIDENCE``) is skipped and counted
  (``skipped_no_plane``), never labelled by a guess; the written frames of a sequence
  are numbered without gaps (``meta.json`` of the sequence lists the source frame each
  came from).
* ``meta.json`` carries the intrinsics, the estimated mounting (the median height and
  pitch of the labelled frames' planes; per sequence in its own ``meta.json``) and how
  the labels were made (``labels``: method, version, thresholds, sensor, ranges).
* ``--resume`` continues an interrupted run of the same command: the stream is read again
  (the tracker replays it), frames already written are kept (and scored from their
  files), the rest are written. ``--out`` must be new, empty, or an earlier run of this
  command; anything else is refused and nothing is deleted (the cache's rule).
* ``--carry`` (default on): where the frames have poses, each sequence's road and
  obstacle labels are carried back from its nearer views of the next ``--horizon-s``
  seconds (:func:`smallobstacle.labelling.carry.carry_back`) before it is written (the
  frames of a sequence are held until its end, at most ``MAX_PENDING`` at a time);
  ``quality`` scores the labels of geometry alone, ``quality_carried`` the written ones,
  ``carry`` says what was carried. ``--no-carry`` writes geometry alone, frame by frame.
* Overlays (``overlays/``): the first few written frames of each sequence every 10,
  the road's contour and obstacle boxes beside the labels in ``viz`` colours.

Bad input: a source without depth readings, or one in which no frame has a ground plane,
is an :class:`~smallobstacle.frame.InputError` saying so and how many frames were tried.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smallobstacle import __version__
from smallobstacle.commands._common import add_camera_stream_arguments, camera_and_stream, emit
from smallobstacle.frame import InputError

OVERLAY_STRIDE = 10          # overlays: written frames 0, 10, 20 ... of a sequence
NO_DEPTH_FRAMES = 30         # this many tried frames without any reading: no depth stream
MIN_CONFIDENCE = 0.3         # a plane trusted less is no plane (CameraGeometry's threshold)
MAX_PENDING = 450            # --carry: frames held at most (30 s at 15 fps), then written
SENSORS = ("structured_light", "stereo", "d415", "d435")
SEQUENCE_FILES = {"rgb", "depth", "label", "scene", "poses.txt", "meta.json"}
GENERATOR = "smallobstacle label"
# meta.json keys that may differ between an interrupted run and its --resume
VOLATILE = {"generator", "sequences", "camera_height_m", "camera_pitch_deg"}


SOURCE_HELP = ("sim:indoor | sim:outdoor[:SEED[:SPLIT]] | a dataset folder | tum:DIR | "
               "a .bag file or ROS 2 bag folder | realsense[:WxH[@FPS]]")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--source", required=True, help=SOURCE_HELP)
    parser.add_argument("--out", required=True, help="output dataset folder (new, empty, or "
                        "an earlier run of this command with --resume)")
    parser.add_argument("--resume", action="store_true",
                        help="continue an interrupted run of the same command in --out")
    add_label_options(parser)
    parser.add_argument("--overlays", type=int, default=3, metavar="N",
                        help="overlay PNGs per sequence (default 3; 0 for none)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


def add_label_options(parser: argparse.ArgumentParser) -> None:
    """How frames are read and labelled (``label`` and ``adapt`` share them)."""
    parser.add_argument("--every", type=int, default=1, metavar="K",
                        help="label every K-th frame of each sequence (default 1)")
    parser.add_argument("--max-frames", type=int, default=None, metavar="N",
                        help="read at most N frames from the source")
    parser.add_argument("--scenario", choices=("indoor", "outdoor"), default=None,
                        help="the stage-1 classes the scene labels use (default: the "
                             "source's, else indoor)")
    parser.add_argument("--sensor", choices=SENSORS, default=None,
                        help="the depth noise model sigma(z) (default: a dataset's "
                             "meta.json depth_sensor, else the scenario's: structured light "
                             "indoors, stereo outdoors; sim/sensor.py)")
    parser.add_argument("--obstacle-height-m", type=float, default=0.05,
                        help="obstacles stand at least this high above the plane (default "
                             "0.05, the paper's smallest obstacles)")
    parser.add_argument("--carry", action=argparse.BooleanOptionalAction, default=True,
                        help="carry road and obstacle labels back from the nearer views of "
                             "the next --horizon-s seconds where the frames have poses "
                             "(labelling/carry.py; default on)")
    parser.add_argument("--horizon-s", type=float, default=5.0, metavar="S",
                        help="--carry: a frame takes labels from the views at most S "
                             "seconds later (default 5)")
    add_camera_stream_arguments(parser, mounting=False)


# --------------------------------------------------------------------------- the folder


def _is_ours(meta_path: Path) -> bool:
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError):
        return False
    return (isinstance(meta, dict) and str(meta.get("generator", "")).startswith(GENERATOR)
            and isinstance(meta.get("labels"), dict))


def _foreign(out: Path) -> list[str]:
    """What in the folder ``out`` (an earlier run's) is not a file this command writes."""
    foreign = []
    for entry in sorted(out.iterdir()):
        if entry.name == "meta.json" and entry.is_file():
            continue
        if entry.name.startswith(".") and entry.name.endswith(".partial"):
            continue
        if not entry.is_dir():
            foreign.append(entry.name)
        elif entry.name == "overlays":
            foreign += [f"overlays/{p.name}" for p in entry.iterdir()
                        if not (p.is_file() and p.suffix == ".png")]
        else:
            foreign += [f"{entry.name}/{p.name}" for p in entry.iterdir()
                        if p.name not in SEQUENCE_FILES and not p.name.endswith(".partial")]
    return foreign


def claim_out(out: Path, resume: bool) -> dict | None:
    """Check that ``out`` may receive the labels: new, empty, or (with ``resume``) an
    earlier run of this command holding nothing else. Returns that run's ``meta.json``
    (None for a new folder). Anything else is an :class:`InputError`; nothing is deleted."""
    if not out.exists():
        return None
    if not out.is_dir():
        raise InputError(f"--out {out}: a file, not a folder")
    entries = list(out.iterdir())
    if not entries:
        return None
    meta_path = out / "meta.json"
    if not _is_ours(meta_path):
        raise InputError(f"--out {out}: not empty and not an earlier `smallobstacle label` run "
                         f"(holds {entries[0].name!r}{' and more' if len(entries) > 1 else ''}); "
                         "nothing was changed: name a new or empty folder")
    foreign = _foreign(out)
    if foreign:
        raise InputError(f"--out {out}: an earlier label run, but it also holds "
                         f"{foreign[0]!r}{' and more' if len(foreign) > 1 else ''}, which this "
                         "command did not write; nothing was changed")
    if not resume:
        raise InputError(f"--out {out}: holds an earlier label run; add --resume to continue "
                         "it, or name a new folder")
    return json.loads(meta_path.read_text())


def _check_same(have: dict, wanted: dict, out: Path) -> None:
    for key in sorted(set(have) | set(wanted)):
        if key not in VOLATILE and have.get(key) != wanted.get(key):
            raise InputError(f"--out {out}: the earlier run was made with other settings "
                             f"({key} differs); --resume continues only the same command")


def _safe_name(name: str | None) -> str:
    """A sequence folder name for the source's sequence ``name`` (None: one stream)."""
    if not name:
        return "seq000"
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", str(name)).strip(".") or "seq000"
    return f"seq-{safe}" if safe in ("overlays", "meta.json") else safe


# ------------------------------------------------------------------------------ the run


@dataclass
class _Sequence:
    """One output sequence: the written frames' source names, stamps, poses and planes."""

    name: str
    done: int                       # complete frames already in the folder (resume)
    read: int = 0                   # source frames read in this sequence
    written: int = 0                # output frames (numbered without gaps)
    overlays: int = 0
    source_frames: list[str] = field(default_factory=list)
    timestamps: list[float] = field(default_factory=list)
    poses: list = field(default_factory=list)
    heights: list[float] = field(default_factory=list)
    pitches: list[float] = field(default_factory=list)
    skipped_no_plane: int = 0
    intrinsics: dict | None = None
    size: tuple[int, int] | None = None
    pending: list = field(default_factory=list)  # (k, frame, plane, stage2, not_road): to carry


def _scenario(args: argparse.Namespace, source) -> str:
    from smallobstacle.labels import SCENE_CLASSES

    if args.scenario is not None:
        return args.scenario
    classes = tuple(getattr(source, "scene_classes", None) or ())
    for scenario in ("indoor", "outdoor"):
        if classes == SCENE_CLASSES[scenario]:
            return scenario
    return "indoor"


def _dataset_meta(spec: str) -> dict:
    """A ``smallobstacle-v1`` source's ``meta.json`` (``{}`` for any other source)."""
    try:
        meta = json.loads((Path(spec) / "meta.json").read_text())
    except (OSError, ValueError):
        return {}
    return meta if isinstance(meta, dict) else {}


def _sensor_kind(args: argparse.Namespace, scenario: str, dataset_meta: dict) -> str:
    if args.sensor is not None:
        return args.sensor
    model = str((dataset_meta.get("depth_sensor") or {}).get("model", ""))
    for kind in ("d415", "d435"):
        if kind.upper() in model.upper():
            return kind
    return "structured_light" if scenario == "indoor" else "stereo"


def _check_args(args: argparse.Namespace) -> None:
    if args.every < 1:
        raise InputError(f"--every must be at least 1, got {args.every}")
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError(f"--max-frames must be at least 1, got {args.max_frames}")
    if args.overlays < 0:
        raise InputError(f"--overlays must be >= 0, got {args.overlays}")
    if not (math.isfinite(args.horizon_s) and args.horizon_s > 0):
        raise InputError(f"--horizon-s must be positive, got {args.horizon_s}")
    if not (math.isfinite(args.obstacle_height_m) and 0.02 < args.obstacle_height_m <= 1.0):
        raise InputError(f"--obstacle-height-m must lie in (0.02, 1] metres, got "
                         f"{args.obstacle_height_m}")


def _overlay(frame, stage2: np.ndarray, path: Path) -> None:
    from smallobstacle.labels import OBSTACLE, ROAD, obstacle_instances
    from smallobstacle.viz import colorize, draw_overlay, panel, save_png

    road = (stage2 == ROAD).astype(np.uint8)
    ids, _ = obstacle_instances(stage2 == OBSTACLE)
    save_png(path, panel([draw_overlay(frame.rgb, road, obstacles=ids), colorize(stage2)],
                         ["rgb, road contour, obstacles", "labels (black: ignore)"]))


def _median(values: list[float]) -> float | None:
    return round(float(np.median(values)), 4) if values else None


def run(args: argparse.Namespace) -> int:
    emit(label_source(args), args.json)
    return 0


def label_source(args: argparse.Namespace) -> dict:
    """The labelling run ``args`` describe (the module docstring); returns its summary."""
    import cv2
    from tqdm import tqdm

    from smallobstacle.geometry.camera import CameraGeometry, ground_plane
    from smallobstacle.geometry.camera_pose import frame_pose
    from smallobstacle.geometry.plane import GroundPlaneTracker
    from smallobstacle.labelling.carry import LabelledView, carry_back
    from smallobstacle.labelling.geometry import VERSION, LabelRule, geometry_labels
    from smallobstacle.labelling.quality import LabelQuality
    from smallobstacle.labels import (
        IGNORE,
        NOT_ROAD_CLASS,
        OBSTACLE,
        OTHERS,
        ROAD,
        ROAD_SCENE_CLASSES,
        SCENE_CLASSES,
    )
    from smallobstacle.sim.sensor import DepthSensor
    from smallobstacle.sources import open_source
    from smallobstacle.sources.base import with_sequence_starts
    from smallobstacle.sources.smallobs import (
        FORMAT,
        SmallObsWriter,
        complete_frames,
        frame_file,
        remove_partials,
    )

    _check_args(args)
    out = Path(args.out)
    earlier = claim_out(out, args.resume)          # before anything is read or written
    camera, stream = camera_and_stream(args)
    source = open_source(args.source, args.max_frames, stream)
    scenario = _scenario(args, source)
    scene_classes = SCENE_CLASSES[scenario]
    road_scene_id = scene_classes.index(ROAD_SCENE_CLASSES[scenario][0])
    not_road_scene_id = len(scene_classes)    # NOT_ROAD_CLASS, after the model's classes
    rule = LabelRule(obstacle_height_m=args.obstacle_height_m)
    dataset_meta = _dataset_meta(args.source)
    sensor_kind = _sensor_kind(args, scenario, dataset_meta)
    # scored against the source's own labels, where it has some (never used for labels)
    scored = "label" in source.ground_truth and dataset_meta.get("labelled", True) is not False
    quality = LabelQuality() if scored else None           # geometry alone
    carrying = args.carry
    carried_quality = LabelQuality() if scored and carrying else None
    carry_stats = None
    geometry = CameraGeometry(camera, tracker=GroundPlaneTracker(alpha=1.0))
    writer: SmallObsWriter | None = None
    meta: dict | None = None
    sequences: dict[str, _Sequence] = {}
    seq: _Sequence | None = None
    counts = {"read": 0, "tried": 0, "with_depth": 0, "written": 0, "kept": 0}

    def scene_of(stage2: np.ndarray, not_road: np.ndarray) -> np.ndarray:
        """Stage 1's labels: road where stage 2's (carried or not) are, not road where
        geometry or stage 2 says obstacle / others, else 255."""
        known_not_road = (not_road | (stage2 == OBSTACLE) | (stage2 == OTHERS)) & (
            stage2 != ROAD)
        scene = np.where(stage2 == ROAD, road_scene_id, IGNORE).astype(np.uint8)
        scene[known_not_road] = not_road_scene_id
        return scene

    def write(s: _Sequence, k: int, frame, plane, stage2: np.ndarray,
              not_road: np.ndarray) -> None:
        scene = scene_of(stage2, not_road)
        writer.write_frame(s.name, k, frame.rgb, frame.depth, stage2, scene=scene)
        counts["written"] += 1
        if carried_quality is not None:
            carried_quality.update(frame, plane, stage2, frame.extras["label"],
                                   _instances(frame, frame.extras["label"]),
                                   scene == not_road_scene_id)
        if s.overlays < args.overlays and k % OVERLAY_STRIDE == 0:
            _overlay(frame, stage2, out / "overlays" / f"{s.name}_{k:06d}.png")
            s.overlays += 1

    def flush(s: _Sequence) -> None:
        """Carry the pending frames' labels back among them, then write them."""
        nonlocal carry_stats
        if not s.pending:
            return
        views = [LabelledView(f.depth, f.intrinsics, frame_pose(f), float(f.timestamp),
                              stage2, s.name) for _, f, _, stage2, _ in s.pending]
        labels_out, stats = carry_back(views, args.horizon_s, sensor_for(s.pending[0][1]).sigma)
        carry_stats = stats if carry_stats is None else _add_stats(carry_stats, stats)
        for (k, f, plane, _, not_road), stage2 in zip(s.pending, labels_out, strict=True):
            write(s, k, f, plane, stage2, not_road)
        s.pending.clear()
    t0 = time.perf_counter()

    def sensor_for(frame) -> DepthSensor:
        fx = frame.intrinsics.fx
        if sensor_kind == "structured_light":
            return DepthSensor.structured_light(focal_px=fx)
        if sensor_kind == "stereo":
            return DepthSensor.stereo(fx)
        return DepthSensor.d400(fx, model=sensor_kind.upper(), outdoor=scenario == "outdoor")

    def start_meta(frame) -> dict:
        sensor = sensor_for(frame)
        return {"width": frame.width, "height": frame.height,
                "intrinsics": frame.intrinsics.to_dict(), "scenario": scenario,
                "scene_classes": [*scene_classes, NOT_ROAD_CLASS],
                "road_scene_classes": [ROAD_SCENE_CLASSES[scenario][0]],
                "labels": {"method": "geometry", "version": VERSION,
                           "rule": rule.to_json(), "sensor": sensor_kind,
                           "road_range_m": rule.road_range_m(sensor.sigma),
                           "obstacle_range_m": rule.obstacle_range_m(sensor.sigma),
                           "plane": "GroundPlaneTracker(alpha=1.0), one fit per frame read",
                           "carry": ({"method": "carry_back", "horizon_s": args.horizon_s}
                                     if carrying else None),
                           "ignore": 255},
                "source": args.source, "every": args.every,
                "generator": f"{GENERATOR} {__version__}"}

    def finish_sequence(s: _Sequence) -> None:
        """The pending frames, then poses and the sequence's own meta.json."""
        if writer is None or s.written == 0:
            return
        flush(s)
        seq_meta = {"camera_height_m": _median(s.heights),
                    "camera_pitch_deg": _median(s.pitches),
                    "source_frames": s.source_frames,
                    "skipped_no_plane": s.skipped_no_plane}
        if s.intrinsics != meta["intrinsics"] or s.size != (meta["width"], meta["height"]):
            seq_meta.update(intrinsics=s.intrinsics, width=s.size[0], height=s.size[1])
        writer.write_sequence_meta(s.name, seq_meta)
        if all(p is not None for p in s.poses):
            writer.write_poses(s.name, np.array(s.timestamps), np.stack(s.poses))

    def open_writer(frame) -> None:
        nonlocal writer, meta
        wanted = start_meta(frame)
        if earlier is not None:
            _check_same(earlier, {"format": FORMAT, **wanted}, out)
        wanted["sequences"] = [] if earlier is None else list(earlier.get("sequences", []))
        writer = SmallObsWriter(out, wanted)
        meta = writer.meta                  # the one meta.json record, "format" first
        try:
            writer.write_meta()
        except OSError as e:
            raise InputError(f"--out {out}: cannot write: {e.strerror or e}") from None

    total = getattr(source, "count", None) or args.max_frames
    bar = tqdm(total=total, unit="frame", disable=args.no_progress, dynamic_ncols=True,
               desc=f"label {args.source}")
    try:
        for starts, frame in with_sequence_starts(source):
            counts["read"] += 1
            bar.update(1)
            if starts:
                if seq is not None:
                    finish_sequence(seq)
                geometry.reset()
                name = _safe_name(frame.extras.get("sequence"))
                if name in sequences:
                    raise InputError(f"{args.source}: sequence {name!r} appears twice")
                seq_dir = out / name
                done = complete_frames(seq_dir) if seq_dir.is_dir() else 0
                if seq_dir.is_dir():
                    remove_partials(seq_dir)
                seq = sequences[name] = _Sequence(name, done)
            geometry.mount(frame)
            plane = ground_plane(frame)        # every frame read: the tracker follows
            index_in_sequence = seq.read
            seq.read += 1
            if index_in_sequence % args.every:
                continue
            counts["tried"] += 1
            has_depth = bool(frame.valid_depth.any())
            counts["with_depth"] += has_depth
            if counts["with_depth"] == 0 and counts["tried"] >= NO_DEPTH_FRAMES:
                raise InputError(f"{args.source}: no depth readings in the first "
                                 f"{counts['tried']} frames tried; label needs a depth stream")
            # only the frame's own fit counts: the tracker holds the last plane over a miss
            if plane is None or geometry.tracker.misses or plane.confidence < MIN_CONFIDENCE:
                seq.skipped_no_plane += 1
                continue
            if writer is None:
                open_writer(frame)
            k = seq.written
            seq.written += 1
            seq.source_frames.append(frame.name or f"{index_in_sequence:06d}")
            seq.timestamps.append(float(frame.timestamp))
            seq.poses.append(frame.pose)
            seq.heights.append(plane.camera_height_m)
            seq.pitches.append(plane.camera_pitch_deg)
            seq.intrinsics = frame.intrinsics.to_dict()
            seq.size = (frame.width, frame.height)
            if seq.name not in meta["sequences"]:
                meta["sequences"].append(seq.name)
                writer.write_meta()
            truth = frame.extras.get("label") if scored else None
            if k < seq.done:                   # written by the interrupted run: kept
                counts["kept"] += 1
                if truth is not None:
                    written = writer.sequence_dir(seq.name)
                    stage2, scene = (cv2.imread(str(frame_file(written, kind, k)),
                                                cv2.IMREAD_UNCHANGED) for kind in ("label",
                                                                                    "scene"))
                    not_road = None if scene is None else scene == not_road_scene_id
                    instances = _instances(frame, truth)
                    if carried_quality is not None:
                        carried_quality.update(frame, plane, stage2, truth, instances,
                                               not_road)
                        made = geometry_labels(frame, plane, sensor_for(frame).sigma, rule,
                                               road_scene_id)
                        stage2, not_road = made.stage2, made.not_road
                    quality.update(frame, plane, stage2, truth, instances, not_road)
                continue
            made = geometry_labels(frame, plane, sensor_for(frame).sigma, rule, road_scene_id)
            if truth is not None:
                quality.update(frame, plane, made.stage2, truth, _instances(frame, truth),
                               made.not_road)
            if carrying:
                seq.pending.append((k, frame, plane, made.stage2, made.not_road))
                if len(seq.pending) >= MAX_PENDING:
                    flush(seq)
            else:
                write(seq, k, frame, plane, made.stage2, made.not_road)
        if seq is not None:
            finish_sequence(seq)
    finally:
        bar.close()
    if counts["tried"] == 0:
        raise InputError(f"{args.source}: no frames to label (read {counts['read']})")
    if counts["with_depth"] == 0:
        raise InputError(f"{args.source}: no depth readings in any of the {counts['tried']} "
                         "frames tried; label needs a depth stream")
    if writer is None:
        raise InputError(f"{args.source}: no ground plane found in any of the "
                         f"{counts['tried']} frames tried (label needs the floor in view); "
                         "nothing was written")
    heights = [h for s in sequences.values() for h in s.heights]
    pitches = [p for s in sequences.values() for p in s.pitches]
    meta.update(camera_height_m=_median(heights), camera_pitch_deg=_median(pitches))
    writer.write_meta()
    seconds = time.perf_counter() - t0
    skip_log = getattr(source, "skip_log", None)
    return {"out": str(out), "source": args.source, "scenario": scenario,
            "frames_read": counts["read"], "frames_tried": counts["tried"],
            "frames_written": counts["written"], "frames_kept": counts["kept"],
            "skipped_no_plane": sum(s.skipped_no_plane for s in sequences.values()),
            "skipped_unreadable": 0 if skip_log is None else len(skip_log.skips),
            "sequences": [s.name for s in sequences.values() if s.written],
            "mounting": {"camera_height_m": meta["camera_height_m"],
                         "camera_pitch_deg": meta["camera_pitch_deg"]},
            "labels": meta["labels"], "seconds": round(seconds, 3),
            "fps": round(counts["written"] / seconds, 3) if seconds > 0 else 0.0,
            "quality": None if quality is None else quality.report(),
            "quality_carried": None if carried_quality is None else carried_quality.report(),
            "carry": None if carry_stats is None else carry_stats.to_json()}


def _add_stats(a, b):
    """Two :class:`~smallobstacle.labelling.carry.CarryStats` summed."""
    return type(a)(**{k: v + getattr(b, k) for k, v in a.to_json().items()})


def _instances(frame, truth):
    """The true obstacle instances of ``frame`` (its ``extras["instance"]``, or None)."""
    instance = frame.extras.get("instance")
    return None if instance is None or np.asarray(instance).shape != truth.shape else instance
