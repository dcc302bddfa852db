"""The shift world (issue 34 item 5): a world that is neither the simulator's train nor its
test world: its own texture families and meshes, other light, a low camera and a D400."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from smallobstacle import labels
from smallobstacle.cli import main
from smallobstacle.geometry.sensing import reliable_range_m
from smallobstacle.sim import scenes, textures
from smallobstacle.sim.camera import CameraModel, back_project, world_camera
from smallobstacle.sim.episode import EpisodeConfig
from smallobstacle.sim.generate import SPLITS, _seed, generate
from smallobstacle.sim.sensor import DepthSensor
from smallobstacle.sim.world import World
from smallobstacle.sources.smallobs import SmallObsDataset

D415_FOCAL_640 = 0.5 * 640 / math.tan(math.radians(65.0) / 2)  # 502.3 px


def _drawn(monkeypatch, scenario: str, split: str, seeds=range(8)) -> tuple[set, set]:
    """The texture families and mesh files that ``split``'s scenes draw."""
    families: set[str] = set()
    original = textures.texture

    def record(family, rng, base=None):
        families.add(family)
        return original(family, rng, base)

    monkeypatch.setattr(textures, "texture", record)
    meshes = {p.mesh_file for seed in seeds
              for p in scenes.build_scene(scenario, np.random.default_rng(seed), split).parts
              if p.mesh_file}
    monkeypatch.setattr(textures, "texture", original)
    return families, meshes


@pytest.mark.parametrize("scenario", ["indoor", "outdoor"])
def test_the_shift_world_draws_families_and_meshes_train_and_test_never_draw(monkeypatch,
                                                                            scenario):
    drawn = {split: _drawn(monkeypatch, scenario, split) for split in ("train", "test", "shift")}
    fam = {split: d[0] for split, d in drawn.items()}
    mesh = {split: d[1] for split, d in drawn.items()}
    assert not fam["shift"] & (fam["train"] | fam["test"])
    assert fam["shift"] <= textures.SHIFT_FAMILIES
    for split in ("train", "test", "shift"):  # the floors: three disjoint sets
        floors = set(textures.families(scenario, split))
        assert floors and all(not floors & set(textures.families(scenario, other))
                              for other in ("train", "test", "shift") if other != split)
    assert set(textures.families(scenario, "shift")) <= fam["shift"]
    assert mesh["shift"] and not mesh["shift"] & (mesh["train"] | mesh["test"])
    assert all(m.endswith(scenes.SHIFT_MESHES) and "random_urdfs" not in m
               for m in mesh["shift"])
    assert all("random_urdfs" in m for m in mesh["train"] | mesh["test"])
    # No family of the shift world is a family train or test can draw for any surface.
    simulator = set(textures.INDOOR_FLOORS) | set(textures.OUTDOOR_WALKWAYS) | {
        f for table in textures.SURFACES.values() for fams in table.values() for f in fams}
    assert not textures.SHIFT_FAMILIES & simulator


def test_shift_scenes_have_their_own_light_and_textured_obstacles():
    scene = scenes.build_scene("indoor", np.random.default_rng(3), "shift")
    train = scenes.build_scene("indoor", np.random.default_rng(3), "train")
    assert (train.light_colour, train.ambient, train.diffuse, train.shadows) == (
        None, 0.65, 0.45, False)
    assert not scene.shadows and scene.light_colour is not None and scene.ambient < 0.5
    assert scenes.build_scene("outdoor", np.random.default_rng(3), "shift").shadows
    assert scene.diffuse >= 0.6 and scene.specular >= 0.15
    assert 0.3 < scene.light_direction[2] < 0.6  # low, raking: 20-35 deg up
    assert {"obstacle-dots", "obstacle-print"} <= set(scene.textures)


