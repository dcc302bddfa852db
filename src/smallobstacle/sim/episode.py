"""Closed-loop episodes in the simulated world (beyond the paper, which judges single frames):
the robot drives, and an episode ends on the goal, a collision or a time-out.

**Setup** (:func:`make_episode`, deterministic in ``(scenario, seed)``):

* the scene is a random one of :func:`smallobstacle.sim.scenes.build_scene` (the test
  split, so meshes and floors the training split never shows; ``split="shift"``: the
  shift world, with its camera 0.5 m up pitched 8 deg down and its D415 depth sensor,
  :func:`~smallobstacle.sim.camera.world_camera`), indoors always a corridor
  (a scene whose side walls stand more than 3.2 m apart, a room, is drawn again);
* the goal is a line across the route at ``x = goal_x``, 10-20 m from the start: the
  paper's planner follows the road to a local destination and takes no goal, so
  "arriving" is crossing that line, with the robot's centre, before the time limit
  (``time_limit_factor * goal_x / max speed + 10 s``; an episode that makes no 0.25 m of
  progress along the route for ``stuck_s`` seconds is a time-out at once, ``stuck``);
* the scene's own small obstacles are replaced by 3-10 new ones (5-50 cm, drawn by
  :func:`~smallobstacle.sim.scenes.small_obstacles`: boxes, cylinders, spheres, test
  meshes, a quarter coloured like the floor) between 2 m and the goal across the walkway;
  in ``small_only_fraction`` of the episodes all of them are at most 10 cm tall, so
  the comparison on small obstacles has episodes to count; the scene's flat distractors
  (markings, stains, shadows, mats, covers) stay;
* the episode must be passable: a disc of the robot's half width plus
  ``passage_margin_m`` (0.2 m: a 0.9 m clear passage for the 0.5 m robot, the ADA's
  minimum clear width of 36 in) fits through from the start to the goal line among the
  bounding boxes of everything the robot can touch
  (:meth:`~smallobstacle.sim.drive.Collider.occupancy`, a distance transform and
  connected components); otherwise the obstacles, then the scene, are drawn again.

**The loop** (:func:`run_episode`), one step every ``1 / control_hz`` seconds of simulated
time: render RGB-D through the sensor model at the robot's pose (camera 1.2 m up,
pitched 15 deg down; with ``blur``, physical motion blur of the ``exposure_s`` exposure
along the motion the robot is executing: ``World.render_blurred`` with sub-frames at most
2 px of image motion apart, up to ``max_blur_renders``; none when the image moves less
than 2 px, as in straight driving at 0.5 m/s); run the pipeline (its flow state carries
over from step to step; reset at the start); turn the plan into a command
(:class:`smallobstacle.sim.drive.Driver`: pure pursuit on the plan's first steps, the
15 deg recovery turn when it is not ``reached`` and its free steps do not reach 1 m
past the look-ahead point, never past ``heading_limit_deg`` from the goal's direction);
with ``memory`` (the default) check it against the obstacles of past frames
(:class:`~smallobstacle.planning.memory.ObstacleMemory`, fed the segmenter's road and
the frame's depth) and replace it by a detour when it would touch one
(:meth:`~smallobstacle.sim.drive.Driver.guard`); drive it with the unicycle for one step,
checking the footprint against the true geometry along the way
(:class:`smallobstacle.sim.drive.Collider`). A frame the pipeline fails on is a ``stop``
plan: the robot stands still for that step and the episode goes on.

**Metrics** (:func:`summarize`): success rate, collisions per episode and per 100 m,
time-outs, mean speed, path length relative to the oracle's on the same seeds, compute
per step, the success on the small-only episodes and the collisions by obstacle height.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from smallobstacle import labels
from smallobstacle.frame import Frame, InputError
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.planning.apf import Plan, stop_plan
from smallobstacle.planning.control import (
    CONTROL_HZ,
    LOOKAHEAD_MARGIN_M,
    MEMORY_KEEP_M,
    GuardedDriver,
    camera_driver,
    nearest_ground_m,
)
from smallobstacle.sim.camera import CameraModel, world_camera
from smallobstacle.sim.drive import Collider, Robot, arc, sweep_times
from smallobstacle.sim.scenes import (
    SCENARIOS,
    SPLITS,
    Part,
    Scene,
    build_scene,
    mesh_vertices,
    quat_matrix,
    small_obstacles,
)
from smallobstacle.sim.world import World

log = logging.getLogger(__name__)

PERCEPTIONS = ("ours", "fused", "range", "oracle")
OUTCOMES = ("goal", "collision", "timeout")
SMALL_M = 0.10             # "small": at most 10 cm tall
BLUR_MIN_PX = 2.0          # less image motion than this in the exposure is not rendered
PROGRESS_M = 0.25          # progress along the route that resets the stuck clock
MAX_CORRIDOR_M = 3.2       # indoor corridors are 1.8-3.2 m wide (sim.scenes.indoor)
FIRST_OBSTACLE_X_M = 2.0   # obstacles stand between here and the goal line
_FLOOR = {"indoor": ("floor", "objects"), "outdoor": ("walk", "object")}  # texture, class


@dataclass(frozen=True)
class EpisodeConfig:
    """How episodes are built and run. Sizes in pixels, times in seconds, lengths in metres."""

    width: int = 320
    height: int = 240
    split: str = "test"
    goal_m: tuple[float, float] = (10.0, 20.0)
    obstacles: tuple[int, int] = (3, 10)
    small_only_fraction: float = 1 / 3
    control_hz: float = CONTROL_HZ
    blur: bool = True
    exposure_s: float = 0.03
    max_blur_renders: int = 5
    time_limit_factor: float = 2.0
    stuck_s: float = 20.0             # no 0.25 m of progress along the route for this long
    lookahead_margin_m: float = LOOKAHEAD_MARGIN_M  # pure pursuit: this past the nearest ground
    passage_margin_m: float = 0.2     # free passage: the robot's width plus this on each side
    partial: str = "follow"           # plans not reached: "follow" their free steps or "turn"
    heading_limit_deg: float | None = 90.0  # recovery turns stay this close to the goal's side
    memory: bool = True               # guard commands with the blind zone's obstacle memory
    memory_keep_m: float = MEMORY_KEEP_M  # ... holding obstacle points this close to the robot
    robot: Robot = field(default_factory=Robot)

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise InputError(f"unknown split {self.split!r} (expected {', '.join(SPLITS)})")
        lo, hi = self.goal_m
        if not 0 < lo <= hi <= 500:
            raise InputError(f"goal distance range {self.goal_m} m: need 0 < low <= high <= 500")
        lo, hi = self.obstacles
        if not 0 <= lo <= hi <= 50:
            raise InputError(f"obstacle count range {self.obstacles}: need 0 <= low <= high "
                             "<= 50")
        if not (self.control_hz > 0 and self.exposure_s >= 0 and self.max_blur_renders >= 1
                and self.time_limit_factor > 0 and self.stuck_s > 0
                and 0 <= self.small_only_fraction <= 1):
            raise InputError("episode config: control_hz, time_limit_factor, stuck_s must be "
                             "positive, exposure_s >= 0, max_blur_renders >= 1, "
                             "small_only_fraction in [0, 1]")

    @property
    def dt(self) -> float:
        return 1.0 / self.control_hz

    def camera(self, scenario: str) -> CameraModel:
        """The robot's camera at this config's image size: 1.2 m up, pitched 15 deg down
        (the shift world's: 0.5 m up, 8 deg down, :func:`~smallobstacle.sim.camera.
        world_camera`)."""
        return world_camera(self.split, self.width, self.height,
                            far=60.0 if scenario == "indoor" else 120.0)


@dataclass(frozen=True)
class Obstacle:
    """One small obstacle of an episode: its index in ``scene.parts``, instance group,
    ground position (m) and height (m)."""

    part: int
    group: int
    x: float
    y: float
    height_m: float


@dataclass
class EpisodeSpec:
    """A built episode: the scene, the goal line ``x = goal_x`` and the start ``(x, y, yaw)``."""

    scenario: str
    seed: int
    scene: Scene
    goal_x: float
    obstacles: list[Obstacle] = field(default_factory=list)
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def small_only(self) -> bool:
        """All of its obstacles (at least one) are at most 10 cm tall."""
        return bool(self.obstacles) and all(o.height_m <= SMALL_M for o in self.obstacles)


def part_top(part: Part) -> float:
    """The highest point of a part above z = 0 (metres)."""
    z = float(part.position[2])
    r = quat_matrix(part.orientation)
    if part.shape == "box":
        return z + float(np.abs(r[2]) @ (np.asarray(part.size) / 2))
    if part.shape == "cylinder":
        radius, height = part.size
        return z + abs(r[2, 2]) * height / 2 + math.sqrt(max(0.0, 1 - r[2, 2] ** 2)) * radius
    if part.shape == "sphere":
        return z + float(part.size[0])
    if part.shape == "mesh":
        return z + float(part.size[0] * (mesh_vertices(part.mesh_file) @ r.T)[:, 2].max())
    return z


def walkway(scene: Scene) -> tuple[float, float]:
    """``(y_right, y_left)`` metres of the walkable band along the route, read from the
    layout :mod:`smallobstacle.sim.scenes` builds: indoors the two side walls' faces,
    outdoors the walkway slab (``InputError`` for another layout)."""
    if scene.scenario == "indoor":
        ys = [p.position[1] for p in scene.parts if p.scene_class == "wall"
              and p.shape == "box" and p.size[1] == 0.1 and p.size[0] >= scene.length_m]
        if len(ys) == 2:
            return min(ys) + 0.05, max(ys) - 0.05
    else:
        slabs = [p for p in scene.parts if p.walkable and p.texture == "walk"
                 and p.position[1] == 0.0]
        if slabs:
            return -slabs[0].size[1] / 2, slabs[0].size[1] / 2
    raise InputError(f"{scene.scenario} scene: no walkway in its layout (not a built scene)")


def _is_small_obstacle(part: Part) -> bool:
    return part.obstacle and 0 < part.group < 1000  # furniture, cars, poles: groups >= 1000


def _draw_obstacles(rng: np.random.Generator, scene: Scene, goal_x: float, n: int,
                    small_only: bool) -> list[Part]:
    """``n`` small obstacles for ``scene``'s walkway before the goal (groups 1..n)."""
    if n == 0:
        return []
    texture, cls = _FLOOR[scene.scenario]
    floor = next(p for p in scene.parts if p.walkable and p.texture == texture)
    y_r, y_l = walkway(scene)
    band = (max(y_r + 0.15, -1.3), min(y_l - 0.15, 1.3))
    xs = (FIRST_OBSTACLE_X_M, max(FIRST_OBSTACLE_X_M + 0.5, goal_x - 0.3))
    pool: list[Part] = []
    for _ in range(20):  # draw plenty, keep n of those that fit
        drawn = small_obstacles(rng, scene.split, xs, band, cls, scene.floor_colour, texture,
                                floor.period_m, 4.0 * n / (xs[1] - xs[0]), first_group=1,
                                obstacle_textures=tuple(k for k in scene.textures
                                                        if k.startswith("obstacle-")))
        pool = [p for p in drawn if not small_only or part_top(p) <= SMALL_M]
        if len(pool) >= n:
            break
    pick = np.sort(rng.choice(len(pool), size=min(n, len(pool)), replace=False))
    return [dataclasses.replace(pool[k], group=i + 1) for i, k in enumerate(pick)]


def passable(scene: Scene, goal_x: float, robot: Robot, start=(0.0, 0.0, 0.0),
             cell_m: float = 0.02, margin_m: float = 0.2) -> bool:
    """Whether a disc of ``robot.width_m / 2 + margin_m`` can travel from ``start`` to the
    line ``x = goal_x`` among the bounding boxes of everything the robot can touch, and the
    robot does not touch anything at ``start``."""
    x_range, y_range = (start[0] - 1.0, goal_x + 1.0), (start[1] - 4.0, start[1] + 4.0)
    with Collider(scene, robot) as collider:
        if collider.contacts(start):
            return False
        grid = collider.occupancy(x_range, y_range, cell_m)
    free = cv2.distanceTransform((~grid).astype(np.uint8), cv2.DIST_L2, 5) * cell_m
    ok = (free >= robot.width_m / 2 + margin_m).astype(np.uint8)
    _, ids = cv2.connectedComponents(ok, connectivity=8)
    row = int((start[1] - y_range[0]) / cell_m)
    col = int((start[0] - x_range[0]) / cell_m)
    goal_col = int(math.ceil((goal_x - x_range[0]) / cell_m))
    return bool(ids[row, col] != 0 and (ids[:, goal_col:] == ids[row, col]).any())


def make_episode(scenario: str, seed: int, cfg: EpisodeConfig | None = None) -> EpisodeSpec:
    """The episode ``(scenario, seed)`` (module docstring); the same arguments give the
    same episode."""
    cfg = cfg or EpisodeConfig()
    if scenario not in SCENARIOS:
        raise InputError(f"unknown scenario {scenario!r} (expected one of "
                         f"{', '.join(SCENARIOS)})")
    if not (isinstance(seed, int | np.integer) and seed >= 0):
        raise InputError(f"episode seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng([int(seed), SCENARIOS.index(scenario), 10])
    goal_x = float(rng.uniform(*cfg.goal_m))
    for _ in range(50):
        scene = build_scene(scenario, rng, cfg.split, max(5.0, goal_x + 8.0))
        y_r, y_l = walkway(scene)
        if scenario == "indoor" and y_l - y_r > MAX_CORRIDOR_M + 1e-6:
            continue  # a room, not a corridor
        base = [p for p in scene.parts if not _is_small_obstacle(p)]
        small_only = bool(rng.random() < cfg.small_only_fraction)
        n = int(rng.integers(cfg.obstacles[0], cfg.obstacles[1] + 1))
        for _ in range(10):
            chosen = _draw_obstacles(rng, scene, goal_x, n, small_only)
            candidate = dataclasses.replace(scene, parts=base + chosen,
                                            obstacle_groups=[p.group for p in chosen])
            if passable(candidate, goal_x, cfg.robot, margin_m=cfg.passage_margin_m):
                obstacles = [Obstacle(len(base) + i, p.group, float(p.position[0]),
                                      float(p.position[1]), float(part_top(p)))
                             for i, p in enumerate(chosen)]
                return EpisodeSpec(scenario, int(seed), candidate, goal_x, obstacles)
    raise RuntimeError(f"no passable {scenario} episode for seed {seed} after 500 draws")


# --------------------------------------------------------------------------------------
# The loop
# --------------------------------------------------------------------------------------
@dataclass
class EpisodeResult:
    """One episode's outcome and measurements (metres, seconds, milliseconds)."""

    scenario: str
    seed: int
    perception: str
    outcome: str                       # goal | collision | timeout
    goal_m: float
    obstacles: int
    small_only: bool
    time_s: float
    distance_m: float
    steps: int
    statuses: dict[str, int]
    perception_failures: int
    collision: dict | None             # what was hit: part, kind, scene_class, height_m, x, y
    ms_per_step: dict[str, float]      # render, perception, control, total (means)
    blur_renders: float                # mean renders per step
    trajectory: np.ndarray             # (steps + 1, 3) x, y, yaw after each step
    stuck: bool = False                # a time-out called early: no progress for stuck_s
    fusion: dict | None = None         # the fused rule's added blobs, judged by the truth
    wall_s: float = 0.0
    guarded: int = 0                   # steps whose command the obstacle memory changed

    @property
    def mean_speed_mps(self) -> float:
        return self.distance_m / self.time_s if self.time_s > 0 else 0.0

    def to_json(self, trajectory: bool = True) -> dict:
        out = {k: v for k, v in dataclasses.asdict(self).items() if k != "trajectory"}
        out["mean_speed_mps"] = round(self.mean_speed_mps, 4)
        for key in ("goal_m", "time_s", "distance_m", "blur_renders", "wall_s"):
            out[key] = round(float(out[key]), 4)
        out["ms_per_step"] = {k: round(v, 3) for k, v in self.ms_per_step.items()}
        if trajectory:
            out["trajectory"] = np.round(self.trajectory, 4).tolist()
        return out

    @classmethod
    def from_json(cls, record: dict) -> EpisodeResult:
        """The result :meth:`to_json` wrote (the trajectory empty when it was left out)."""
        fields = {f.name for f in dataclasses.fields(cls)}
        values = {k: v for k, v in record.items() if k in fields}
        values["trajectory"] = np.asarray(record.get("trajectory", []),
                                          np.float64).reshape(-1, 3)
        return cls(**values)


def camera_pose(camera: CameraModel, state) -> np.ndarray:
    """The camera's ``(4, 4)`` pose on the robot at ``state = (x, y, yaw)``."""
    return camera.pose_at(float(state[0]), float(state[1]), math.degrees(float(state[2])))


def blur_renders(v: float, w: float, cfg: EpisodeConfig, camera: CameraModel,
                 nearest_depth_m: float) -> int:
    """Sub-frames for the exposure of a robot moving at ``(v, w)``: odd, at most 2 px of
    image motion apart, up to ``cfg.max_blur_renders``; 1 below 2 px of motion. The image
    motion is bounded by the rotation's ``fx |w| e`` plus the forward motion's expansion
    at the image corner of the nearest ground, ``r |v| e / z``."""
    if not cfg.blur or cfg.exposure_s == 0:
        return 1
    k, e = camera.intrinsics, cfg.exposure_s
    corner = math.hypot(camera.width / 2, camera.height / 2)
    motion_px = k.fx * abs(w) * e + corner * abs(v) * e / nearest_depth_m
    if motion_px < BLUR_MIN_PX:
        return 1
    n = math.ceil(motion_px / 2) + 1
    return int(min(n + (n + 1) % 2, cfg.max_blur_renders - (cfg.max_blur_renders + 1) % 2))


def _fusion_counts(added: np.ndarray, label: np.ndarray) -> tuple[int, int, int]:
    """``(blobs on true road only, blobs touching a true obstacle, pixels on true road)`` of
    the fused rule's added mask."""
    n, ids = cv2.connectedComponents(added.astype(np.uint8), connectivity=8)
    if n <= 1:
        return 0, 0, 0
    counts = np.zeros((n, 3), np.int64)  # per blob: road, obstacle, others (and ignore)
    np.add.at(counts, (ids[added], np.minimum(label[added], labels.OTHERS)), 1)
    blobs = counts[1:]
    false = int((blobs[:, labels.ROAD] == blobs.sum(axis=1)).sum())
    return false, int((blobs[:, labels.OBSTACLE] > 0).sum()), int(blobs[:, labels.ROAD].sum())


StepHook = Callable[[Frame, object, Plan, np.ndarray, tuple[float, float]], None]


def run_episode(spec: EpisodeSpec, pipeline, perception: str, cfg: EpisodeConfig | None = None,
                on_step: StepHook | None = None) -> EpisodeResult:
    """Drive ``spec`` with ``pipeline`` (a :class:`~smallobstacle.pipeline.Pipeline`; its
    ``reset`` is called first) until the goal, a collision or the time limit (module
    docstring). ``perception`` names the mode in the result; ``on_step(frame, result,
    plan, state, command)`` sees every step: the robot's ``state`` ``(x, y, yaw)`` when
    the frame was taken and the ``(v, w)`` it then drove (``result`` None when the
    pipeline failed)."""
    cfg = cfg or EpisodeConfig()
    robot, dt = cfg.robot, cfg.dt
    camera = cfg.camera(spec.scenario)
    ground = GroundModel(camera.intrinsics, camera.height_m, camera.pitch_deg)
    nearest_x = nearest_ground_m(ground, camera.width, camera.height)  # for the blur
    nearest_depth = nearest_x * math.cos(math.radians(camera.pitch_deg)) \
        + camera.height_m * math.sin(math.radians(camera.pitch_deg))
    driver = GuardedDriver(camera_driver(ground, camera.width, camera.height, robot, dt,
                                         cfg.lookahead_margin_m, partial=cfg.partial,
                                         heading_limit_deg=cfg.heading_limit_deg),
                           keep_m=cfg.memory_keep_m, memory=cfg.memory)
    time_limit = cfg.time_limit_factor * spec.goal_x / robot.max_speed_mps + 10.0
    started = time.perf_counter()
    pipeline.reset()
    state = np.asarray(spec.start, np.float64)
    trajectory = [state.copy()]
    v = w = 0.0
    t = distance = 0.0
    statuses: Counter[str] = Counter()
    ms = {"render": 0.0, "perception": 0.0, "control": 0.0}
    renders = failures = steps = 0
    fusion = np.zeros(3, np.int64)
    fusion_frames = 0
    collision, outcome = None, "timeout"
    progress_x, progress_t, stuck = float(state[0]), 0.0, False
    with World(spec.scenario, spec.seed, cfg.split, camera=camera, scene=spec.scene) as world, \
            Collider(spec.scene, robot) as collider:
        if collider.contacts(state):
            raise ValueError(f"episode {spec.scenario}:{spec.seed}: the robot starts in "
                             "contact with the scene")
        while t < time_limit - 1e-9:
            t0 = time.perf_counter()
            n_sub = blur_renders(v, w, cfg, camera, nearest_depth)
            if n_sub > 1:
                a, b = arc(state, v, w, [-cfg.exposure_s / 2, cfg.exposure_s / 2])
                obs = world.render_blurred(camera_pose(camera, a), camera_pose(camera, b), n_sub)
            else:
                obs = world.render(camera_pose(camera, state))
            renders += n_sub
            frame = Frame(obs.rgb, obs.depth, obs.intrinsics, timestamp=t, pose=obs.pose,
                          camera_height_m=obs.camera_height_m,
                          camera_pitch_deg=obs.camera_pitch_deg, name=f"{steps:06d}",
                          extras={"label": obs.label, "scene": obs.scene,
                                  "instance": obs.instance})
            t1 = time.perf_counter()
            try:
                result = pipeline.step(frame)
                plan = result.plan
            except Exception as e:  # a perception failure: stand still for this step
                log.warning("episode %s:%d step %d: perception failed, stop: %s: %s",
                            spec.scenario, spec.seed, steps, type(e).__name__, e)
                result, plan = None, stop_plan()
                failures += 1
            t2 = time.perf_counter()
            added = getattr(getattr(pipeline, "segmenter", None), "added", None)
            if result is not None and added is not None:
                fusion += _fusion_counts(added, obs.label)
                fusion_frames += 1
            statuses[plan.status] += 1
            # what the segmenter saw, before the morphology; the goal lies along +x
            v, w = driver.command(plan, state, None if result is None else result.seg.road,
                                  frame.depth, ground, t, heading=float(state[2]))
            at_frame = state
            times = sweep_times(v, w, dt)
            states = arc(state, v, w, times)
            hit = collider.sweep(states)
            crossed = np.nonzero(states[:, 0] >= spec.goal_x)[0]
            end = len(states) - 1
            if hit is not None:
                end = hit[0]
            if len(crossed) and crossed[0] <= end:
                end, hit, outcome = int(crossed[0]), None, "goal"
            elif hit is not None:
                outcome = "collision"
                collision = _describe_hit(spec, hit[1], states[end], t + times[end],
                                          obs.instance)
            state = states[end]
            t += float(times[end])
            distance += abs(v) * float(times[end])
            steps += 1
            trajectory.append(state.copy())
            t3 = time.perf_counter()
            ms["render"] += (t1 - t0) * 1e3
            ms["perception"] += (t2 - t1) * 1e3
            ms["control"] += (t3 - t2) * 1e3
            if on_step is not None:
                on_step(frame, result, plan, at_frame, (v, w))
            if state[0] >= progress_x + PROGRESS_M:
                progress_x, progress_t = float(state[0]), t
            if outcome != "timeout":
                break
            if t - progress_t >= cfg.stuck_s:  # hopeless: end it as a time-out now
                stuck = True
                break
    per_step = {k: v / max(steps, 1) for k, v in ms.items()}
    per_step["total"] = sum(per_step.values())
    fusion_json = None
    if fusion_frames:
        fusion_json = {"frames": fusion_frames, "false_blobs": int(fusion[0]),
                       "obstacle_blobs": int(fusion[1]), "road_px": int(fusion[2])}
    return EpisodeResult(spec.scenario, spec.seed, perception, outcome, spec.goal_x,
                         len(spec.obstacles), spec.small_only, t, distance, steps,
                         dict(statuses), failures, collision, per_step,
                         renders / max(steps, 1), np.asarray(trajectory), stuck, fusion_json,
                         time.perf_counter() - started, driver.guarded)


def _describe_hit(spec: EpisodeSpec, parts: list[int], state, t: float,
                  instance: np.ndarray) -> dict:
    """What the robot hit: the small obstacle if one of the touched parts is one, and
    whether the last frame showed it (``in_view``; None for the scene's bodies): an
    obstacle out of view is one the robot passed into the camera's blind zone, closer
    than the bottom row's ground, and then turned into."""
    small = {o.part: o for o in spec.obstacles}
    index = next((i for i in parts if i in small), parts[0])
    part = spec.scene.parts[index]
    obstacle = small.get(index)
    return {"part": int(index), "kind": "obstacle" if obstacle else "scene",
            "scene_class": part.scene_class,
            "height_m": round(obstacle.height_m if obstacle else part_top(part), 4),
            "in_view": bool((instance == obstacle.group).any()) if obstacle else None,
            "x": round(float(state[0]), 4), "y": round(float(state[1]), 4),
            "t": round(float(t), 4)}


# --------------------------------------------------------------------------------------
# Metrics
# --------------------------------------------------------------------------------------
def summarize(results: list[EpisodeResult],
              oracle: dict[tuple[str, int], EpisodeResult] | None = None) -> dict:
    """The metrics of one perception mode over its episodes (one scenario or several).

    ``oracle`` maps ``(scenario, seed)`` to the oracle's episode; ``path_vs_oracle`` is
    the mean ratio of path lengths over the seeds both reached the goal (None without)."""
    if not results:
        raise InputError("no episodes to summarize")
    n = len(results)
    outcomes = Counter(r.outcome for r in results)
    distance = sum(r.distance_m for r in results)
    sim_time = sum(r.time_s for r in results)
    hits = [r.collision for r in results if r.collision is not None]
    steps = sum(r.steps for r in results)
    per_step = {k: sum(r.ms_per_step[k] * r.steps for r in results) / max(steps, 1)
                for k in ("render", "perception", "control", "total")}
    ratios = []
    for r in results:
        ref = (oracle or {}).get((r.scenario, r.seed))
        if ref is not None and r.outcome == ref.outcome == "goal" and ref.distance_m > 0:
            ratios.append(r.distance_m / ref.distance_m)
    small = [r for r in results if r.small_only]
    fused = [r.fusion for r in results if r.fusion]
    fusion = None
    if fused:
        frames = sum(f["frames"] for f in fused)
        fusion = {"frames": frames,
                  "false_blobs_per_frame": sum(f["false_blobs"] for f in fused) / frames,
                  "obstacle_blobs_per_frame": sum(f["obstacle_blobs"] for f in fused) / frames,
                  "road_px_per_frame": sum(f["road_px"] for f in fused) / frames}
    return {
        "episodes": n,
        "success_rate": outcomes["goal"] / n,
        "collisions": len(hits),
        "collisions_per_episode": len(hits) / n,
        "collisions_per_100m": 100.0 * len(hits) / distance if distance > 0 else None,
        "collisions_out_of_view": sum(h["in_view"] is False for h in hits),
        "collisions_by_kind": dict(Counter(
            "scene" if h["kind"] == "scene" else
            ("obstacle>=10cm" if h["height_m"] >= SMALL_M else "obstacle<10cm")
            for h in hits)),
        "timeouts": outcomes["timeout"],
        "timeout_rate": outcomes["timeout"] / n,
        "mean_speed_mps": distance / sim_time if sim_time > 0 else 0.0,
        "distance_m": distance,
        "path_vs_oracle": float(np.mean(ratios)) if ratios else None,
        "path_vs_oracle_episodes": len(ratios),
        "small_only_episodes": len(small),
        "small_only_success_rate": (sum(r.outcome == "goal" for r in small) / len(small)
                                    if small else None),
        "statuses": dict(sum((Counter(r.statuses) for r in results), Counter())),
        "perception_failures": sum(r.perception_failures for r in results),
        "guarded_steps": sum(r.guarded for r in results),
        "ms_per_step": per_step,
        "renders_per_step": sum(r.blur_renders * r.steps for r in results) / max(steps, 1),
        "steps": steps,
        "wall_s_per_episode": sum(r.wall_s for r in results) / n,
        "fusion": fusion,
    }


def format_table(rows: list[tuple[str, str, dict]]) -> str:
    """A markdown table of ``(scenario, perception, summary)`` rows."""
    def pct(x):
        return "-" if x is None else f"{100 * x:.0f}"

    def num(x, digits=2):
        return "-" if x is None else f"{x:.{digits}f}"

    head = ("| scenario | perception | episodes | success % | collisions / episode | "
            "collisions / 100 m | hits >= 10 cm | time-outs | mean speed m/s | "
            "path vs oracle | small-only success % [n] | perception ms / step | "
            "total ms / step | wall s / episode |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for scenario, perception, s in rows:
        lines.append(
            f"| {scenario} | {perception} | {s['episodes']} | {pct(s['success_rate'])} | "
            f"{num(s['collisions_per_episode'])} | {num(s['collisions_per_100m'])} | "
            f"{s['collisions_by_kind'].get('obstacle>=10cm', 0)} | {s['timeouts']} | "
            f"{num(s['mean_speed_mps'])} | {num(s['path_vs_oracle'], 3)} | "
            f"{pct(s['small_only_success_rate'])} [{s['small_only_episodes']}] | "
            f"{s['ms_per_step']['perception']:.0f} | {s['ms_per_step']['total']:.0f} | "
            f"{s['wall_s_per_episode']:.1f} |")
    return "\n".join(lines)
