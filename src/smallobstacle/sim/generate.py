"""The generation job: simulated sequences written in the ``smallobstacle-v1`` format.

Benchmark splits
----------------
Fixed by name; ``smallobstacle generate --split NAME --out DIR`` writes one.

=====================  ========  ======  =========  ======  ============  =====  ======
split                  scenario  world   sequences  frames  frames total  seed   blur
=====================  ========  ======  =========  ======  ============  =====  ======
sim-indoor-train       indoor    train   40         30      1200          1101   no
sim-indoor-test        indoor    test    10         30      300           1201   no
sim-indoor-test-blur   indoor    test    10         30      300           1201   yes
sim-outdoor-train      outdoor   train   40         30      1200          2101   no
sim-outdoor-test       outdoor   test    10         30      300           2201   no
sim-outdoor-test-blur  outdoor   test    10         30      300           2201   yes
shift-adapt            indoor    shift   10         90      900           3101   no
shift-eval             indoor    shift   10         30      300           3201   no
=====================  ========  ======  =========  ======  ============  =====  ======

All at 640x480, 15 frames/s along a walk at 0.8 m/s, camera 1.2 m high pitched 15 deg
down with shake (``sim.camera.CameraModel``). *world* is the ``split`` passed to
``sim.World``: test worlds draw object meshes and floor/walkway textures that train
worlds never use, so a test score measures generalisation. The ``shift`` world is
neither (docs/datasets.md, "The shift world"): its own texture families, household
meshes and light, the camera 0.5 m up pitched 8 deg down (``sim.camera.world_camera``)
and a RealSense D415 (``DepthSensor.d400``), described in ``meta.json``'s
``depth_sensor``. ``shift-adapt`` is an *unlabelled* recording to adapt on (longer
sequences, 6 s each, for labels carried back from nearer views): rgb, depth and
``poses.txt`` only, every ``label/`` pixel 255 (ignore; the format requires the file)
and ``meta.json`` ``"labelled": false``; no scene, instance, flow or path files.
``shift-eval`` is its evaluation split, other worlds of the same kind, with every
ground-truth file. Every split's seed differs, so no two splits share a world (the
``-blur`` twins aside). A ``-blur`` split has the
same seed, hence the same worlds and trajectories as its sharp twin; its RGB is the mean
of ``BLUR_SUBFRAMES`` renders along the camera motion during an exposure of half the
frame interval centred on the frame's pose (``World.render_blurred``), and its depth
and ground truth are those of the mid-exposure pose (within a fraction of a millimetre
of the sharp frame's pose, so the labels match the sharp twin's almost pixel for pixel).

A frame is about 2.7 MB on disk (the .flo alone 2.46 MB). The time each part takes
is in docs/benchmarks.md.

What a frame holds
------------------
``rgb``, ``depth`` (the sensor model's noisy depth), ``label``, ``scene``, ``instance``,
``flow`` (current -> previous from true depth and poses, occluded pixels invalid),
``path`` (``sim.routes.walking_route``: five annotators and their mean; no file when
the frame has no local destination) and the sequence's ``poses.txt``. **Frame 0 of a
sequence has no flow file** (there is no previous frame).

Determinism and resuming
------------------------
Sequence ``s`` of a run with seed ``S`` builds its world from ``SeedSequence([S, s])``
and its trajectory from ``SeedSequence([S, s, 1])``; frame ``k``'s route noise from
``SeedSequence([S, s, k, 2])``. So every frame's bytes are a function of
``(S, s, k)`` and the size: the same command writes identical bytes, and the number
of worker processes does not matter.

Rerunning the same command resumes. A sequence whose frames are all complete (the
reader's rule, ``sources.smallobs``: rgb, depth and label present under final names)
is skipped untouched. An incomplete one is regenerated from its first missing frame
``k`` to its end (frame ``k - 1`` is rendered again, not written, for the flow of
frame ``k``); stale temporary files are removed first. A different command on the same
folder (another scenario, size, seed ...) is refused, as ``meta.json`` would disagree.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import queue as queue_lib
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smallobstacle import __version__
from smallobstacle.frame import InputError
from smallobstacle.labels import IGNORE, ROAD_SCENE_CLASSES, SCENE_CLASSES
from smallobstacle.sim.scenes import SCENARIOS
from smallobstacle.sim.scenes import SPLITS as WORLD_SPLITS
from smallobstacle.sources.smallobs import (
    FORMAT,
    SmallObsWriter,
    complete_frames,
    remove_partials,
)

FPS = 15.0            # frame rate of the walk
SPEED_M_S = 0.8       # walking speed
EXPOSURE = 0.5        # blurred splits: exposure as a fraction of the frame interval
BLUR_SUBFRAMES = 7    # renders averaged per blurred frame (odd: the middle one
                      # gives depth and labels)
MIN_SIZE, MAX_SIZE = 32, 4096
PARTS = ("render", "flow", "routes", "write")


@dataclass(frozen=True)
class Split:
    scenario: str
    world_split: str
    sequences: int
    frames: int
    seed: int
    blur: bool = False
    width: int = 640
    height: int = 480
    labelled: bool = True  # False: label/ all 255, no scene, instance, flow or path files


SPLITS: dict[str, Split] = {
    "sim-indoor-train": Split("indoor", "train", 40, 30, 1101),
    "sim-indoor-test": Split("indoor", "test", 10, 30, 1201),
    "sim-indoor-test-blur": Split("indoor", "test", 10, 30, 1201, blur=True),
    "sim-outdoor-train": Split("outdoor", "train", 40, 30, 2101),
    "sim-outdoor-test": Split("outdoor", "test", 10, 30, 2201),
    "sim-outdoor-test-blur": Split("outdoor", "test", 10, 30, 2201, blur=True),
    "shift-adapt": Split("indoor", "shift", 10, 90, 3101, labelled=False),
    "shift-eval": Split("indoor", "shift", 10, 30, 3201),
}
UNLABELLED_NOTE = ("an unlabelled recording for adapting: every label/ pixel is 255 "
                   "(ignore), written only because the format requires the file; its true "
                   "labels are not written")


@dataclass
class GenerateResult:
    """What :func:`generate` did: frame counts, wall time, and summed seconds per part."""

    out: str
    frames_written: int
    frames_skipped: int
    seconds: float
    part_seconds: dict[str, float] = field(default_factory=dict)

    @property
    def fps(self) -> float:
        return self.frames_written / self.seconds if self.seconds > 0 else 0.0


def sequence_name(index: int) -> str:
    return f"seq{index:03d}"


def check_args(scenario: str, sequences: int, frames: int, seed: int, world_split: str,
               width: int, height: int, workers: int) -> None:
    """Raise :class:`InputError` for an unknown scenario/world split or impossible sizes."""
    if scenario not in SCENARIOS:
        raise InputError(f"unknown scenario {scenario!r}; expected one of "
                         f"{', '.join(SCENARIOS)}")
    if world_split not in WORLD_SPLITS:
        raise InputError(f"unknown world split {world_split!r}; expected one of "
                         f"{', '.join(WORLD_SPLITS)}")
    for name, value in (("width", width), ("height", height)):
        if not isinstance(value, int | np.integer) or not MIN_SIZE <= value <= MAX_SIZE:
            raise InputError(f"{name} must be an integer in {MIN_SIZE}..{MAX_SIZE} pixels, "
                             f"got {value!r}")
    for name, value, hi in (("sequences", sequences, 1000), ("frames", frames, 10000),
                            ("workers", workers, 256)):
        if not isinstance(value, int | np.integer) or not 1 <= value <= hi:
            raise InputError(f"{name} must be an integer in 1..{hi}, got {value!r}")
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed!r}")


def _meta(scenario: str, sequences: int, frames: int, seed: int, world_split: str, width: int,
          height: int, blur: bool, split: str | None, labelled: bool = True) -> dict:
    from smallobstacle.sim.camera import world_camera

    camera = world_camera(world_split, width, height)
    extra = {}
    if world_split == "shift":
        extra["depth_sensor"] = depth_sensor_meta(scenario, world_split, camera.intrinsics.fx)
    if not labelled:
        extra.update(labelled=False, label_note=UNLABELLED_NOTE)
    return {
        "width": width, "height": height, "intrinsics": camera.intrinsics.to_dict(),
        "camera_height_m": camera.height_m, "camera_pitch_deg": camera.pitch_deg,
        "scenario": scenario, "scene_classes": list(SCENE_CLASSES[scenario]),
        "road_scene_classes": list(ROAD_SCENE_CLASSES[scenario]),
        "sequences": [sequence_name(s) for s in range(sequences)],
        "split": split, "world_split": world_split, "seed": seed, "blur": blur,
        "frames_per_sequence": frames, "fps": FPS,
        "generator": f"smallobstacle {__version__}", **extra,
    }


def depth_sensor_meta(scenario: str, world_split: str, focal_px: float) -> dict:
    """The world's depth sensor as ``meta.json`` records it (the shift world's D415): its
    noise rule ``sigma(z) = z^2 subpixel_px / (focal_px baseline_m)`` and the depth to
    which three sigma stay under 5 cm (``geometry.sensing.reliable_range_m``)."""
    from smallobstacle.geometry.sensing import reliable_range_m
    from smallobstacle.sim.sensor import DepthSensor

    sensor = DepthSensor.for_world(scenario, world_split, focal_px)
    return {"kind": sensor.kind, "model": "Intel RealSense D415",
            "baseline_m": sensor.baseline_m, "subpixel_px": sensor.sigma_d_px,
            "focal_px": round(float(focal_px), 4), "min_range_m": sensor.min_range_m,
            "max_range_m": sensor.max_range_m,
            "sigma_m": "z^2 * subpixel_px / (focal_px * baseline_m)",
            "reliable_range_m": round(reliable_range_m(sensor.sigma, 0.05, sensor.max_range_m),
                                      2)}


def _prepare_out(out: Path, meta: dict) -> None:
    """Create ``out`` and its ``meta.json``, or check that an existing one matches."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".write-test.{mp.current_process().pid}.partial"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise InputError(f"{out}: cannot write the output folder: {e.strerror or e}") from None
    meta_path = out / "meta.json"
    wanted = {"format": FORMAT, **meta}
    if meta_path.exists():
        try:
            have = json.loads(meta_path.read_text())
        except (OSError, json.JSONDecodeError):
            have = None
        ignore = {"generator"}
        if have is None or {k: v for k, v in have.items() if k not in ignore} != {
                k: v for k, v in wanted.items() if k not in ignore}:
            raise InputError(f"{meta_path}: holds a different dataset; choose another --out "
                             "or delete it")
        return
    SmallObsWriter(out, meta).write_meta()


