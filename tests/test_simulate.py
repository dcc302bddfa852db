"""Closed-loop episodes: the unicycle, collisions with the true geometry, the loop, the fused
perception and the ``simulate`` command (tiny worlds, 160x120, a few metres)."""

from __future__ import annotations

import dataclasses
import gc
import json
import math
import tempfile

import numpy as np
import pytest

from smallobstacle import labels
from smallobstacle.cli import main
from smallobstacle.config import load_config, planning_config, postprocess_config
from smallobstacle.frame import Frame, InputError
from smallobstacle.geometry.plane import GroundPlaneTracker
from smallobstacle.geometry.sensing import reliable_range_m
from smallobstacle.pipeline import Pipeline
from smallobstacle.planning.apf import Plan
from smallobstacle.planning.backhalf import BackHalf
from smallobstacle.segmenters.base import SegResult
from smallobstacle.segmenters.fused import FusedSegmenter
from smallobstacle.segmenters.ground_truth import GroundTruthSegmenter
from smallobstacle.segmenters.range import RangeSegmenter
from smallobstacle.sim.drive import Collider, Driver, Robot, arc, sweep_times
from smallobstacle.sim.episode import (
    EpisodeConfig,
    EpisodeSpec,
    Obstacle,
    camera_pose,
    make_episode,
    run_episode,
)
from smallobstacle.sim.scenes import Part, Scene
from smallobstacle.sim.sensor import DepthSensor
from smallobstacle.sim.world import World

TINY = EpisodeConfig(width=160, height=120, goal_m=(3.0, 3.0), obstacles=(1, 1))


def back_half() -> BackHalf:
    cfg = load_config("compact")
    return BackHalf(postprocess_config(cfg), planning_config(cfg))


def corridor(*obstacles: Part, half_width: float = 1.0, length: float = 12.0) -> Scene:
    """A plain indoor corridor along +x (floor, two side walls, an end wall) with the
    given obstacles appended (their indices start at 4)."""
    parts = [
        Part("box", (length + 3.0, 2 * half_width + 0.4, 0.05), (length / 2 - 1.5, 0.0, -0.025),
             "floor", rgba=(0.45, 0.4, 0.35, 1.0), walkable=True),
        Part("box", (length + 3.0, 0.1, 2.5), (length / 2 - 1.5, half_width + 0.05, 1.25),
             "wall", rgba=(0.8, 0.8, 0.75, 1.0)),
        Part("box", (length + 3.0, 0.1, 2.5), (length / 2 - 1.5, -half_width - 0.05, 1.25),
             "wall", rgba=(0.75, 0.8, 0.8, 1.0)),
        Part("box", (0.1, 2 * half_width, 2.5), (length, 0.0, 1.25), "wall",
             rgba=(0.7, 0.7, 0.8, 1.0)),
    ]
    return Scene("indoor", "test", parts + list(obstacles), {}, length_m=length,
                 walk_half_width_m=0.5)


def red_box(x: float, y: float = 0.0, side: float = 0.2, group: int = 1) -> Part:
    return Part("box", (side, side, side), (x, y, side / 2), "objects", rgba=(0.8, 0.1, 0.1, 1),
                obstacle=True, group=group)


class AllRoad:
    """A segmenter that sees road everywhere (it misses every obstacle)."""

    scene_classes = ()

    def reset(self) -> None:
        pass

    def step(self, frame: Frame) -> SegResult:
        shape = (frame.height, frame.width)
        return SegResult(np.full(shape, 255, np.uint8), np.ones(shape, np.uint8),
                         np.zeros(shape, np.uint8), np.ones(shape, np.uint8), {"total": 0.0})


class FailsOnce(GroundTruthSegmenter):
    """The oracle, but the third frame of the stream raises."""

    def reset(self) -> None:
        super().reset()
        self.calls = 0

    def step(self, frame: Frame) -> SegResult:
        self.calls += 1
        if self.calls == 3:
            raise RuntimeError("sensor glitch")
        return super().step(frame)


