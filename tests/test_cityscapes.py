"""Cityscapes reader on fixtures laid out like the release (leftImg8bit, disparity, camera,
gtFine, leftImg8bit_sequence, disparity_sequence)."""

import json
import logging
import math
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from cityscapesscripts.helpers.labels import labels as CS_LABELS

from smallobstacle import labels
from smallobstacle.frame import InputError
from smallobstacle.sources import open_source
from smallobstacle.sources.base import FrameSource
from smallobstacle.sources.cityscapes import (
    Cityscapes,
    cityscapes_label_ids,
    cityscapes_to_scene_lut,
    disparity_to_depth,
)

H, W = 48, 64
CAMERA = {"extrinsic": {"baseline": 0.209313, "pitch": 0.038, "roll": 0.0, "x": 1.7,
                        "y": 0.1, "yaw": -0.0195, "z": 1.22},
          "intrinsic": {"fx": 2262.52, "fy": 2265.3017905988554, "u0": 1096.98, "v0": 513.137}}
CLS = {c: i for i, c in enumerate(labels.OUTDOOR_SCENE_CLASSES)}


def label_ids() -> np.ndarray:
    """Building on top, road below with a car on it and the ego vehicle's hood at the
    bottom, a sidewalk strip along the right edge, an unlabelled patch on the road."""
    ids = np.full((H, W), 11, np.uint8)        # building
    ids[20:] = 7                               # road
    ids[20:, 56:] = 8                          # sidewalk
    ids[28:34, 20:30] = 26                     # car
    ids[44:, 24:40] = 1                        # ego vehicle
    ids[24:27, 40:44] = 0                      # unlabeled
    ids[36:40, 44:48] = 5                      # dynamic (a stroller): void but an object
    ids[2:6, 2:6] = 23                         # sky
    return ids


def disparity(seed: int) -> np.ndarray:
    p = np.random.default_rng(seed).integers(2, 30000, (H, W)).astype(np.uint16)
    p[0, :4] = [0, 1, 257, 25601]              # none, d = 0, d = 1 px, d = 100 px
    return p


def write_frame(root: Path, split: str, city: str, seq: int, frame: int, *, seed: int = 0,
                labelled: bool = True, prev: bool = False, prev_disparity: bool = False,
                camera: dict | None = None) -> str:
    stem = f"{city}_{seq:06d}_{frame:06d}"
    prev_stem = f"{city}_{seq:06d}_{frame - 1:06d}"
    rng = np.random.default_rng(seed)
    files = {("leftImg8bit", f"{stem}_leftImg8bit.png"): rng.integers(0, 256, (H, W, 3),
                                                                       np.uint8),
             ("disparity", f"{stem}_disparity.png"): disparity(seed)}
    if labelled:
        files["gtFine", f"{stem}_gtFine_labelIds.png"] = label_ids()
    if prev:
        files["leftImg8bit_sequence", f"{prev_stem}_leftImg8bit.png"] = rng.integers(
            0, 256, (H, W, 3), np.uint8)
    if prev_disparity:
        files["disparity_sequence", f"{prev_stem}_disparity.png"] = disparity(seed + 100)
    for (folder, name), image in files.items():
        out = root / folder / split / city
        out.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(out / name), image[..., ::-1] if image.ndim == 3 else image)
    cam = root / "camera" / split / city
    cam.mkdir(parents=True, exist_ok=True)
    (cam / f"{stem}_camera.json").write_text(json.dumps(camera or CAMERA, indent=4))
    return stem


@pytest.fixture
def release(tmp_path):
    write_frame(tmp_path, "val", "frankfurt", 0, 294, seed=1, prev=True, prev_disparity=True)
    write_frame(tmp_path, "val", "frankfurt", 0, 1236, seed=2, prev=True)
    write_frame(tmp_path, "val", "lindau", 12, 19, seed=3)
    write_frame(tmp_path, "train", "aachen", 1, 19, seed=4)
    return tmp_path


def test_category_table_is_cityscapesscripts_catids_in_our_order():
    lut = cityscapes_to_scene_lut()
    for label in CS_LABELS:
        if label.id < 0:
            continue
        if label.categoryId == 0:
            assert lut[label.id] == labels.IGNORE, label.name
        else:
            assert labels.OUTDOOR_SCENE_CLASSES[label.categoryId - 1] == label.category
            assert lut[label.id] == label.categoryId - 1, label.name
    assert (lut[34:] == labels.IGNORE).all()
    assert cityscapes_label_ids(("flat",)) == [7, 8, 9, 10]
    with pytest.raises(InputError, match="neither"):
        cityscapes_label_ids(("pavement",))


