"""``smallobstacle simulate``: closed-loop episodes in the simulated world, per perception mode.

Each episode (:mod:`smallobstacle.sim.episode`) puts the robot, camera 1.2 m up, at the
start of a corridor (indoor) or sidewalk (outdoor) with 3-10 small obstacles and flat
distractors and a goal line 10-20 m ahead; each step renders RGB-D through the sensor
model (with motion blur unless ``--no-blur``), runs the pipeline, drives the plan's first
steps with a unicycle (:mod:`smallobstacle.sim.drive`) and checks the robot's footprint
against the true geometry. Episode ``i`` uses seed ``--seed + i``, the same for every
mode, so the modes drive the same episodes. ``--world-split shift`` drives them in the
shift world instead of the test world (docs/datasets.md, "The shift world": its own
textures, meshes and light, the camera 0.5 m up pitched 8 deg down, a D415 depth sensor,
whose noise rule sets the ``fused`` mode's reliable range).

Perception modes (``--perception``, comma-separated):

* ``oracle``: the true labels (:class:`~smallobstacle.segmenters.ground_truth.
  GroundTruthSegmenter`), the planner's own ceiling;
* ``range``: the range-only baseline (:class:`~smallobstacle.segmenters.range.
  RangeSegmenter`);
* ``ours``: the two-stage network (``--model FILE``, default the shipped model; or
  ``--config C --weights W``);
* ``fused``: the network's obstacles united with the range detector's confident ones
  within the sensor's reliable range (:mod:`smallobstacle.segmenters.fused`; the range
  is where three sigma of the scenario's depth noise stay under 5 cm).

Prints a markdown table (one row per scenario and mode) and, with ``--json``, one JSON
object last. ``--out DIR`` writes ``episodes.jsonl`` (every episode with its trajectory),
``summary.json`` and ``config.yaml``; ``--video PATH`` writes the first episode of each
scenario and mode as an MP4 with the overlay (``PATH`` itself when there is one of them,
else ``PATH`` with ``_SCENARIO_MODE`` before the suffix). ``--out-bag DIR`` records the
same first episodes as ROS 2 bags (``DIR`` itself, else ``DIR_SCENARIO_MODE``), as a
real robot would have recorded them: colour, depth, camera info, odometry, TF (the
mounting on ``/tf_static``) and, beside them, the plans and the commands the robot drove
(:class:`smallobstacle.ros2.messages.PlanBagWriter` with ``sensors``; stamps from
:data:`BAG_START_NS`). ``smallobstacle run --source DIR --segmenter ...`` replays such
a bag through the same pipeline and driver and gives the same plans and commands
(:mod:`smallobstacle.commands.run`).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from smallobstacle.commands._common import (
    add_backend_argument,
    add_network_arguments,
    add_set_argument,
    apply_sets,
    check_device,
    config_sha256,
    emit,
    network_config,
    network_segmenter,
    output_dir,
    output_file,
    set_values,
)
from smallobstacle.frame import InputError

MIN_HEIGHT_M = 0.05  # the fused rule's confident obstacles stand this high (and the noise)
BAG_START_NS = 1_000_000_000  # a recorded episode's time 0 (a zero stamp means "unset")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="indoor,outdoor", metavar="indoor|outdoor",
                        help="scenario(s), comma-separated (default: indoor,outdoor)")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per scenario")
    parser.add_argument("--perception", default="oracle,range,ours,fused",
                        metavar="ours|range|fused|oracle",
                        help="perception mode(s), comma-separated (default: all four)")
    add_network_arguments(parser)  # the network of ours and fused; --config: the back half too
    add_set_argument(parser)
    add_backend_argument(parser)
    parser.add_argument("--device", default="cpu", help="torch device for the network")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument("--size", default="320x240", metavar="WxH",
                        help="rendered image size (default: 320x240, the compact network's)")
    parser.add_argument("--blur", action=argparse.BooleanOptionalAction, default=True,
                        help="render motion blur at the robot's speed (default: on)")
    parser.add_argument("--partial", choices=("follow", "turn"), default="follow",
                        help="plans not reached: follow their free steps when they reach "
                             "far enough (default), or always turn (the paper's rule)")
    parser.add_argument("--heading-limit-deg", type=float, default=90.0,
                        help="recovery turns reverse rather than face further than this from "
                             "the goal's direction (default: 90; 0: no limit)")
    parser.add_argument("--memory", action=argparse.BooleanOptionalAction, default=True,
                        help="check each command against the obstacles seen in past frames "
                             "(the camera's blind zone; default: on)")
    parser.add_argument("--clearance-m", type=float, default=0.0,
                        help="the planner keeps this much more than the robot's half width "
                             "from obstacles (plans for a robot 2 x this wider; default: 0)")
    parser.add_argument("--world-split", choices=("test", "shift"), default="test",
                        help="the world the episodes are built in: the simulator's test "
                             "world (default) or the shift world (low camera, D415)")
    parser.add_argument("--goal-m", default="10,20", metavar="LO,HI",
                        help="goal distance range in metres (default: 10,20)")
    parser.add_argument("--obstacles", default="3,10", metavar="LO,HI",
                        help="small obstacles per episode (default: 3,10)")
    parser.add_argument("--video", default=None, metavar="PATH",
                        help="MP4 of the first episode (per scenario and mode) with the overlay")
    parser.add_argument("--out-bag", default=None, metavar="DIR",
                        help="record the first episode (per scenario and mode) as a ROS 2 "
                             "bag: colour, depth, camera info, odometry, TF, plans, commands")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="write episodes.jsonl, summary.json and config.yaml here")
    parser.add_argument("--workers", type=int, default=1,
                        help="episodes run in this many processes at once (one thread each)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out: keep its finished episodes (the "
                             "same settings; --episodes may grow)")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


def _choices(text: str, allowed: tuple[str, ...], what: str) -> list[str]:
    names = [t.strip() for t in str(text).split(",") if t.strip()]
    bad = [n for n in names if n not in allowed]
    if bad or not names:
        raise InputError(f"unknown {what} {(bad or [text])[0]!r} (expected one or more of "
                         f"{', '.join(allowed)}, comma-separated)")
    return list(dict.fromkeys(names))


def _pair(text: str, kind, flag: str) -> tuple:
    try:
        values = [kind(t) for t in str(text).split(",")]
    except ValueError:
        raise InputError(f"{flag} {text!r}: expected LO,HI (or one value)") from None
    if len(values) not in (1, 2):
        raise InputError(f"{flag} {text!r}: expected LO,HI (or one value)")
    return (values[0], values[-1])


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise InputError(f"--size {text!r}: expected WxH, e.g. 320x240") from None
    if not (32 <= w <= 1280 and 24 <= h <= 960):
        raise InputError(f"--size {text!r}: outside 32x24 .. 1280x960")
    return w, h


def episode_config(args: argparse.Namespace):
    """The :class:`~smallobstacle.sim.episode.EpisodeConfig` the arguments name."""
    from smallobstacle.sim.episode import EpisodeConfig

    width, height = _size(args.size)
    if not 0 <= args.clearance_m <= 1:
        raise InputError(f"--clearance-m must be in [0, 1] m, got {args.clearance_m}")
    if not args.heading_limit_deg >= 0:
        raise InputError(f"--heading-limit-deg must be >= 0, got {args.heading_limit_deg}")
    return EpisodeConfig(width=width, height=height, split=args.world_split,
                         blur=args.blur, partial=args.partial,
                         memory=args.memory,
                         heading_limit_deg=args.heading_limit_deg or None,
                         goal_m=_pair(args.goal_m, float, "--goal-m"),
                         obstacles=_pair(args.obstacles, int, "--obstacles"))


def _segmenter(mode: str, network, reliable_m: float):
    """A fresh segmenter of ``mode`` for one episode (the network itself is reused)."""
    from smallobstacle.segmenters.fused import FusedSegmenter
    from smallobstacle.segmenters.ground_truth import GroundTruthSegmenter
    from smallobstacle.segmenters.range import RangeSegmenter

    if mode == "oracle":
        return GroundTruthSegmenter()
    geometric = RangeSegmenter()  # a fresh tracker, seeded as run's: a recording replays
    if mode == "range":
        return geometric
    if mode == "ours":
        return network
    return FusedSegmenter(network, geometric, reliable_range_m=reliable_m,
                          min_height_m=MIN_HEIGHT_M)


def _video_path(path: str, scenario: str, mode: str, single: bool) -> Path:
    p = Path(path)
    return p if single else p.with_name(f"{p.stem}_{scenario}_{mode}{p.suffix or '.mp4'}")


def _bag_path(path: str, scenario: str, mode: str, single: bool) -> str:
    p = Path(path) if single else Path(f"{path}_{scenario}_{mode}")
    if p.exists():
        raise InputError(f"--out-bag {p}: already exists (a bag is written to a new folder)")
    return str(p)


def overlay(frame, result, plan, state, mode: str) -> np.ndarray:
    """One video frame: the paper's overlay (road contour, obstacles, path, status) and a
    line with the mode, the time and the distance along the route."""
    import cv2

    from smallobstacle.viz import draw_overlay

    road = result.refined_road if result is not None else np.zeros(frame.depth.shape, np.uint8)
    image = draw_overlay(frame.rgb, road, plan)
    text = f"{mode}  t {frame.timestamp:4.1f} s  x {state[0]:4.1f} m"
    scale = max(0.35, frame.width / 900)
    cv2.putText(image, text, (4, frame.height - 6), cv2.FONT_HERSHEY_SIMPLEX, scale,
                (255, 255, 255), 1, cv2.LINE_AA)
    return image


def _targets(summaries: dict) -> dict:
    """Issue 21's closed-loop targets where the modes they compare were run (None where
    not): ``oracle`` >= 99 % success, ``ours`` and ``fused`` >= 97 %, on the small-only
    episodes ``ours`` within 3 points of ``oracle``, no mode hitting an obstacle >= 10 cm."""
    def rate(modes: dict, mode: str, at_least: float) -> bool | None:
        return None if mode not in modes else modes[mode]["success_rate"] >= at_least

    out = {}
    for scenario, modes in summaries.items():
        ours, oracle = modes.get("ours"), modes.get("oracle")
        small_gap = None
        if ours and oracle and ours["small_only_success_rate"] is not None \
                and oracle["small_only_success_rate"] is not None:
            small_gap = 100.0 * (ours["small_only_success_rate"]
                                 - oracle["small_only_success_rate"])
        out[scenario] = {
            "oracle_success_ge_99": rate(modes, "oracle", 0.99),
            "ours_success_ge_97": rate(modes, "ours", 0.97),
            "fused_success_ge_97": rate(modes, "fused", 0.97),
            "small_only_ours_minus_oracle_pp": small_gap,
            "small_only_ours_within_3pp": None if small_gap is None else small_gap >= -3.0,
            "hits_ge_10cm": {m: s["collisions_by_kind"].get("obstacle>=10cm", 0)
                             for m, s in modes.items()},
        }
    return out


class _Runner:
    """Runs single episodes ``(scenario, mode, index)`` for one process: the network (if
    a mode needs it), the back half and the episodes are built once per process."""

    def __init__(self, args: argparse.Namespace, threads: int | None = None) -> None:
        from smallobstacle.config import planning_config, postprocess_config
        from smallobstacle.planning.backhalf import BackHalf

        self.args = args
        self.episode_cfg = episode_config(args)
        self.modes = _choices(args.perception, _perceptions(), "perception mode")
        self.network = None
        if {"ours", "fused"} & set(self.modes):
            kwargs = {} if threads is None else {"threads": threads}
            self.network = network_segmenter(args, backend=args.backend,
                                             device=check_device(args.device), **kwargs)
        # One back half for every mode: the network's config (a model file carries its own).
        self.cfg = apply_sets(getattr(self.network, "config", None) or network_config(args),
                              args.set)
        # The planner inflates obstacles by the robot's half width plus the clearance.
        planning = dataclasses.replace(
            planning_config(self.cfg),
            robot_width_m=self.episode_cfg.robot.width_m + 2.0 * args.clearance_m)
        self.back_half = BackHalf(postprocess_config(self.cfg), planning)
        self._specs: dict[tuple[str, int], object] = {}
        self._reliable: dict[str, float] = {}

    def spec(self, scenario: str, index: int):
        from smallobstacle.sim.episode import make_episode

        key = (scenario, index)
        if key not in self._specs:
            self._specs[key] = make_episode(scenario, self.args.seed + index, self.episode_cfg)
        return self._specs[key]

    def reliable_m(self, scenario: str) -> float:
        from smallobstacle.geometry.sensing import reliable_range_m
        from smallobstacle.sim.sensor import DepthSensor

        if scenario not in self._reliable:
            camera = self.episode_cfg.camera(scenario)
            sensor = DepthSensor.for_world(scenario, self.episode_cfg.split,
                                           camera.intrinsics.fx)
            self._reliable[scenario] = reliable_range_m(sensor.sigma, MIN_HEIGHT_M,
                                                        sensor.max_range_m)
        return self._reliable[scenario]

    def episode(self, scenario: str, mode: str, index: int, video: str | None,
                bag: str | None = None) -> dict:
        """One episode's :meth:`EpisodeResult.to_json`, with its overlay video and its
        recording (``bag``, a ROS 2 bag folder) when named."""
        from smallobstacle.pipeline import Pipeline, costmap_cloud
        from smallobstacle.ros2.messages import PlanBagWriter
        from smallobstacle.sim.episode import run_episode
        from smallobstacle.viz import VideoWriter

        spec = self.spec(scenario, index)
        pipeline = Pipeline(_segmenter(mode, self.network, self.reliable_m(scenario)),
                            self.back_half)
        with contextlib.ExitStack() as stack:
            writer = recorder = None
            if video is not None:
                writer = stack.enter_context(VideoWriter(video,
                                                         fps=self.episode_cfg.control_hz))
            if bag is not None:
                recorder = stack.enter_context(PlanBagWriter(bag, sensors=True))

            def hook(frame, result, plan, state, command):
                if writer is not None:
                    writer.write(overlay(frame, result, plan, state, mode))
                if recorder is not None:
                    stamp = BAG_START_NS + round(frame.timestamp * 1e9)
                    recorder.write_sensors(frame, state, command, stamp)
                    cloud = None if result is None else costmap_cloud(frame, result)
                    recorder.write(plan, stamp, None, cloud, command)

            return run_episode(spec, pipeline, mode, self.episode_cfg,
                               on_step=hook if writer or recorder else None).to_json()


_RUNNER: _Runner | None = None  # the worker process's runner (--workers > 1)


def _init_worker(args: argparse.Namespace) -> None:
    import torch

    global _RUNNER
    torch.set_num_threads(1)
    _RUNNER = _Runner(args, threads=1)


def _worker_args(args: argparse.Namespace, runner: _Runner) -> argparse.Namespace:
    """The arguments each worker builds its runner from: with onnxruntime graphs that this
    process exported to a temporary folder (no ``--onnx-dir``), that folder, so the
    workers load the same graphs instead of exporting (and, stopped by ``Pool.terminate``,
    leaving behind) a copy each."""
    if args.onnx_dir is not None or getattr(runner.network, "backend_name", None) != "onnxruntime":
        return args
    return argparse.Namespace(**{**vars(args), "onnx_dir": str(runner.network.backend.dir)})


def _work(task: tuple) -> dict:
    return _RUNNER.episode(*task)


def _perceptions() -> tuple[str, ...]:
    from smallobstacle.sim.episode import PERCEPTIONS

    return PERCEPTIONS


# What defines a run's episodes: --resume continues only a run with the same values
# (``overrides``: the --set values; ``config_sha256``: the resolved config they give).
RUN_KEYS = ("scenarios", "perception", "seed", "world_split", "size", "blur", "partial",
            "heading_limit_deg", "memory", "clearance_m", "goal_m", "obstacles", "config", "model",
            "precision", "overrides", "config_sha256")


def _recorded(run: dict, key: str, now=None):
    """``run[key]`` of a ``run.json``; one written before ``precision`` was recorded ran
    its network (if any: ``model`` names it) in float32, one written before the
    overrides were is read as without any (so a resume with some is refused), and its
    missing ``config_sha256`` as this run's (``now``)."""
    if key == "precision" and key not in run:
        return "fp32" if run.get("model") else None
    if key == "overrides" and key not in run:
        return {}
    if key == "config_sha256" and key not in run:
        return now
    if key == "world_split" and key not in run:
        return "test"  # written before --world-split
    return run.get(key)


