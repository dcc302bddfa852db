"""train.stage2_crops: stage 2 trained on the ROI cut-outs it runs on (training/crops.py)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from tinyconfig import tiny_config
from tinydata import generated_dataset

from smallobstacle import labels
from smallobstacle.cli import main
from smallobstacle.models.crop import crop_box, cut
from smallobstacle.roi import road_roi
from smallobstacle.sources import open_source
from smallobstacle.training.crops import CROPS, build_crop_cache

CROP = (32, 64)  # (h, w) of the cut-outs


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return generated_dataset(tmp_path_factory.mktemp("data") / "tiny")


def _config(tmp_path: Path, crop=CROP) -> Path:
    cfg = tiny_config()
    cfg["model"]["depth_encoding"] = "hha"
    cfg["model"]["stage2"]["roi_crop"] = None if crop is None else list(crop)
    path = tmp_path / "crops.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_the_crop_cache_holds_each_frames_true_roi_cut_from_the_full_frame(data, tmp_path,
                                                                           capsys):
    cache = build_crop_cache([str(data)], tmp_path / "c", CROP, progress=False)
    frames = list(open_source(str(data)))
    assert len(cache) == len(frames) == 6 and cache.size == CROP
    for i, frame in enumerate(frames):
        box = crop_box(road_roi(frame.extras["label"] == labels.ROAD), CROP)
        s = cache.sample(i)
        np.testing.assert_array_equal(s["rgb"], cut(frame.rgb, box, CROP, cv2.INTER_LINEAR))
        np.testing.assert_array_equal(s["label"], cut(frame.extras["label"], box, CROP))
        np.testing.assert_array_equal(s["depth"], cut(np.nan_to_num(frame.depth), box, CROP)
                                      .astype(np.float16).astype(np.float32))
        assert s["hha"].shape == (*CROP, 3) and (s["hha"][s["depth"] == 0] == 0).all()
        assert (s["scene"] == labels.IGNORE).all()
    assert (cache.arrays["label"] == labels.ROAD).any()
    again = build_crop_cache([str(data)], tmp_path / "c", CROP, progress=False)
    assert again.info == cache.info and "rebuilt" not in capsys.readouterr().err
    build_crop_cache([str(data)], tmp_path / "c", (32, 48), progress=False)
    assert "crop cache" in capsys.readouterr().err  # another size: rebuilt, said why


def test_stage_2_trains_on_the_cut_outs_and_validates_stage_2_alone(data, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--config", str(_config(tmp_path)), "--data", str(data), "--val",
                 str(data), "--out", str(out), "--stage", "2", "--epochs", "1",
                 "--set", "train.stage2_crops=true", "--no-progress", "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["frames"] == 6 and report["steps"] == 3
    assert (out / "cache" / CROPS / "label.npy").is_file()
    assert (out / "cache" / "val" / CROPS / "label.npy").is_file()
    assert not (out / "cache" / "label.npy").exists()  # the frame cache is not needed
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert math.isnan(float(rows[-1]["val_miou1"]))
    assert 0 <= float(rows[-1]["val_obstacle_iou"]) <= 1
    assert 0 <= float(rows[-1]["val_road_iou"]) <= 1


@pytest.mark.parametrize("stage, crop", [("joint", CROP), ("2", None)])
def test_stage2_crops_needs_stage_2_and_a_crop(data, tmp_path, capsys, stage, crop):
    assert main(["train", "--config", str(_config(tmp_path, crop)), "--data", str(data),
                 "--out", str(tmp_path / "bad"), "--stage", stage, "--epochs", "1",
                 "--set", "train.stage2_crops=true", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "train.stage2_crops: trains stage 2 alone" in err[0]