@dataclass(frozen=True)
class _SequenceJob:
    out: str
    scenario: str
    world_split: str
    seed: int
    sequence: int
    frames: int
    start: int          # first frame to write
    width: int
    height: int
    blur: bool
    labelled: bool = True


def _seed(*keys: int) -> int:
    return int(np.random.SeedSequence(list(keys)).generate_state(1)[0])


def generate_sequence(job: _SequenceJob, progress=None) -> dict[str, float]:
    """Render and write frames ``job.start ..`` of one sequence; return seconds per part.

    ``progress``: optional callable ``(n_frames_done)`` called after each written frame.
    """
    from smallobstacle.sim.camera import exposure_poses, world_camera
    from smallobstacle.sim.flow import flow_from_depth
    from smallobstacle.sim.routes import walking_route
    from smallobstacle.sim.world import World

    parts = dict.fromkeys(PARTS, 0.0)
    name = sequence_name(job.sequence)
    writer = SmallObsWriter(job.out, {})
    camera = world_camera(job.world_split, job.width, job.height)
    with World(job.scenario, seed=_seed(job.seed, job.sequence), split=job.world_split,
               camera=camera, length_m=scene_length_m(job.frames)) as world:
        # frames + 2 poses: frame k is pose k + 1; its neighbours bound the blur exposure.
        poses = world.trajectory(job.frames + 2,
                                 np.random.default_rng(_seed(job.seed, job.sequence, 1)),
                                 speed=SPEED_M_S, fps=FPS)

        def render(k: int):
            noise = world.noise_rng_for(k)  # independent of call order: resumable
            pose = poses[k + 1]
            if not job.blur:
                return world.render(pose, noise_rng=noise)
            return world.render_blurred(*exposure_poses(poses[k], pose, poses[k + 2], EXPOSURE),
                                        n_sub=BLUR_SUBFRAMES, noise_rng=noise)

        if job.start == 0 or not (writer.sequence_dir(name) / "poses.txt").exists():
            writer.write_poses(name, np.arange(job.frames) / FPS,
                               np.stack([render_pose(p, job, poses, i)
                                         for i, p in enumerate(poses[1:-1])]))
        previous = render(job.start - 1) if job.start > 0 else None
        for k in range(job.start, job.frames):
            t0 = time.perf_counter()
            obs = render(k)
            t1 = time.perf_counter()
            flow = valid = route = None
            if previous is not None and job.labelled:
                flow, valid = flow_from_depth(obs.depth_true, obs.pose, previous.pose,
                                              obs.intrinsics, depth_prev_true=previous.depth_true)
            t2 = time.perf_counter()
            if job.labelled:
                route = walking_route(obs.label, seed=_seed(job.seed, job.sequence, k, 2))
            t3 = time.perf_counter()
            if job.labelled:
                writer.write_frame(name, k, obs.rgb, obs.depth, obs.label, scene=obs.scene,
                                   instance=obs.instance, flow=flow, flow_valid=valid,
                                   path=route)
            else:  # the recording a user has: no ground truth
                writer.write_frame(name, k, obs.rgb, obs.depth,
                                   np.full(obs.label.shape, IGNORE, np.uint8))
            t4 = time.perf_counter()
            for part, dt in zip(PARTS, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
                parts[part] += dt
            previous = obs
            if progress is not None:
                progress(1)
    return parts


def render_pose(pose: np.ndarray, job: _SequenceJob, poses: list[np.ndarray],
                i: int) -> np.ndarray:
    """The pose a frame's observation reports: the trajectory pose, or for a blurred frame
    the mid-exposure pose that ``World.render_blurred`` renders depth and labels at."""
    if not job.blur:
        return pose
    from smallobstacle.sim.camera import exposure_poses, interpolate_pose

    return interpolate_pose(*exposure_poses(poses[i], pose, poses[i + 2], EXPOSURE), 0.5)


def scene_length_m(frames: int) -> float:
    """Scene length for a walk of ``frames`` frames, with room for the view ahead."""
    return max(30.0, SPEED_M_S * (frames + 1) / FPS + 10.0)


_QUEUE = None


def _worker_init(q) -> None:
    global _QUEUE
    _QUEUE = q


def _worker(job: _SequenceJob) -> dict[str, float]:
    return generate_sequence(job, progress=_QUEUE.put)


def generate(out_dir: Path | str, scenario: str, sequences: int, frames: int, seed: int,
             split_kind: str = "train", width: int = 640, height: int = 480, workers: int = 2,
             blur: bool = False, split: str | None = None,
             progress_bar: bool = True, labelled: bool = True) -> GenerateResult:
    """Write ``sequences`` x ``frames`` simulated frames with all ground truth to ``out_dir``
    (``labelled=False``: without it, label/ all 255 and ``meta.json`` saying so).

    ``split_kind``: the world split (``"train"``, ``"test"`` or ``"shift"``). ``workers``: worker
    processes (forkserver/spawn context, one ``World`` per sequence per worker; 1 = this
    process). Resumes an interrupted run of the same arguments (module docstring).
    ``split``: the benchmark split name recorded in ``meta.json`` (``None`` free-form).
    Raises :class:`InputError` for bad arguments or an unwritable ``out_dir``.
    """
    from tqdm import tqdm

    check_args(scenario, sequences, frames, seed, split_kind, width, height, workers)
    out = Path(out_dir)
    _prepare_out(out, _meta(scenario, sequences, frames, seed, split_kind, width, height, blur,
                            split, labelled))
    jobs, skipped = [], 0
    for s in range(sequences):
        seq_dir = out / sequence_name(s)
        done = min(complete_frames(seq_dir), frames)
        skipped += done
        if done < frames:
            if seq_dir.exists():
                remove_partials(seq_dir)
            jobs.append(_SequenceJob(str(out), scenario, split_kind, seed, s, frames, done,
                                     width, height, blur, labelled))
    todo = sum(j.frames - j.start for j in jobs)
    parts = dict.fromkeys(PARTS, 0.0)
    t0 = time.perf_counter()
    with tqdm(total=sequences * frames, initial=skipped, unit="frame", disable=not progress_bar,
              desc=f"generate {split or scenario}", dynamic_ncols=True) as bar:
        if workers == 1 or len(jobs) <= 1:
            for job in jobs:
                _add(parts, generate_sequence(job, progress=bar.update))
        else:
            _run_pool(jobs, min(workers, len(jobs)), bar, parts)
    return GenerateResult(str(out), todo, skipped, time.perf_counter() - t0, parts)


def _add(total: dict[str, float], parts: dict[str, float]) -> None:
    for k, v in parts.items():
        total[k] += v


def _run_pool(jobs: list[_SequenceJob], workers: int, bar, parts: dict[str, float]) -> None:
    method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    ctx = mp.get_context(method)
    q = ctx.Queue()
    with ctx.Pool(workers, initializer=_worker_init, initargs=(q,)) as pool:
        pending = pool.map_async(_worker, jobs, chunksize=1)
        while not pending.ready():
            try:
                bar.update(q.get(timeout=0.2))
            except queue_lib.Empty:
                pass
        for result in pending.get():  # re-raises a worker's exception
            _add(parts, result)
        while True:
            try:
                bar.update(q.get_nowait())
            except queue_lib.Empty:
                break