def test_disparity_to_depth_is_baseline_fx_over_disparity():
    p = disparity(0)
    z = disparity_to_depth(p, 0.209313, 2262.52)
    assert z.dtype == np.float32 and z[0, 0] == 0 and z[0, 1] == 0
    assert z[0, 2] == np.float32(0.209313 * 2262.52)             # d = 1 px
    assert z[0, 3] == np.float32(0.209313 * 2262.52 / 100.0)     # d = 100 px
    valid = p > 1
    expect = (0.209313 * 2262.52 / ((p[valid].astype(np.float64) - 1) / 256)).astype(np.float32)
    assert np.array_equal(z[valid], expect)


def test_annotated_frames_read_back_with_depth_camera_and_labels(release):
    source = Cityscapes(release, "val")
    assert isinstance(source, FrameSource)
    assert source.ground_truth == frozenset({"label", "scene"})
    frames = list(source)
    assert [f.name for f in frames] == ["val/frankfurt/frankfurt_000000_000294",
                                        "val/frankfurt/frankfurt_000000_001236",
                                        "val/lindau/lindau_000012_000019"]
    f = frames[0]
    rgb = np.random.default_rng(1).integers(0, 256, (H, W, 3), np.uint8)
    assert np.array_equal(f.rgb, rgb)
    assert np.array_equal(f.depth, disparity_to_depth(disparity(1), 0.209313, 2262.52))
    assert f.depth[0, 0] == 0 and f.depth[0, 3] == np.float32(0.209313 * 2262.52 / 100)
    assert (f.intrinsics.fx, f.intrinsics.fy, f.intrinsics.cx, f.intrinsics.cy) == (
        2262.52, 2265.3017905988554, 1096.98, 513.137)
    assert f.camera_height_m == 1.22
    assert f.camera_pitch_deg == pytest.approx(math.degrees(0.038))
    assert f.timestamp == pytest.approx(294 / 17)
    assert f.extras["sequence"] == "val/frankfurt_000000"
    scene = f.extras["scene"]
    assert scene[30, 10] == CLS["flat"]            # road (7)
    assert scene[30, 60] == CLS["flat"]            # sidewalk (8)
    assert scene[30, 25] == CLS["vehicle"]         # car (26)
    assert scene[10, 30] == CLS["construction"]    # building
    assert scene[3, 3] == CLS["sky"]
    assert scene[25, 41] == labels.IGNORE          # unlabeled (0)
    assert scene[46, 30] == labels.IGNORE          # ego vehicle
    assert np.array_equal(f.extras["source_label_ids"], label_ids())


def test_stage2_label_from_flat_by_the_eq3_rule(release):
    f = next(iter(Cityscapes(release, "val")))
    lab = f.extras["label"]
    assert (lab[28:34, 20:30] == labels.OBSTACLE).all()     # the car on the road
    assert (lab[36:40, 44:48] == labels.OBSTACLE).all()     # a void "dynamic" object
    assert (lab[24:27, 40:44] == labels.IGNORE).all()       # unlabelled, enclosed
    assert (lab[44:, 24:40] == labels.IGNORE).all()         # the hood, at the bottom
    assert (lab[20:, 56:] == labels.ROAD).all()             # sidewalk is flat
    assert (lab[:20] == labels.OTHERS).all()
    assert (lab == labels.OBSTACLE).sum() == 60 + 16


def test_road_labels_choose_what_stage2_walks_on(release):
    f = next(iter(Cityscapes(release, "val", road_labels=("road",))))
    lab = f.extras["label"]
    assert (lab[20:, 56:] == labels.OTHERS).all()           # the pavement, outside the road
    assert lab[30, 10] == labels.ROAD
    assert f.extras["scene"][30, 60] == CLS["flat"]         # stage 1 unchanged
    walker = next(iter(Cityscapes(release, "val", road_labels=("sidewalk",))))
    assert (walker.extras["label"][20:44, 56:] == labels.ROAD).all()
    assert walker.extras["label"][30, 10] == labels.OTHERS


def test_previous_frame_from_the_sequence_folders(release):
    f294, f1236, lindau = Cityscapes(release, "val")
    prev = np.random.default_rng(1)
    prev.integers(0, 256, (H, W, 3), np.uint8)
    assert np.array_equal(f294.extras["prev_rgb"], prev.integers(0, 256, (H, W, 3), np.uint8))
    assert np.array_equal(f294.extras["prev_depth"],
                          disparity_to_depth(disparity(101), 0.209313, 2262.52))
    assert f1236.extras["prev_rgb"] is not None and f1236.extras["prev_depth"] is None
    assert lindau.extras["prev_rgb"] is None and lindau.extras["prev_depth"] is None