def test_the_shift_camera_is_half_a_metre_up_pitched_8_degrees():
    cam = world_camera("shift", 640, 480)
    assert (cam.height_m, cam.pitch_deg) == (0.5, 8.0)
    assert cam.intrinsics.fx == pytest.approx(D415_FOCAL_640) and cam.intrinsics.cx == 319.5
    assert world_camera("test", 320, 240) == CameraModel(width=320, height=240)  # 1.2 m, 15 deg
    ep = EpisodeConfig(split="shift", width=160, height=120).camera("indoor")
    assert (ep.height_m, ep.pitch_deg, ep.width) == (0.5, 8.0, 160)
    with World("indoor", 0, split="shift", camera=world_camera("shift", 64, 48)) as world:
        assert world.sensor.kind == "active_stereo" and not world.shadows
        obs = world.render(world.camera.pose_at(1.0))
    assert (obs.camera_height_m, obs.camera_pitch_deg) == (0.5, 8.0)
    assert obs.pose[2, 3] == 0.5
    assert math.degrees(-math.asin(obs.pose[2, 2])) == pytest.approx(8.0)  # optical axis
    # The floor the camera sees lies 0.5 m below it: back-projected floor pixels at z = 0.
    floor = (obs.label == labels.ROAD) & (obs.depth_true > 0)
    assert floor.sum() > 200
    assert np.abs(back_project(obs.depth_true, obs.pose, obs.intrinsics)[floor][:, 2]).max() \
        < 0.01


@pytest.mark.parametrize("z", [1.0, 2.0, 4.0])
def test_the_d400_sigma_is_intels_rms_rule(z):
    sensor = DepthSensor.d400(D415_FOCAL_640)
    rule = z ** 2 * 0.08 / (D415_FOCAL_640 * 0.055)  # RMS = z^2 s / (f b), D415
    assert float(sensor.sigma(z)) == pytest.approx(rule, rel=1e-12)
    assert float(DepthSensor.d400(D415_FOCAL_640, "D435").sigma(z)) == pytest.approx(
        z ** 2 * 0.08 / (D415_FOCAL_640 * 0.050), rel=1e-12)
    # The readings it makes scatter by that sigma (a flat wall at z, grey, 400 x 400).
    depth = sensor.apply(np.full((400, 400), z, np.float32), np.full((400, 400, 3), 128,
                                                                     np.uint8),
                         np.random.default_rng(0))
    read = depth[depth > 0]
    assert read.size > 0.9 * (400 - 28 / z) * 400
    assert read.std() == pytest.approx(rule, rel=0.06) and abs(read.mean() - z) < 0.1 * rule


def test_the_d400_drops_what_a_d400_drops():
    f = D415_FOCAL_640
    sensor = DepthSensor.d400(f)
    rng = np.random.default_rng(1)
    grey = np.full((100, 200, 3), 128, np.uint8)
    depth = sensor.apply(np.full((100, 200), 1.0, np.float32), grey, rng)
    band = math.ceil(f * 0.055 / 1.0)  # the left imager's invalid band: 28 columns at 1 m
    assert (depth[:, :band - 1] == 0).all() and (depth[:, band + 1:] > 0).mean() > 0.99
    assert (sensor.apply(np.full((50, 50), 0.12, np.float32), grey[:50, :50], rng) == 0).all()
    for colour in (0, 255):  # dark (no infrared back) and specular: about half lost
        lost = sensor.apply(np.full((100, 200), 1.0, np.float32),
                            np.full((100, 200, 3), colour, np.uint8), rng)[:, 40:] == 0
        assert 0.4 < lost.mean() < 0.6
    outdoor = DepthSensor.d400(f, outdoor=True)  # passive stereo: no match on bare surfaces
    lost = outdoor.apply(np.full((100, 200), 1.0, np.float32), grey, rng)[:, 40:] == 0
    assert 0.4 < lost.mean() < 0.6
    assert (sensor.apply(np.full((100, 200), 1.0, np.float32), grey, rng)[:, 40:] > 0).mean() \
        > 0.99


def test_each_world_has_its_sensor_and_the_fused_range_follows_it():
    assert DepthSensor.for_world("indoor", "train", 525.0) == DepthSensor.for_scenario(
        "indoor", 525.0)
    assert DepthSensor.for_world("outdoor", "test", 525.0) == DepthSensor.for_scenario(
        "outdoor", 525.0)
    d400 = DepthSensor.for_world("indoor", "shift", D415_FOCAL_640)
    assert d400 == DepthSensor.d400(D415_FOCAL_640)
    expected = math.sqrt(0.05 / 3 * D415_FOCAL_640 * 0.055 / 0.08)  # 3 sigma = 5 cm: 2.40 m
    assert reliable_range_m(d400.sigma, 0.05, d400.max_range_m) == pytest.approx(expected,
                                                                                abs=0.011)


