"""The training cache never deletes what it did not write, and is keyed on the data."""

import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from tinyconfig import SIZE, tiny_config

from smallobstacle.cli import main
from smallobstacle.frame import InputError
from smallobstacle.training.data import build_cache, data_fingerprint


def _generate(root: Path, sequences: int, frames: int, seed: int = 3) -> Path:
    assert main(["generate", "--scenario", "indoor", "--sequences", str(sequences),
                 "--frames", str(frames), "--width", "96", "--height", "72", "--seed",
                 str(seed), "--out", str(root), "--no-progress"]) == 0
    return root


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return _generate(tmp_path_factory.mktemp("data") / "tiny", 2, 3)


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


def test_a_folder_of_notes_is_refused_and_left_as_it_was(data, tmp_path):
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "todo.txt").write_text("buy bricks\n")
    (notes / "sub").mkdir()
    (notes / "sub" / "plan.md").write_text("# plan\n")
    before = _tree(notes)
    with pytest.raises(InputError, match=r"not a training cache and not empty \(holds 'sub' "
                                         r"and 1 more\)"):
        build_cache([str(data)], notes, SIZE, "both", progress=False)
    assert _tree(notes) == before


def test_cache_pointed_at_the_dataset_leaves_the_dataset_intact(data, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(data, copy)
    before = _tree(copy)
    with pytest.raises(InputError, match="not a training cache"):
        build_cache([str(copy)], copy, SIZE, "both", progress=False)
    assert _tree(copy) == before


def test_the_train_command_refuses_a_foreign_cache_with_one_line_and_exit_2(data, tmp_path,
                                                                           capsys):
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(tiny_config()))
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "a.txt").write_text("x")
    code = main(["train", "--config", str(config), "--data", str(data), "--out",
                 str(tmp_path / "run"), "--cache", str(notes), "--epochs", "1",
                 "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "not a training cache" in err[0]
    assert (notes / "a.txt").read_text() == "x" and sorted(os.listdir(notes)) == ["a.txt"]


def test_the_validation_cache_lives_inside_the_named_folder(data, tmp_path):
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(tiny_config()))
    beside = tmp_path / "c-val"  # where the validation cache used to go: a user's folder
    beside.mkdir()
    (beside / "keep.txt").write_text("mine")
    assert main(["train", "--config", str(config), "--data", str(data), "--val", str(data),
                 "--out", str(tmp_path / "run"), "--cache", str(tmp_path / "c"),
                 "--epochs", "1", "--no-progress"]) == 0
    assert json.loads((tmp_path / "c" / "val" / "cache.json").read_text())["frames"] == 6
    assert sorted(os.listdir(beside)) == ["keep.txt"]
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == sorted(
        ["anchor.npy", "cache.json", "depth.npy", "flow.npy", "flow_valid.npy", "hha.npy",
         "label.npy", "plane.npy", "plane_source.npy", "prev.npy", "rgb.npy", "scene.npy",
         "val"])


def test_an_empty_folder_and_an_interrupted_build_of_ours_are_taken(data, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert len(build_cache([str(data)], empty, SIZE, "both", progress=False)) == 6
    # an interrupted build: arrays and .building left behind, no cache.json
    (empty / "cache.json").unlink()
    (empty / ".building").mkdir()
    (empty / ".building" / "rgb.npy").write_bytes(b"partial")
    assert len(build_cache([str(data)], empty, SIZE, "both", progress=False)) == 6
    assert not (empty / ".building").exists()


def test_a_dataset_replaced_under_the_same_path_rebuilds_the_cache(tmp_path, capsys):
    data = _generate(tmp_path / "d", 1, 3)
    cache = build_cache([str(data)], tmp_path / "c", SIZE, "both", progress=False)
    assert len(cache) == 3
    capsys.readouterr()
    # the same inputs: reused, silently
    assert len(build_cache([str(data)], tmp_path / "c", SIZE, "both", progress=False)) == 3
    assert capsys.readouterr().err == ""
    shutil.rmtree(data)
    _generate(data, 2, 8, seed=5)  # 16 frames where there were 3
    cache = build_cache([str(data)], tmp_path / "c", SIZE, "both", progress=False)
    assert len(cache) == 16
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"cache {tmp_path / 'c'}: rebuilt (the data changed on disk)"]


def test_the_fingerprint_follows_size_and_modification_time(data, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(data, copy)
    first = data_fingerprint(str(copy))
    assert data_fingerprint(str(copy)) == first and len(first) == 64
    label = next((copy).rglob("label/000001.png"))
    stat = label.stat()
    os.utime(label, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000))
    assert data_fingerprint(str(copy)) != first
    assert data_fingerprint("sim:indoor:3") == data_fingerprint("sim:indoor:3")
    assert data_fingerprint("sim:indoor:3") != data_fingerprint("sim:indoor:4")


def test_an_unreadable_frame_is_skipped_counted_and_its_successor_has_no_pair(tmp_path,
                                                                              capsys):
    data = _generate(tmp_path / "d", 1, 4)
    rgb = next(data.rglob("rgb/000001.png"))
    rgb.write_bytes(rgb.read_bytes()[:200])  # a truncated PNG
    assert cv2.imread(str(rgb)) is None
    cache = build_cache([str(data)], tmp_path / "c", SIZE, "both", progress=False)
    assert len(cache) == 3
    # frame 2 followed the skipped frame 1: its flow points at a frame not in the cache
    assert cache.arrays["prev"].tolist() == [-1, -1, 1]
    assert json.loads((tmp_path / "c" / "cache.json").read_text())["skipped"] == {
        str(data): 1}
    assert "skipped 1 unreadable frame(s)" in capsys.readouterr().err
    assert np.asarray(cache.arrays["anchor"]).all()