def _resume_records(out: Path, run: dict) -> dict[tuple, dict]:
    """The episodes an earlier run with the same settings wrote to ``out``, keyed by
    ``(scenario, perception, seed)``; an :class:`InputError` when its settings differ."""
    path, run_file = out / "episodes.jsonl", out / "run.json"
    if not run_file.exists():
        raise InputError(f"--resume: {out} holds no simulate run (no run.json)")
    before = json.loads(run_file.read_text())
    for key in RUN_KEYS:
        if key in ("scenarios", "perception"):
            continue  # a resumed run may add or drop scenarios and modes
        if _recorded(before, key, run.get(key)) != run.get(key):
            raise InputError(f"--resume: {out} was run with {key} = {_recorded(before, key)!r}, "
                             f"this run has {run.get(key)!r}")
    return read_episodes(path) if path.exists() else {}


def read_episodes(path: str | Path) -> dict[tuple[str, str, int], dict]:
    """The episodes of an ``episodes.jsonl`` (``--out DIR``), keyed by ``(scenario,
    perception, seed)``; a line cut short by a kill is skipped."""
    records = {}
    for line in Path(path).read_text().splitlines():
        try:
            r = json.loads(line)
        except ValueError:
            continue  # a line cut short by a kill
        records[(r["scenario"], r["perception"], r["seed"])] = r
    return records