def test_shift_splits_have_seeds_no_other_split_has():
    assert SPLITS["shift-adapt"].world_split == SPLITS["shift-eval"].world_split == "shift"
    assert not SPLITS["shift-adapt"].labelled and SPLITS["shift-eval"].labelled
    seeds = {name: sp.seed for name, sp in SPLITS.items()}
    for name in ("shift-adapt", "shift-eval"):
        others = {s for n, s in seeds.items() if n != name}
        assert seeds[name] not in others
        worlds = {_seed(seeds[name], s) for s in range(SPLITS[name].sequences)}
        for other, sp in SPLITS.items():
            if other != name:
                assert not worlds & {_seed(sp.seed, s) for s in range(sp.sequences)}


def _tiny(name: str, out, **kw):
    sp = SPLITS[name]
    return generate(out, sp.scenario, 1, 2, sp.seed, sp.world_split, 64, 48, workers=1,
                    split=name, labelled=sp.labelled, progress_bar=False, **kw)


def test_generate_shift_eval_writes_frames_with_true_labels(tmp_path):
    result = _tiny("shift-eval", tmp_path / "eval")
    assert result.frames_written == 2
    ds = SmallObsDataset(tmp_path / "eval")
    assert ds.unavailable_metrics() == {}
    meta = json.loads((tmp_path / "eval" / "meta.json").read_text())
    assert (meta["camera_height_m"], meta["camera_pitch_deg"], meta["world_split"]) == (
        0.5, 8.0, "shift")
    assert meta["intrinsics"]["fx"] == pytest.approx(0.1 * D415_FOCAL_640)
    assert meta["depth_sensor"]["kind"] == "active_stereo" and "labelled" not in meta
    assert meta["depth_sensor"]["reliable_range_m"] == pytest.approx(
        math.sqrt(0.05 / 3 * 0.1 * D415_FOCAL_640 * 0.055 / 0.08), abs=0.011)
    for sample in ds:
        assert (sample.label == labels.ROAD).sum() > 100 and sample.scene is not None
        assert sample.frame.camera_height_m == 0.5 and sample.frame.pose[2, 3] == \
            pytest.approx(0.5, abs=0.01)


def test_generate_shift_adapt_writes_no_true_labels(tmp_path):
    _tiny("shift-adapt", tmp_path / "adapt")
    seq = tmp_path / "adapt" / "seq000"
    meta = json.loads((tmp_path / "adapt" / "meta.json").read_text())
    assert meta["labelled"] is False and "255" in meta["label_note"]
    assert sorted(p.name for p in seq.iterdir()) == ["depth", "label", "poses.txt", "rgb"]
    ds = SmallObsDataset(tmp_path / "adapt")
    assert len(ds) == 2
    for sample in ds:
        assert (sample.label == labels.IGNORE).all() and sample.frame.pose is not None
        assert (sample.frame.depth > 0).mean() > 0.3


def test_generate_refuses_an_unknown_world_split(tmp_path, capsys):
    assert main(["generate", "--scenario", "indoor", "--world-split", "mars", "--out",
                 str(tmp_path / "x"), "--no-progress"]) == 2
    assert "expected one of train, test, shift" in capsys.readouterr().err


def test_simulate_runs_an_episode_in_the_shift_world(tmp_path, capsys):
    run = ["simulate", "--scenario", "indoor", "--episodes", "1", "--perception", "oracle",
           "--size", "160x120", "--goal-m", "3", "--obstacles", "1", "--json", "--out",
           str(tmp_path / "run")]
    assert main([*run, "--world-split", "shift"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["world_split"] == "shift"
    summary = report["summary"]["indoor"]["oracle"]
    assert summary["episodes"] == 1 and summary["steps"] > 0 and summary["perception_failures"] == 0
    # its episodes are not the test world's: a resume in the test world is refused
    assert main([*run, "--resume"]) == 2
    assert capsys.readouterr().err.strip().endswith(
        "was run with world_split = 'shift', this run has 'test'")