# --- the unicycle and the footprint ------------------------------------------------------
def test_unicycle_arcs_are_exact_and_the_speed_limit_keeps_the_arc():
    full_turn = arc((1.0, 2.0, 0.3), 0.5, 1.0, [2 * math.pi])[0]
    np.testing.assert_allclose(full_turn, [1.0, 2.0, 0.3 + 2 * math.pi], atol=1e-12)
    quarter, half = arc((0.0, 0.0, 0.0), 0.5, 0.5, [math.pi, 2 * math.pi])  # radius 1 m
    np.testing.assert_allclose(quarter, [1.0, 1.0, math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(half, [0.0, 2.0, math.pi], atol=1e-12)
    robot = Robot(max_speed_mps=0.5, max_yaw_rate=1.2)
    assert robot.limit(0.5, 2.4) == (0.25, 1.2)           # same radius, half the speed
    assert robot.limit(0.9, 0.0) == (0.5, 0.0)
    assert robot.limit(0.0, -3.0) == (0.0, -1.2)
    times = sweep_times(0.5, 0.0, 0.25)
    assert len(times) == 13 and times[-1] == 0.25          # 12.5 cm in samples <= 1 cm


def plan(status: str, reach_m: float, y_end: float = 0.0, rotate_deg: float = 0.0) -> Plan:
    """A plan whose metric path runs from 1.5 m ahead to ``reach_m``, ending ``y_end`` left."""
    x = np.linspace(1.5, reach_m, 10)
    path_m = np.column_stack([x, y_end * (x - 1.5) / (reach_m - 1.5)])
    return Plan(status, (0, 0), np.zeros((10, 2)), path_m, rotate_deg, 10)


def test_driver_pursues_reached_plans_and_recovers_by_15_degree_turns():
    robot = Robot(max_speed_mps=0.5, max_yaw_rate=1.2)
    driver = Driver(robot, dt=0.25, lookahead_m=2.0)      # partial plans followed >= 3 m
    v, w = driver.command(plan("reached", 6.0, y_end=0.9))  # look-ahead point (2.0, 0.1)
    assert v == 0.5 and w == pytest.approx(0.5 * 2 * 0.1 / (2.0**2 + 0.1**2))
    assert driver.command(plan("stop", 6.0)) == (0.0, 0.0)
    v, w = driver.command(plan("blocked", 4.0, rotate_deg=15.0))  # free steps reach 4 m
    assert v == 0.25
    assert driver.command(plan("blocked", 2.5, rotate_deg=15.0)) == \
        (0.0, pytest.approx(math.radians(15) / 0.25))      # 15 deg within the step
    # the recovery keeps its first direction although the planner now says right ...
    assert driver.command(plan("blocked", 2.5, rotate_deg=-15.0))[1] > 0
    # ... but not past 90 deg from the goal's direction
    assert driver.command(plan("blocked", 2.5, rotate_deg=-15.0),
                          heading=math.radians(80))[1] < 0
    literal = Driver(robot, dt=0.25, lookahead_m=2.0, partial="turn")
    assert literal.command(plan("oscillating", 6.0, rotate_deg=-15.0))[0] == 0.0
    with pytest.raises(InputError, match="partial-plan rule 'maybe'"):
        Driver(robot, 0.25, 2.0, partial="maybe")


def test_scripted_drive_into_an_obstacle_is_a_collision():
    scene = corridor(red_box(2.0), red_box(4.0, y=0.5, group=2))  # the second 0.4 m aside
    with Collider(scene, Robot()) as collider:
        assert collider.contacts((0.0, 0.0, 0.0)) == []
        states = arc((0.0, 0.0, 0.0), 0.5, 0.0, sweep_times(0.5, 0.0, 8.0))
        k, parts = collider.sweep(states)
        assert parts == [4]
        # the footprint's front (x + 0.25) meets the box's face (2.0 - 0.1) within 1 cm
        assert 1.64 <= states[k, 0] <= 1.66
        beside = arc((3.0, 0.0, 0.0), 0.5, 0.0, sweep_times(0.5, 0.0, 4.0))
        assert collider.sweep(beside) is None
        assert collider.contacts((4.0, 0.2, 0.0)) == [5]    # 5 cm closer, it touches
        assert collider.contacts((0.0, 0.8, 0.0)) == [1]    # the left wall
    # The loop: a perception that misses the box drives into it and the episode ends there.
    spec = EpisodeSpec("indoor", 0, scene, goal_x=5.0, obstacles=[Obstacle(4, 1, 2.0, 0.0, 0.2)])
    result = run_episode(spec, Pipeline(AllRoad(), back_half()), "all-road", TINY)
    assert result.outcome == "collision"
    assert result.collision["kind"] == "obstacle" and result.collision["part"] == 4
    assert result.collision["height_m"] == 0.2
    assert result.collision["in_view"] is False  # the last 1.2 m lie below the image
    assert 1.64 <= result.trajectory[-1, 0] <= 1.66
    assert result.distance_m == pytest.approx(result.trajectory[-1, 0], abs=1e-4)


def test_oracle_reaches_the_goal_in_an_empty_corridor():
    spec = EpisodeSpec("indoor", 0, corridor(), goal_x=3.0)
    result = run_episode(spec, Pipeline(GroundTruthSegmenter(), back_half()), "oracle", TINY)
    assert result.outcome == "goal" and result.collision is None
    assert result.statuses == {"reached": result.steps}
    assert 3.0 <= result.trajectory[-1, 0] <= 3.01
    assert np.abs(result.trajectory[:, 1]).max() < 0.05    # straight down the middle
    assert result.distance_m == pytest.approx(3.0, abs=0.01)
    assert result.mean_speed_mps == pytest.approx(0.5, abs=0.01)  # the speed limit


def test_a_perception_failure_stops_the_robot_for_that_step_and_the_episode_goes_on():
    spec = EpisodeSpec("indoor", 0, corridor(), goal_x=3.0)
    result = run_episode(spec, Pipeline(FailsOnce(), back_half()), "oracle", TINY)
    assert result.perception_failures == 1 and result.statuses["stop"] == 1
    np.testing.assert_array_equal(result.trajectory[3], result.trajectory[2])  # step 2 stood
    assert result.trajectory[2, 0] == pytest.approx(0.25)
    assert result.outcome == "goal"
    assert result.time_s == pytest.approx(3.0 / 0.5 + 0.25, abs=0.02)  # one step later


def test_the_same_seed_gives_the_same_episode():
    cfg = dataclasses.replace(TINY, stuck_s=3.0)  # short: the range baseline stalls here

    def drive(seed: int):
        spec = make_episode("indoor", seed, cfg)
        seg = RangeSegmenter(tracker=GroundPlaneTracker(rng=seed))  # RANSAC draws
        return spec, run_episode(spec, Pipeline(seg, back_half()), "range", cfg)

    (a, ra), (b, rb) = drive(5), drive(5)
    c = make_episode("indoor", 6, cfg)
    assert [(o.x, o.y, o.height_m) for o in a.obstacles] == \
           [(o.x, o.y, o.height_m) for o in b.obstacles]
    assert len(a.obstacles) == 1 and 2.0 <= a.obstacles[0].x <= 2.7
    assert a.goal_x == b.goal_x == 3.0
    np.testing.assert_array_equal(ra.trajectory, rb.trajectory)
    assert len(ra.trajectory) > 10 and np.ptp(ra.trajectory[:, 2]) > 0.2  # it moved, turned
    assert ra.statuses == rb.statuses and ra.outcome == rb.outcome
    assert [(o.x, o.y) for o in c.obstacles] != [(o.x, o.y) for o in a.obstacles]


def test_the_scene_generator_draws_obstacles_5_to_50_cm_tall():
    """Every small obstacle the test split's generator draws (boxes, cylinders, spheres,
    meshes 800-999) stands 5-50 cm tall: its top (part_top) over 200 draws."""
    from smallobstacle.sim.episode import part_top
    from smallobstacle.sim.scenes import small_obstacles

    tops, shapes = [], set()
    for seed in range(200):
        parts = small_obstacles(np.random.default_rng(seed), "test", (2.0, 12.0), (-1.0, 1.0),
                                "objects", (0.5, 0.5, 0.5), "floor", 1.0, 1.0, 1)
        tops += [part_top(p) for p in parts]
        shapes |= {p.shape for p in parts}
    assert shapes == {"box", "cylinder", "sphere", "mesh"} and len(tops) > 1500
    assert 0.05 - 1e-9 <= min(tops) and max(tops) <= 0.5 + 1e-9


def test_built_episodes_follow_the_issues_ranges():
    cfg = EpisodeConfig(width=160, height=120)
    spec = make_episode("outdoor", 3, cfg)
    assert 10.0 <= spec.goal_x <= 20.0
    assert 3 <= len(spec.obstacles) <= 10
    # 5-50 cm tall (the README's range; the paper's 5 cm to 50 cm objects): 25, 12 and 10 cm
    assert all(0.05 <= o.height_m <= 0.5 and 2.0 <= o.x <= spec.goal_x for o in spec.obstacles)
    assert sum(p.shape == "flat" for p in spec.scene.parts) > 0  # flat distractors stay
    with pytest.raises(InputError, match="unknown scenario 'moon'"):
        make_episode("moon", 0, cfg)


# --- the fused perception ----------------------------------------------------------------
def test_reliable_range_is_where_three_sigma_of_the_noise_stay_under_5_cm():
    assert reliable_range_m(DepthSensor.structured_light().sigma, 0.05) == pytest.approx(3.25)
    assert reliable_range_m(DepthSensor.stereo(262.5).sigma, 0.05) == pytest.approx(2.29)
    assert reliable_range_m(DepthSensor.stereo(525.0).sigma, 0.05) == pytest.approx(3.24)


def test_fused_adds_the_range_detectors_confident_obstacle_within_range_only():
    """A network that misses two 20 cm boxes: the fused rule gives back the one at 2.5 m
    (inside the 3 m reliable range) and not the one at 5 m, and takes no true road."""
    camera = TINY.camera("indoor")
    scene = corridor(red_box(2.5, y=-0.3), red_box(5.0, y=0.4, group=2))
    with World("indoor", 0, "test", camera=camera, scene=scene) as world:
        obs = world.render(camera_pose(camera, (0.0, 0.0, 0.0)))
    frame = obs.to_frame()
    fused = FusedSegmenter(AllRoad(), RangeSegmenter(), reliable_range_m=3.0)
    seg = fused.step(frame)
    near = obs.instance > 0
    near &= (obs.depth_true > 0) & (obs.depth_true < 3.0)
    far = (obs.label == labels.OBSTACLE) & (obs.depth_true > 4.0)
    assert near.sum() > 30 and far.sum() > 10
    added = fused.added
    assert (added & near).sum() >= 0.5 * near.sum()      # most of the near box
    assert (added & far).sum() == 0                      # beyond the reliable range
    assert (added & (obs.label == labels.ROAD)).sum() == 0
    assert (seg.road[added] == 0).all() and (seg.stage2[added] == labels.OBSTACLE).all()
    assert seg.road.sum() == frame.width * frame.height - added.sum()
    assert "fusion" in seg.timings_ms


# --- the command ------------------------------------------------------------------------
def test_a_tiny_episode_runs_end_to_end_through_the_command(tmp_path, capsys):
    video = tmp_path / "episode.mp4"
    code = main(["simulate", "--scenario", "indoor", "--episodes", "1", "--perception",
                 "oracle", "--size", "160x120", "--goal-m", "3", "--obstacles", "1",
                 "--json", "--video", str(video), "--out", str(tmp_path / "run")])
    assert code == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[0].startswith("| scenario | perception | episodes | success % |")
    assert out[2].startswith("| indoor | oracle | 1 | ")
    report = json.loads(out[-1])
    summary = report["summary"]["indoor"]["oracle"]
    assert summary["episodes"] == 1
    # Seed 0 (one 7.8 cm obstacle 2.1 m ahead, 0.62 m left of the route): the oracle drives
    # straight past it to the goal line in 25 steps of 0.25 s at the 0.5 m/s limit, the
    # same on every run.
    assert (summary["success_rate"], summary["timeout_rate"], summary["collisions"]) == \
        (1.0, 0.0, 0)
    assert summary["statuses"] == {"reached": 25} and summary["steps"] == 25
    assert report["videos"] == [str(video)] and video.stat().st_size > 1000
    records = (tmp_path / "run" / "episodes.jsonl").read_text().splitlines()
    episode = json.loads(records[0])
    assert len(episode["trajectory"]) == episode["steps"] + 1
    assert episode["goal_m"] == 3.0 and episode["obstacles"] == 1
    assert episode["outcome"] == "goal" and episode["collision"] is None
    assert episode["steps"] == 25 and not episode["stuck"]
    assert episode["time_s"] == pytest.approx(6.019, abs=0.005)      # crossing x = 3 m
    assert episode["distance_m"] == pytest.approx(3.0096, abs=0.002)
    end_x, end_y, _ = episode["trajectory"][-1]
    assert 3.0 <= end_x <= 3.02 and abs(end_y) < 0.07          # 3.009 m, 5.9 cm right
    assert (tmp_path / "run" / "summary.json").is_file()


@pytest.mark.parametrize("flag, value, message", [
    ("--perception", "oracle,magic", "unknown perception mode 'magic'"),
    ("--scenario", "moon", "unknown scenario 'moon'"),
    ("--size", "big", "--size 'big': expected WxH"),
])
def test_unknown_mode_or_scenario_is_a_usage_error(flag, value, message, capsys):
    code = main(["simulate", "--episodes", "1", flag, value])
    assert code == 2
    assert message in capsys.readouterr().err


TINY_RUN = ["simulate", "--scenario", "indoor", "--perception", "oracle", "--size",
            "160x120", "--goal-m", "3", "--obstacles", "1", "--json"]


def _trajectories(folder) -> dict:
    lines = (folder / "episodes.jsonl").read_text().splitlines()
    return {json.loads(t)["seed"]: json.loads(t)["trajectory"] for t in lines}


def test_a_resumed_run_in_two_workers_drives_the_same_episodes_as_one_run(tmp_path, capsys):
    assert main([*TINY_RUN, "--episodes", "3", "--out", str(tmp_path / "one")]) == 0
    assert main([*TINY_RUN, "--episodes", "1", "--out", str(tmp_path / "two")]) == 0
    capsys.readouterr()
    first = _trajectories(tmp_path / "two")
    assert main([*TINY_RUN, "--episodes", "3", "--out", str(tmp_path / "two"), "--resume",
                 "--workers", "2"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["summary"]["indoor"]["oracle"]["episodes"] == 3 and report["workers"] == 2
    resumed = _trajectories(tmp_path / "two")
    assert sorted(resumed) == [0, 1, 2] and resumed[0] == first[0]  # episode 0 was kept
    assert resumed == _trajectories(tmp_path / "one")  # and the workers drove the same


def test_workers_load_the_graphs_the_run_exported_and_leave_no_temporary_folder(
        tmp_path, monkeypatch, capsys):
    # With onnxruntime and no --onnx-dir the command exports the network to a temporary
    # folder; each worker used to export its own copy, left in the temporary directory
    # when the pool was terminated (34 MB a worker for the shipped model).
    temp = tmp_path / "tmp"
    temp.mkdir()
    monkeypatch.setenv("TMPDIR", str(temp))          # the spawned workers' tempfile
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    assert main(["simulate", "--scenario", "indoor", "--perception", "ours", "--backend",
                 "onnxruntime", "--goal-m", "2", "--obstacles", "1", "--episodes", "2",
                 "--workers", "2", "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["summary"]["indoor"]["ours"]["episodes"] == 2
    gc.collect()
    assert sorted(temp.glob("smallobstacle-onnx-*")) == []


def test_resume_refuses_a_run_with_other_settings(tmp_path, capsys):
    assert main([*TINY_RUN, "--episodes", "1", "--out", str(tmp_path / "run")]) == 0
    capsys.readouterr()
    assert main([*TINY_RUN, "--episodes", "1", "--out", str(tmp_path / "run"), "--resume",
                 "--seed", "5"]) == 2
    assert "was run with seed = 0" in capsys.readouterr().err
    assert main([*TINY_RUN, "--episodes", "1", "--resume"]) == 2
    assert "--resume continues the run in --out" in capsys.readouterr().err


def test_resume_refuses_a_run_with_other_set_overrides_and_accepts_the_same(tmp_path, capsys):
    out = tmp_path / "run"
    ground = ["--set", "postprocess.mode=ground"]
    assert main([*TINY_RUN, "--episodes", "1", "--out", str(out), *ground]) == 0
    recorded = json.loads((out / "run.json").read_text())
    assert recorded["overrides"] == {"postprocess.mode": "ground"}
    assert len(recorded["config_sha256"]) == 64
    capsys.readouterr()
    for other, shown in (([], "{}"), (["--set", "postprocess.mode=paper"],
                                      "{'postprocess.mode': 'paper'}")):
        assert main([*TINY_RUN, "--episodes", "1", "--out", str(out), "--resume", *other]) == 2
        err = capsys.readouterr().err.strip()
        assert err.endswith(f"{out} was run with overrides = {{'postprocess.mode': 'ground'}}, "
                            f"this run has {shown}"), err
        assert "\n" not in err
    assert main([*TINY_RUN, "--episodes", "2", "--out", str(out), "--resume", *ground]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["summary"]["indoor"]["oracle"]["episodes"] == 2
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 2  # one kept, one new
    del recorded["overrides"], recorded["config_sha256"]  # a run.json of before 2026-12-25
    (out / "run.json").write_text(json.dumps(recorded))
    assert main([*TINY_RUN, "--episodes", "1", "--out", str(out), "--resume", *ground]) == 2
    assert "was run with overrides = {}, this run has {'postprocess.mode': 'ground'}" in (
        capsys.readouterr().err)


def test_resume_refuses_another_precision_and_reads_an_older_run_as_float32(tmp_path, capsys):
    run = ["simulate", "--scenario", "indoor", "--perception", "ours", "--size", "160x120",
           "--goal-m", "2", "--obstacles", "1", "--episodes", "1", "--json", "--out",
           str(tmp_path / "run")]
    assert main(run) == 0
    recorded = json.loads((tmp_path / "run" / "run.json").read_text())
    assert recorded["precision"] == "fp32" and recorded["model"]
    capsys.readouterr()
    # a run on a GPU in fp16 (fp16 is refused on a CPU), resumed here in fp32
    (tmp_path / "run" / "run.json").write_text(json.dumps({**recorded, "precision": "fp16"}))
    assert main([*run, "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("was run with precision = 'fp16', this run has 'fp32'")
    del recorded["precision"]  # a run.json of before 2026-12-23
    (tmp_path / "run" / "run.json").write_text(json.dumps(recorded))
    assert main([*run, "--resume"]) == 0  # nothing left to run
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["summary"]["indoor"]["ours"]["episodes"] == 1


def test_the_report_judges_issue_21s_targets():
    from smallobstacle.commands.simulate import _targets

    def mode(success, small, hits=0):
        return {"success_rate": success, "small_only_success_rate": small,
                "collisions_by_kind": {"obstacle>=10cm": hits} if hits else {}}

    report = _targets({"indoor": {"oracle": mode(0.99, 1.0), "ours": mode(0.97, 0.96),
                                  "fused": mode(0.96, 0.98, hits=1)},
                       "outdoor": {"range": mode(0.5, None)}})
    indoor = report["indoor"]
    assert (indoor["oracle_success_ge_99"], indoor["ours_success_ge_97"],
            indoor["fused_success_ge_97"]) == (True, True, False)
    assert indoor["small_only_ours_minus_oracle_pp"] == pytest.approx(-4.0)
    assert indoor["small_only_ours_within_3pp"] is False
    assert indoor["hits_ge_10cm"] == {"oracle": 0, "ours": 0, "fused": 1}
    outdoor = report["outdoor"]
    assert outdoor["oracle_success_ge_99"] is None and outdoor["small_only_ours_within_3pp"] is None