def run(args: argparse.Namespace) -> int:
    from smallobstacle.sim.episode import SCENARIOS, EpisodeResult, format_table, summarize

    scenarios = _choices(args.scenario, SCENARIOS, "scenario")
    if args.episodes < 1:
        raise InputError(f"--episodes must be at least 1, got {args.episodes}")
    if args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    if args.workers < 1:
        raise InputError(f"--workers must be at least 1, got {args.workers}")
    if args.resume and not args.out:
        raise InputError("--resume continues the run in --out DIR: name it")
    runner = _Runner(args)  # validates everything (and builds the network) before work
    cfg, network, modes = runner.cfg, runner.network, runner.modes
    run_info = {"scenarios": scenarios, "perception": modes, "seed": args.seed,
                "world_split": args.world_split,
                "size": list(_size(args.size)), "blur": args.blur, "partial": args.partial,
                "heading_limit_deg": args.heading_limit_deg, "clearance_m": args.clearance_m,
                "memory": args.memory,
                "goal_m": list(_pair(args.goal_m, float, "--goal-m")),
                "obstacles": list(_pair(args.obstacles, int, "--obstacles")),
                "config": cfg.get("name"), "model": getattr(network, "model_sha256", None),
                "precision": None if network is None else network.precision,
                "overrides": set_values(args.set), "config_sha256": config_sha256(cfg)}
    out, done = None, {}
    if args.out:
        out = Path(args.out)
        if args.resume:
            done = _resume_records(out, run_info)
        out = output_dir(args.out, cfg, config_source=args.config)
        (out / "run.json").write_text(json.dumps(run_info, indent=1))
        log_file = open(out / "episodes.jsonl", "a" if args.resume else "w")
    single = len(scenarios) * len(modes) == 1
    order = sorted(modes, key=lambda m: m != "oracle")
    # Episode by episode across scenarios and modes: a run stopped early has compared
    # the modes on the same episodes.
    tasks, videos, bags = [], [], []
    for i in range(args.episodes):
        for scenario in scenarios:
            for mode in order:
                video = bag = None
                if args.video and i == 0:
                    video = str(output_file(_video_path(args.video, scenario, mode, single),
                                            "--video"))
                    videos.append(video)
                if args.out_bag and i == 0:
                    bag = _bag_path(args.out_bag, scenario, mode, single)
                    bags.append(bag)
                if (scenario, mode, args.seed + i) not in done:
                    tasks.append((scenario, mode, i, video, bag))
    records = dict(done)
    bar = tqdm(total=len(tasks), desc="episodes", unit="episode")
    pool = None
    try:
        if args.workers > 1 and len(tasks) > 1:
            import multiprocessing

            pool = multiprocessing.get_context("spawn").Pool(
                args.workers, initializer=_init_worker, initargs=(_worker_args(args, runner),))
            results = pool.imap_unordered(_work, tasks)
        else:
            results = (runner.episode(*task) for task in tasks)
        for r in results:
            records[(r["scenario"], r["perception"], r["seed"])] = r
            if out is not None:
                log_file.write(json.dumps(r) + "\n")
                log_file.flush()
            bar.update(1)
            bar.set_postfix_str(f"{r['scenario']} {r['perception']} {r['outcome']}")
        if pool is not None:
            pool.close()  # the workers exit as processes do, not by terminate()'s signal
            pool.join()
    finally:
        bar.close()
        if pool is not None:
            pool.terminate()
        if out is not None:
            log_file.close()
    summaries: dict[str, dict[str, dict]] = {}
    rows = []
    for scenario in scenarios:
        seeds = [args.seed + i for i in range(args.episodes)]
        per_mode = {m: [EpisodeResult.from_json(records[(scenario, m, s)]) for s in seeds]
                    for m in order}
        oracle = ({(r.scenario, r.seed): r for r in per_mode["oracle"]}
                  if "oracle" in per_mode else None)
        summaries[scenario] = {m: summarize(per_mode[m], oracle) for m in modes}
        rows += [(scenario, m, summaries[scenario][m]) for m in modes]
    table = format_table(rows)
    print(table)
    report = {**run_info, "episodes": args.episodes, "workers": args.workers,
              "summary": summaries, "targets": _targets(summaries), "videos": videos,
              "bags": bags,
              "out": None if out is None else str(out)}
    if out is not None:
        (out / "summary.json").write_text(json.dumps({**report, "table": table}, indent=1))
    if args.json:
        emit(report, True)
    return 0