def test_splits_default_to_train_and_val_and_test_has_no_ground_truth(release):
    assert [f.name.split("/")[0] for f in Cityscapes(release)] == ["train", "val", "val", "val"]
    write_frame(release, "test", "berlin", 0, 19, seed=5)
    test = Cityscapes(release, "test")
    assert test.ground_truth == frozenset()
    (f,) = test
    assert "label" not in f.extras and f.depth.shape == (H, W)
    assert len(list(Cityscapes(release))) == 4


def test_missing_folders_and_bad_frames(release, caplog):
    with pytest.raises(InputError, match="no such folder"):
        Cityscapes(release / "nope")
    write_frame(release / "t", "test", "bonn", 0, 19)
    shutil.rmtree(release / "t" / "disparity")
    with pytest.raises(InputError, match=r"disparity/test: no such folder"):
        Cityscapes(release / "t", "test")
    with pytest.raises(InputError, match="unknown split"):
        Cityscapes(release, "train_extra")
    city = release / "leftImg8bit" / "val" / "frankfurt"
    (city / "frankfurt_000000_000294_leftImg8bit.png").write_bytes(b"\x89PNG broken")
    (release / "disparity" / "val" / "lindau" / "lindau_000012_000019_disparity.png").unlink()
    source = Cityscapes(release, "val")
    with caplog.at_level(logging.WARNING):
        names = [f.name for f in source]
    assert names == ["val/frankfurt/frankfurt_000000_001236"]
    assert source.skipped == {"unreadable image": 1, "missing disparity": 1}
    assert "lindau_000012_000019" in caplog.text


def test_bad_camera_json_is_skipped_and_counted(tmp_path):
    write_frame(tmp_path, "val", "munster", 0, 19, camera={"intrinsic": {"fx": 1}})
    write_frame(tmp_path, "val", "munster", 1, 19)
    source = Cityscapes(tmp_path, "val")
    assert [f.name for f in source] == ["val/munster/munster_000001_000019"]
    assert source.skipped == {"bad camera": 1}


def test_open_source_spec_and_trainer_attributes(release):
    source = open_source(f"cityscapes:{release}:val", limit=2)
    assert isinstance(source, Cityscapes) and source.splits == ("val",)
    assert source.scene_classes == labels.OUTDOOR_SCENE_CLASSES
    assert source.road_scene_classes == ("flat",)
    assert len(list(source)) == 2
    assert open_source(f"cityscapes:{release}").splits == ("train", "val")


def test_docs_cityscapes_table_is_the_lut():
    doc = (Path(__file__).parents[1] / "docs" / "datasets.md").read_text()
    rows = re.findall(r"^\| (\d+) \| ([a-z ]+?) \| (\w+) \| (\w+|255) \|", doc, re.M)
    lut = cityscapes_to_scene_lut()
    assert [int(i) for i, *_ in rows] == list(range(34))
    for i, name, category, ours in rows:
        assert CS_LABELS[int(i)].name == name and CS_LABELS[int(i)].category == category
        assert (labels.IGNORE if ours == "255" else CLS[ours]) == lut[int(i)]


def test_train_reads_a_cityscapes_release_with_previous_frames_as_unlabelled_pairs(
        release, tmp_path, capsys):
    from tinyconfig import tiny_config_file

    from smallobstacle.cli import main
    from smallobstacle.training.data import TrainCache

    path = tiny_config_file(tmp_path)
    out = tmp_path / "run"
    assert main(["train", "--config", str(path), "--data", f"cityscapes:{release}:val",
                 "--out", str(out), "--epochs", "1", "--no-progress", "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    cache = TrainCache.open(out / "cache")
    # three annotated val frames, two of them with their previous frame: 5 cached frames
    assert report["frames"] == 5 and cache.anchors.tolist() == [1, 3, 4]
    assert cache.arrays["prev"].tolist() == [-1, 0, -1, 2, -1]
    assert report["steps"] == 1
    # outdoor categories land on the 13-class list of "both" (flat is id 6)
    scene = np.asarray(cache.arrays["scene"][1])
    assert set(np.unique(scene)) <= set(range(6, 13)) | {255} and (scene == 6).any()


def test_eval_reads_a_cityscapes_release_through_its_reader(release, capsys):
    from smallobstacle.cli import main

    assert main(["eval", "--data", f"cityscapes:{release}:val", "--segmenter",
                 "ground-truth", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["frames"] == 3
    assert result["miou1"] == 1.0 and result["miou2"] == 1.0
    assert result["hausdorff_m"] is None and result["temporal_consistency"] is None
