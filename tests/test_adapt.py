"""``smallobstacle adapt``: label, hold back the last fifth, fine-tune, judge before /
after, write a model ``--model`` takes; resumable; bad ``--out`` / ``--work`` refused."""

import json
import os
import time

import numpy as np
import pytest
from test_label_command import _dataset
from tinyconfig import tiny_config

from smallobstacle.cli import main
from smallobstacle.commands.adapt import worse_scores
from smallobstacle.labelling.holdout import split_holdout
from smallobstacle.models.config import model_config
from smallobstacle.segmenters.network import build_two_stage, file_sha256, load_model, save_model
from smallobstacle.sources.smallobs import SmallObsDataset, SmallObsWriter


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "tiny.safetensors"
    cfg = tiny_config()
    save_model(build_two_stage(model_config(cfg)), cfg, path)
    return path


def _summary(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _adapt(data, out, model, *extra):
    return main(["adapt", "--source", str(data), "--out", str(out), "--init", str(model),
                 "--minutes", "0.4", "--no-progress", "--json", "--threads", "2", *extra])


def test_adapt_end_to_end_on_a_tiny_config(tmp_path, capsys, tiny_model):
    data = _dataset(tmp_path / "data", frames=5)            # 2 sequences x 5 frames
    out = tmp_path / "robot.safetensors"
    t0 = time.perf_counter()
    assert _adapt(data, out, tiny_model) == 0
    wall = time.perf_counter() - t0
    summary = _summary(capsys)
    assert wall < 60.0
    # the labels, then the last fifth (2 of 10 frames: seq001's 3 and 4) held back
    assert summary["label"]["frames_written"] == 10
    assert summary["split"] == {"train_frames": 8, "holdout_frames": 2,
                                "cut": {"sequence": "seq001", "frame": 3}}
    assert summary["train"]["steps"] >= 1 and summary["train"]["stopped_by"] == "minutes"
    assert summary["train"]["keep"] == 1.0               # the starting model kept where 255
    # the budget after the labelling: cache, both scorings and the training
    assert summary["spent_after_label_s"] <= 0.4 * 60 + 10
    for when in ("before", "after"):
        judged = summary["holdout"][when]
        assert judged["frames"] == 2 and 0.0 <= judged["miou2"] <= 1.0
    assert "geometry labels" in summary["holdout"]["judged"]
    assert summary["holdout"]["worse"] == worse_scores(summary["holdout"]["before"],
                                                       summary["holdout"]["after"])
    # a model file as the shipped one is written: config inside, SHA-256 beside it
    assert summary["sha256"] == file_sha256(out)
    assert (tmp_path / "robot.safetensors.sha256").read_text().split()[0] == summary["sha256"]
    config, _, sha = load_model(out)
    assert sha == summary["sha256"] and "adapted to" in config["name"]
    assert model_config(config) == model_config(tiny_config())
    record = json.loads((tmp_path / "robot.adapt" / "adapt.json").read_text())
    assert set(record["done"]) >= {"label", "split", "before", "train", "after", "model"}
    # --model takes it, and so does the Python API
    from smallobstacle import Pipeline

    assert Pipeline.default(model=out).segmenter.model_sha256 == sha
    assert main(["eval", "--data", str(tmp_path / "robot.adapt" / "holdout"), "--model",
                 str(out), "--json"]) == 0
    assert _summary(capsys)["model"] == sha
    # again: refused without --resume; with it, every step is found done
    assert _adapt(data, out, tiny_model) == 2
    assert "exists" in capsys.readouterr().err
    assert _adapt(data, out, tiny_model, "--resume") == 0
    assert _summary(capsys)["sha256"] == sha


def test_adapt_resumes_an_interrupted_training(tmp_path, capsys, tiny_model, monkeypatch):
    import smallobstacle.commands.train as train_command

    data = _dataset(tmp_path / "data", frames=5)
    out = tmp_path / "m.safetensors"

    def interrupted(args):
        raise KeyboardInterrupt
    original = train_command.train_model
    monkeypatch.setattr(train_command, "train_model", interrupted)
    assert _adapt(data, out, tiny_model) == 130
    monkeypatch.setattr(train_command, "train_model", original)
    record = json.loads((tmp_path / "m.adapt" / "adapt.json").read_text())
    assert set(record["done"]) == {"label", "split", "before", "train_minutes"}
    labelled = (tmp_path / "m.adapt" / "labels" / "seq000" / "label" / "000000.png")
    kept = labelled.stat().st_mtime_ns
    capsys.readouterr()
    assert _adapt(data, out, tiny_model, "--minutes", "0.5", "--resume") == 2   # other settings
    assert "minutes differs" in capsys.readouterr().err
    assert _adapt(data, out, tiny_model, "--resume") == 0
    summary = _summary(capsys)
    assert summary["train_minutes"] == record["done"]["train_minutes"]
    assert labelled.stat().st_mtime_ns == kept                # not labelled again
    assert out.is_file()


def test_adapt_refuses_a_foreign_work_folder_and_bad_values(tmp_path, capsys, tiny_model):
    data = _dataset(tmp_path / "data", frames=5)
    work = tmp_path / "mine"
    work.mkdir()
    (work / "notes.txt").write_text("keep me")
    assert _adapt(data, tmp_path / "a.safetensors", tiny_model, "--work", str(work)) == 2
    assert "not an earlier `smallobstacle adapt` run" in capsys.readouterr().err
    assert (work / "notes.txt").read_text() == "keep me"
    assert not (tmp_path / "a.safetensors").exists()
    assert _adapt(data, tmp_path / "b.safetensors", tiny_model, "--mix", f"{data}:1.5") == 2
    assert "SHARE must be in [0, 1)" in capsys.readouterr().err
    assert main(["adapt", "--source", str(data), "--out", str(tiny_model), "--init",
                 str(tiny_model)]) == 2
    assert "exists" in capsys.readouterr().err
    assert _adapt(data, tmp_path / "c.safetensors", tiny_model, "--minutes", "0") == 2
    assert "--minutes must be positive" in capsys.readouterr().err


def test_the_last_fifth_is_held_back_in_order(tmp_path):
    root = tmp_path / "labels"
    meta = {"width": 4, "height": 3, "intrinsics": {"fx": 4, "fy": 4, "cx": 2, "cy": 1.5},
            "sequences": ["a", "b"]}
    writer = SmallObsWriter(root, meta)
    writer.write_meta()
    for name, n in (("a", 3), ("b", 4)):
        for k in range(n):
            writer.write_frame(name, k, np.full((3, 4, 3), 10 * k, np.uint8),
                               np.full((3, 4), 1.0 + k, np.float32),
                               np.full((3, 4), k % 3, np.uint8))
        poses = np.tile(np.eye(4), (n, 1, 1))
        poses[:, 0, 3] = np.arange(n)
        writer.write_poses(name, np.arange(n) / 10.0, poses)
        writer.write_sequence_meta(name, {"source_frames": [f"{name}{k}" for k in range(n)]})
    # 7 frames: the last ceil(1.4) = 2 (b's 2 and 3) held back
    split = split_holdout(root, tmp_path / "train", tmp_path / "holdout")
    assert split == {"train_frames": 5, "holdout_frames": 2,
                     "cut": {"sequence": "b", "frame": 2}}
    train, held = SmallObsDataset(tmp_path / "train"), SmallObsDataset(tmp_path / "holdout")
    assert [(s.name, len(s)) for s in train.sequences] == [("a", 3), ("b", 2)]
    assert [(s.name, len(s)) for s in held.sequences] == [("b", 2)]
    first = held.sequences[0][0]
    assert float(first.frame.depth[0, 0]) == pytest.approx(3.0)    # b's frame 2, renumbered 0
    assert held.sequences[0].poses[:, 0, 3].tolist() == [2.0, 3.0]
    assert json.loads((tmp_path / "holdout" / "b" / "meta.json").read_text())[
        "source_frames"] == ["b2", "b3"]
    assert os.stat(tmp_path / "holdout" / "b" / "rgb" / "000000.png").st_ino == os.stat(
        root / "b" / "rgb" / "000002.png").st_ino                     # a link, not a copy
    # five frames at least
    small = tmp_path / "small"
    SmallObsWriter(small, {**meta, "sequences": ["a"]}).write_meta()
    writer = SmallObsWriter(small, {**meta, "sequences": ["a"]})
    for k in range(4):
        writer.write_frame("a", k, np.zeros((3, 4, 3), np.uint8), np.ones((3, 4), np.float32),
                           np.zeros((3, 4), np.uint8))
    from smallobstacle.frame import InputError

    with pytest.raises(InputError, match="at least 5"):
        split_holdout(small, tmp_path / "t2", tmp_path / "h2")


def test_worse_scores_name_what_the_fine_tuning_lost():
    # the outdoor run of 2026-12-25 (docs/adapt.md): obstacle IoU 0.922 -> 0.812, mIoU2
    # 0.973 -> 0.925, road IoU 0.998 -> 0.993 (within 1 point), NOFP 0.04 -> 0.01
    before = {"miou2": 0.9726, "road_iou": 0.998, "obstacle_iou": 0.9222, "odr": 1.0,
              "nofp": 0.0444, "odr_refined": 1.0, "nofp_refined": 0.0333}
    after = {"miou2": 0.9251, "road_iou": 0.9931, "obstacle_iou": 0.8119, "odr": 1.0,
             "nofp": 0.0056, "odr_refined": 1.0, "nofp_refined": 0.0056}
    assert worse_scores(before, after) == ["miou2", "obstacle_iou"]
    assert worse_scores(after, before) == []
    # false obstacles up by more than 0.1 a frame; a score missing on one side is left out
    assert worse_scores({"nofp": 0.5, "odr": None}, {"nofp": 0.65, "odr": 0.2}) == ["nofp"]
    assert worse_scores({"nofp": 0.5}, {"nofp": 0.58}) == []
