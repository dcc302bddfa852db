"""``smallobstacle run --source SRC``: the pipeline on any source, frame by frame.

Writes to ``--out``: ``plans.jsonl`` (one JSON object per frame: frame, name,
propagated, destination, status, rotate_deg, path_px, path_m, latency_ms),
``overlay_NNNNNN.png`` (unless ``--no-images``), ``run.mp4`` and the resolved
``config.yaml``; prints a summary and, with ``--json``, one JSON object last. The
pipeline is reset at the start of each sequence of a dataset.

Sources: simulated walks, datasets, TUM folders, ROS 1 / ROS 2 bags and a live RealSense
(:func:`smallobstacle.sources.open_source`). Each frame's mounting comes from
``--camera-height-m`` / ``--camera-pitch-deg``, else the source, else the ground-plane
estimate (:class:`smallobstacle.geometry.camera.CameraGeometry`; the record says which in
``mounting`` and carries the estimate as ``ground_plane``). A stream never stops on one
bad frame: a frame the source could not read (it says why) or the pipeline could not
segment gets a ``stop`` record (``status: "stop"``, ``reason``, ``detail``) and the loop
goes on; the summary counts them by reason (``skipped``). ``--out-bag DIR`` also writes
each plan as a ROS 2 bag (:mod:`smallobstacle.ros2.messages`: ``/smallobstacle/path``,
``/smallobstacle/cmd_vel``, ``/smallobstacle/overlay`` and, where the mounting is known,
the costmap clouds ``/smallobstacle/obstacles`` and ``/smallobstacle/free``, stamped like
the input).

**Driving** (a recording of a robot: frames with odometry, ``extras["odometry"]``, and a
known mounting; :mod:`smallobstacle.sources.rosbag`): each plan is turned into the
command the robot would be given, as ``simulate`` drives its robot
(:class:`smallobstacle.planning.control.GuardedDriver` on
:func:`~smallobstacle.planning.control.camera_driver`, through
:class:`~smallobstacle.planning.stream_driver.StreamDriver`: one step every ``1 /
--control-hz`` seconds of the frames' stamps, whatever the camera's rate, the last step's
command held between; its look-ahead from each sequence's own mounting; recovery turns no
farther than 90 deg from ``--goal-yaw-deg`` in the odometry frame, and with ``--memory``,
the default, the obstacle memory's guard and detour). The record carries ``command``
``[v, w]`` (m/s, rad/s) and ``odometry`` ``[x, y, yaw]``, the bag's
``/smallobstacle/cmd_vel`` the same command; ``driving.steps`` counts the driver's steps;
odometry that jumps (a reset: farther than 0.5 m plus 2 m/s times the time since the last
pose, or back in time) clears the memory (said, counted in ``driving.jumps``); a step
with no pose within 0.2 s of its frame's stamp, once driving has begun, is commanded
without the memory (said once, counted in ``driving.unposed``; the record's ``odometry``
is null). A bag recorded
by ``simulate --out-bag`` thus gives the plans and commands ``simulate`` drove (the
segmenter starting as there: ``simulate`` resets it at each episode, ``run`` at the
bag's first frame). Without odometry, ``command`` is
absent and the bag's Twist follows the plan (:func:`smallobstacle.ros2.messages.
twist_command`).

``--segmenter network`` runs the two-stage network (``--weights`` a safetensors file;
without one the network is randomly initialised and its plans mean nothing);
``--segmenter ground-truth`` plans on the source's true labels (simulated worlds and
annotated datasets), which measures the back half on its own; ``--segmenter range`` is
the range-only baseline (ground plane from the depth, :mod:`smallobstacle.segmenters.range`).
Where the source has ground-truth walking routes (``path/``), each frame's record carries
``hausdorff_m``, the Hausdorff distance of the planned path from the route in metres
(Table 3's measure), and the summary their median and mean.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import logging
import math
from collections import Counter
from pathlib import Path

import numpy as np
from tqdm import tqdm

from smallobstacle.commands._common import (
    add_camera_stream_arguments,
    add_network_arguments,
    add_set_argument,
    apply_sets,
    camera_and_stream,
    emit,
    network_config,
    network_segmenter,
    output_dir,
)
from smallobstacle.config import planning_config, postprocess_config
from smallobstacle.evaluation.evaluator import path_distance_m
from smallobstacle.frame import InputError

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--source", required=True,
                        help="sim:indoor | sim:outdoor[:SEED[:SPLIT]] | a dataset folder | "
                             "sunrgbd:DIR | cityscapes:DIR | tum:DIR | a .bag file or ROS 2 "
                             "bag folder | realsense[:WxH[@FPS]]")
    add_network_arguments(parser)
    add_set_argument(parser)
    parser.add_argument("--segmenter", choices=("network", "range", "ground-truth"),
                        default="network")
    parser.add_argument("--backend", choices=("torch", "onnxruntime"), default="torch")
    parser.add_argument("--max-frames", type=int, default=None, help="stop after N frames")
    parser.add_argument("--out", default="runs/latest", help="output folder")
    parser.add_argument("--no-images", action="store_true", help="write no overlay PNGs")
    parser.add_argument("--fps", type=float, default=15.0, help="video frame rate")
    parser.add_argument("--path-range-m", type=float, default=5.0,
                        help="compare planned and true paths up to this far ahead (metres)")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    add_stream_arguments(parser)


def add_stream_arguments(parser: argparse.ArgumentParser) -> None:
    """Camera geometry, bag topics, matching (:func:`add_camera_stream_arguments`), driving
    and the ROS 2 bag output (recorded streams)."""
    group = add_camera_stream_arguments(
        parser, robot_frame_help="robot frame: the TF mounting hangs below it, and the "
                                 "camera's offset from it carries the recorded Path and "
                                 "clouds into it (default: base_link)")
    group.add_argument("--memory", action=argparse.BooleanOptionalAction, default=True,
                       help="with odometry: guard each command with the obstacle memory "
                            "(default: on)")
    group.add_argument("--control-hz", type=float, default=None,
                       help="with odometry: the driver's control rate, one step every "
                            "1/HZ s of the frames' stamps, the command held between "
                            "(default: 4, simulate's)")
    group.add_argument("--goal-yaw-deg", type=float, default=0.0,
                       help="with odometry: the goal's direction in the odometry frame "
                            "(recovery turns stay within 90 deg of it; default: 0, +x)")
    group.add_argument("--out-bag", default=None, metavar="DIR",
                       help="also write the plans as a ROS 2 bag (a new folder): nav_msgs/Path, "
                            "geometry_msgs/Twist, the overlay as sensor_msgs/Image")


class _Drive:
    """The robot's driver over a recording with odometry (module docstring: Driving): a
    :class:`~smallobstacle.planning.stream_driver.StreamDriver` stepping every ``1 /
    --control-hz`` seconds, built at the first frame with a pose and a mounting (again
    at each new sequence's), fed each frame's own pose."""

    def __init__(self, args: argparse.Namespace) -> None:
        from smallobstacle.geometry.poses import PoseHistory
        from smallobstacle.planning.control import CONTROL_HZ, GuardedDriver, camera_driver
        from smallobstacle.planning.stream_driver import StreamDriver

        hz = CONTROL_HZ if args.control_hz is None else args.control_hz
        if not (math.isfinite(hz) and hz > 0):
            raise InputError(f"--control-hz must be positive, got {args.control_hz}")
        if not math.isfinite(args.goal_yaw_deg):
            raise InputError(f"--goal-yaw-deg must be a finite number, got "
                             f"{args.goal_yaw_deg}")
        self.memory = args.memory

        def build(ground, width: int, height: int) -> GuardedDriver:
            return GuardedDriver(camera_driver(ground, width, height, dt=1.0 / hz),
                                 memory=self.memory)

        self.stream = StreamDriver(hz, PoseHistory(), build=build,
                                   goal_yaw=math.radians(args.goal_yaw_deg))

    @property
    def driver(self):
        """The :class:`~smallobstacle.planning.control.GuardedDriver` (None until built)."""
        return self.stream.driver

    @property
    def frames(self) -> int:
        return self.stream.frames

    def reset(self) -> None:
        """A new sequence: forget the memory, the recovery and the poses; the driver is
        built again from the sequence's own mounting."""
        self.stream.reset()

    def command(self, frame, result) -> tuple[float, float] | None:
        """The ``(v, w)`` the robot is given for this frame, or None before the first frame
        with a pose and a mounting."""
        from smallobstacle.pipeline import ground_model
        from smallobstacle.ros2.messages import frame_stamp_ns

        stamp = frame_stamp_ns(frame)
        pose = frame.extras.get("odometry")
        if pose is not None:
            self.stream.pose(stamp, *pose)
        return self.stream.command(frame, result.plan, result.seg.road, ground_model(frame),
                                   stamp, None if pose is None else tuple(pose))

    def to_json(self) -> dict:
        return {**self.stream.to_json(), "memory": self.memory}


def _with_skips(source):
    """The source's frames, with each frame it skipped (a ``Skip`` from its ``skip_log``)
    in its place in the stream."""
    skip_log = getattr(source, "skip_log", None)
    seen = 0
    for frame in source:
        if skip_log is not None:
            yield from skip_log.skips[seen:]
            seen = len(skip_log.skips)
        yield frame
    if skip_log is not None:
        yield from skip_log.skips[seen:]


def _no_frames(spec: str, skipped: Counter, first: str | None = None) -> None:
    why = f" ({sum(skipped.values())} skipped: {dict(skipped)})" if skipped else ""
    why += f"; first: {first}" if first else ""
    raise InputError(f"source {spec!r} yielded no frames{why}")


def _segmenter(args: argparse.Namespace):
    if args.segmenter == "ground-truth":
        from smallobstacle.segmenters.ground_truth import GroundTruthSegmenter

        return GroundTruthSegmenter()
    if args.segmenter == "range":
        from smallobstacle.segmenters.range import RangeSegmenter

        return RangeSegmenter()
    return network_segmenter(args, random_ok=True, backend=args.backend)


def run(args: argparse.Namespace) -> int:
    from smallobstacle.geometry.camera import CameraGeometry
    from smallobstacle.pipeline import Pipeline, costmap_cloud, robot_path
    from smallobstacle.planning.apf import stop_plan
    from smallobstacle.planning.backhalf import BackHalf
    from smallobstacle.ros2.messages import PlanBagWriter, frame_stamp_ns
    from smallobstacle.sources import open_source
    from smallobstacle.sources.stream import Skip
    from smallobstacle.viz import VideoWriter, draw_overlay, save_png

    if args.max_frames is not None and args.max_frames < 1:
        raise InputError(f"--max-frames must be at least 1, got {args.max_frames}")
    if args.fps <= 0:
        raise InputError(f"--fps must be positive, got {args.fps}")
    if not args.path_range_m > 0:
        raise InputError(f"--path-range-m must be positive, got {args.path_range_m}")
    camera, stream = camera_and_stream(args)
    source = open_source(args.source, args.max_frames, stream)
    geometry = CameraGeometry(camera)
    drive = _Drive(args)
    segmenter = _segmenter(args)
    cfg = apply_sets(getattr(segmenter, "config", None) or network_config(args), args.set)
    pipeline = Pipeline(segmenter, BackHalf(postprocess_config(cfg), planning_config(cfg)))
    # Read the first frame before writing anything: a source that fails to open or holds
    # no frames leaves no config.yaml or empty plans.jsonl behind.
    items = _with_skips(source)
    leading: list = []  # the skips before the first frame, and that frame
    for item in items:
        leading.append(item)
        if not isinstance(item, Skip):
            break
    if not leading or isinstance(leading[-1], Skip):
        counts = Counter(getattr(source, "skipped", None) or {})
        counts.update(item.reason for item in leading)
        _no_frames(args.source, counts, leading[0].detail if leading else None)
    # Every output checked before the first is written: a bag folder that exists already
    # (or is --out itself) is refused before config.yaml is written.
    if args.out_bag and Path(args.out_bag).resolve() == Path(args.out).resolve():
        raise InputError(f"--out-bag {args.out_bag}: the --out folder itself (a bag is written "
                         "to a new folder)")
    bag = PlanBagWriter(args.out_bag) if args.out_bag else contextlib.nullcontext()
    out = output_dir(args.out, cfg, args.config)

    statuses: Counter[str] = Counter()
    skipped: Counter[str] = Counter()
    totals: list[float] = []
    distances: list[float] = []
    details: list[str] = []  # of the skipped frames, in order

    def stop(k: int, name: str, reason: str, detail: str, stamp_ns: int | None) -> None:
        """A frame that could not be read or segmented: a stop record, and on we go."""
        record = {"frame": k, "name": name, **stop_plan().to_json(), "reason": reason,
                  "detail": detail}
        jsonl.write(json.dumps(record) + "\n")
        details.append(detail)
        statuses["stop"] += 1
        skipped[reason] += 1
        if args.out_bag and stamp_ns is not None:
            bag.write(stop_plan(), stamp_ns)

    with open(out / "plans.jsonl", "w") as jsonl, VideoWriter(out / "run.mp4", args.fps) as video, \
            bag:
        previous = object()
        for k, item in enumerate(tqdm(itertools.chain(leading, items), desc="run",
                                      unit="frame", total=args.max_frames, leave=False)):
            if isinstance(item, Skip):
                stop(k, item.name, item.reason, item.detail,
                     None if item.timestamp is None else round(item.timestamp * 1e9))
                continue
            frame = item
            if frame.extras.get("sequence") != previous:  # a new sequence: forget the last
                pipeline.reset()
                geometry.reset()
                drive.reset()
            previous = frame.extras.get("sequence")
            try:
                result = pipeline.step(geometry.mount(frame))
            except Exception as e:  # one bad frame never stops the stream
                detail = f"{type(e).__name__}: {e}"
                log.warning("run: frame %d (%s): stop: %s", k, frame.name, detail)
                stop(k, frame.name, "segmentation failed", detail, frame_stamp_ns(frame))
                continue
            command = drive.command(frame, result)
            record = {"frame": k, "name": frame.name, "propagated": result.seg.propagated,
                      **result.plan.to_json(),
                      "latency_ms": {key: round(v, 3) for key, v in result.timings_ms.items()},
                      "mounting": frame.extras["mounting"]}
            if "ground_plane" in frame.extras:
                record["ground_plane"] = frame.extras["ground_plane"]
            if command is not None:
                record["command"] = [round(c, 6) for c in command]
                record["odometry"] = frame.extras.get("odometry")
            distance = path_distance_m(frame, result.plan, args.path_range_m)
            if distance is not None:
                record["hausdorff_m"] = round(distance, 4)
                distances.append(distance)
            jsonl.write(json.dumps(record) + "\n")
            statuses[result.plan.status] += 1
            totals.append(result.timings_ms["total"])
            overlay = draw_overlay(frame.rgb, result.refined_road, result.plan)
            video.write(overlay)
            if not args.no_images:
                save_png(out / f"overlay_{k:06d}.png", overlay)
            if args.out_bag:
                bag.write(result.plan, frame_stamp_ns(frame), overlay,
                          costmap_cloud(frame, result), command,
                          path=robot_path(frame, result.plan))
    if getattr(source, "skip_log", None) is None:  # counted by the source, not in the stream
        skipped.update(getattr(source, "skipped", None) or {})
    if not totals:
        _no_frames(args.source, skipped, details[0] if details else None)
    emit({"source": args.source, "segmenter": args.segmenter, "frames": len(totals),
          "statuses": dict(statuses), "median_total_ms": round(float(np.median(totals)), 3),
          "hausdorff_m": None if not distances else {
              "frames": len(distances), "range_m": args.path_range_m,
              "median": round(float(np.median(distances)), 4),
              "mean": round(float(np.mean(distances)), 4)},
          "skipped": {"count": sum(skipped.values()), "reasons": dict(skipped)},
          "out": str(out), "plans": str(out / "plans.jsonl"), "video": str(out / "run.mp4"),
          "bag": args.out_bag, "driving": drive.to_json() if drive.frames else None},
         args.json)
    return 0
