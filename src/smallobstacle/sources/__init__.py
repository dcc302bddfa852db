"""Everything that yields :class:`~smallobstacle.frame.Frame` s.

``open_source(spec)`` turns a ``--source`` string into an iterator of frames:

* ``sim:indoor`` / ``sim:outdoor`` (optionally ``sim:indoor:SEED`` or
  ``sim:indoor:SEED:test``): a walk through a freshly built simulated world
  (:mod:`smallobstacle.sim`);
* a folder holding a ``smallobstacle-v1`` dataset (``meta.json``,
  docs/dataset-format.md), read by :mod:`smallobstacle.sources.smallobs`;
* ``tum:DIR`` (a TUM RGB-D folder), a ROS 1 ``.bag`` or ROS 2 bag folder, or
  ``realsense[:WxH[@FPS]]`` (a live camera): recorded and live streams
  (:mod:`~smallobstacle.sources.tum`, :mod:`~smallobstacle.sources.rosbag`,
  :mod:`~smallobstacle.sources.realsense`; camera geometry in
  :mod:`~smallobstacle.geometry.camera`);
* ``sunrgbd:PATH[:train|test]`` / ``cityscapes:PATH[:train|val|test]``: the public
  datasets in their release layouts (:mod:`~smallobstacle.sources.sunrgbd`,
  :mod:`~smallobstacle.sources.cityscapes`, docs/datasets.md).

Each returns a :class:`~smallobstacle.sources.base.FrameSource` (the interface every
reader implements: frames in order, ``ground_truth`` naming what they carry in
``frame.extras``, ``extras["sequence"]`` naming the sequence).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from itertools import islice
from pathlib import Path

import numpy as np

from smallobstacle.frame import Frame, InputError
from smallobstacle.sources.base import FrameSource
from smallobstacle.sources.rosbag import is_bag
from smallobstacle.sources.stream import SkipLog, StreamOptions

DEFAULT_SIM_FRAMES = 30
SIM_FPS = 15.0


def sim_frames(scenario: str, seed: int = 0, split: str = "test",
               frames: int = DEFAULT_SIM_FRAMES) -> Iterator[Frame]:
    """A walk of ``frames`` frames through a simulated ``scenario`` world, GT in extras."""
    from smallobstacle.sim.world import World

    with World(scenario, seed, split) as world:
        rng = np.random.default_rng(seed)
        for k, (_, obs) in enumerate(world.walk(frames, rng, fps=SIM_FPS)):
            frame = obs.to_frame(timestamp=k / SIM_FPS, name=f"sim-{scenario}-{seed}/{k:06d}")
            frame.extras.update(label=obs.label, scene=obs.scene, instance=obs.instance,
                                flow=obs.flow, flow_valid=obs.flow_valid)
            yield frame


def dataset_frames(root: str | Path, skip_log: SkipLog | None = None) -> Iterator[Frame]:
    """Every frame of a ``smallobstacle-v1`` dataset, in sequence order, GT in extras.

    With a ``skip_log``, a frame whose files cannot be read (a truncated PNG, a label out
    of range) is recorded there and skipped, as the stream readers do; the next frame of
    its sequence carries ``extras["after_skip"] = True`` (its previous frame is not the one
    its flow points to). Without one, the first bad frame raises its :class:`InputError`.
    """
    from smallobstacle.sources.smallobs import SmallObsDataset

    for seq in SmallObsDataset(root).sequences:
        gap = False
        for index in range(len(seq)):
            try:
                sample = seq[index]
            except InputError as e:
                if skip_log is None:
                    raise
                skip_log.add(f"{seq.name}/{index:06d}", "unreadable frame", str(e))
                gap = True
                continue
            frame = sample.frame  # named SEQUENCE/NNNNNN by the reader
            frame.extras.update(label=sample.label, scene=sample.scene,
                                instance=sample.obstacle_instances(), flow=sample.flow,
                                flow_valid=sample.flow_valid, path_mean=sample.path_mean,
                                sequence=sample.sequence, after_skip=gap)
            gap = False
            yield frame


def _stream_source(spec: str, limit: int | None, options: StreamOptions) -> FrameSource:
    """``tum:DIR``, ``realsense[:WxH[@FPS]]``, a ``.bag`` file or a ROS 2 bag folder."""
    if spec.startswith("tum:"):
        from smallobstacle.sources.tum import TumFolder

        return TumFolder.from_spec(spec, limit, camera=options.camera,
                                   max_time_diff_s=options.max_time_diff_s,
                                   depth_scale=options.tum_depth_scale)
    if spec.startswith("realsense"):
        from smallobstacle.sources.realsense import RealSense

        return RealSense.from_spec(spec, limit)
    from smallobstacle.sources.rosbag import RosBag

    return RosBag.from_spec(spec, limit, rgb_topic=options.rgb_topic,
                            depth_topic=options.depth_topic, info_topic=options.info_topic,
                            camera=options.camera, max_time_diff_s=options.max_time_diff_s,
                            odom_topic=options.odom_topic, odom_frame=options.odom_frame,
                            robot_frame=options.robot_frame)


@dataclass
class _Source:
    """A :class:`FrameSource` made from a function that yields the frames (restartable)."""

    name: str
    ground_truth: frozenset[str]
    frames: Callable[[], Iterator[Frame]]
    limit: int | None = None
    scene_classes: tuple[str, ...] | None = None  # what the ``scene`` ids name
    count: int | None = None  # frames it yields, when known before reading (datasets)
    skip_log: SkipLog | None = None  # frames it could not read, of the last pass
    road_scene_classes: tuple[str, ...] | None = None  # which of them are road, if it says

    def __iter__(self) -> Iterator[Frame]:
        if self.skip_log is not None:
            self.skip_log.clear()
        return islice(self.frames(), self.limit)


def open_source(spec: str, limit: int | None = None,
                stream: StreamOptions | None = None) -> FrameSource:
    """The source a ``--source`` string names (see the module docstring), at most ``limit``
    frames; errors in the string or a missing dataset are raised here, before any frame.
    ``stream``: intrinsics flags, topics and matching limit for TUM folders and bags."""
    if spec.startswith("tum:") or spec == "realsense" or spec.startswith("realsense:") or (
            is_bag(spec)):
        return _stream_source(spec, limit, stream or StreamOptions())
    if spec.startswith(("sunrgbd:", "cityscapes:")):
        from smallobstacle.sources.cityscapes import Cityscapes
        from smallobstacle.sources.sunrgbd import SunRGBD

        return (SunRGBD if spec.startswith("sunrgbd:") else Cityscapes).from_spec(spec, limit)
    if spec.startswith("sim:"):
        parts = spec.split(":")[1:]
        if not 1 <= len(parts) <= 3 or not parts[0]:
            raise InputError(f"source {spec!r}: expected sim:SCENARIO[:SEED[:SPLIT]]")
        try:
            seed = int(parts[1]) if len(parts) > 1 else 0
        except ValueError:
            raise InputError(f"source {spec!r}: seed {parts[1]!r} is not an integer") from None
        if seed < 0:
            raise InputError(f"source {spec!r}: the seed must be >= 0, got {seed}")
        split = parts[2] if len(parts) > 2 else "test"
        from smallobstacle.labels import SCENE_CLASSES
        from smallobstacle.sim.scenes import SCENARIOS, SPLITS

        if parts[0] not in SCENARIOS or split not in SPLITS:
            raise InputError(f"source {spec!r}: expected a scenario in {', '.join(SCENARIOS)} "
                             f"and a split in {', '.join(SPLITS)}")
        n = limit or DEFAULT_SIM_FRAMES
        return _Source(spec, frozenset(("label", "scene", "instance", "flow", "flow_valid")),
                       lambda: sim_frames(parts[0], seed, split, n), limit,
                       SCENE_CLASSES[parts[0]])
    else:
        path = Path(spec)
        if not path.exists():
            raise InputError(f"source {spec!r}: no such file or folder (or use sim:indoor)")
        if not (path / "meta.json").is_file():
            raise InputError(f"source {spec!r}: not a smallobstacle-v1 dataset (no meta.json)")
    from smallobstacle.sources.smallobs import SmallObsDataset

    dataset = SmallObsDataset(path)  # checks meta.json and the layout now
    carried = {"label", "instance"} | {key for key, sub in (
        ("scene", "scene"), ("flow", "flow"), ("flow_valid", "flow"), ("path_mean", "path"))
        if all(seq.has(sub) for seq in dataset.sequences)}
    classes = dataset.meta.get("scene_classes")
    roads = dataset.meta.get("road_scene_classes")
    count = len(dataset) if limit is None else min(limit, len(dataset))
    skip_log = SkipLog(spec)
    return _Source(spec, frozenset(carried), lambda: dataset_frames(path, skip_log), limit,
                   tuple(classes) if classes else None, count, skip_log,
                   tuple(roads) if roads else None)
