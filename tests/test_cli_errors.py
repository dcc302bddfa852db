"""Mistakes a user can make on every sub-command: one line on stderr, exit 2, no traceback,
and no outputs left behind by a command that failed."""

import json

import pytest
from tinydata import tiny_dataset

from smallobstacle.cli import main
from smallobstacle.commands._common import check_device
from smallobstacle.frame import InputError

TINY_MODEL = {"model": {"width": 64, "height": 64,
                        "stage1": {"encoder": "mobilenet_v3_small"},
                        "stage2": {"encoder": "mobilenet_v3_small"}}}


def one_error_line(capsys, argv: list[str], command: str) -> str:
    """Run ``argv``; assert exit 2, nothing on stdout and one error line; return it."""
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = [line for line in captured.err.splitlines() if "error:" in line]
    assert len(lines) == 1 and lines[0].startswith(f"smallobstacle {command}: error: "), (
        captured.err)
    return lines[0]


@pytest.mark.parametrize("argv, message", [
    (["demo", "--seed", "-1"], "--seed must be >= 0, got -1"),
    (["plan", "--sample", "corridor", "--seed", "-2"], "--seed must be >= 0, got -2"),
    (["run", "--source", "sim:indoor:-1", "--segmenter", "ground-truth"],
     "source 'sim:indoor:-1': the seed must be >= 0, got -1"),
    (["run", "--source", "sim:indoor", "--segmenter", "ground-truth", "--path-range-m", "0"],
     "--path-range-m must be positive, got 0.0"),
    (["bench", "planning", "--seed", "-1", "--runs", "1", "--reference-runs", "1"],
     "road mask seed must be >= 0, got -1"),
])
def test_negative_seeds_and_bad_values_are_one_line(capsys, tmp_path, argv, message):
    line = one_error_line(capsys, [*argv, "--out", str(tmp_path / "out")]
                          if argv[0] in ("demo", "run") else argv, argv[0])
    assert line.endswith(message), line
    assert not (tmp_path / "out").exists()


def test_bench_without_a_target_is_a_usage_line_listing_the_targets(capsys):
    line = one_error_line(capsys, ["bench"], "bench")
    assert "usage: smallobstacle bench {planning,model,morphology} [--json] [options]" in line
    assert "planning: the back half" in line and "model: the two-stage network" in line
    assert "morphology: which true obstacles" in line
    assert one_error_line(capsys, ["bench", "--json"], "bench") == line


@pytest.mark.parametrize("argv", [
    ["bench", "--json", "planning", "--runs", "1", "--reference-runs", "1"],
    ["bench", "planning", "--runs", "1", "--reference-runs", "1", "--json"],
])
def test_bench_json_before_or_after_the_target(capsys, argv):
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["config"] == "compact" and "speedup_vs_reference" in report


def test_bench_model_bad_devices_are_one_line(capsys, tmp_path, monkeypatch):
    import torch
    import yaml

    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(TINY_MODEL))
    argv = ["bench", "model", "--config", str(config), "--runs", "1", "--warmup", "0"]
    line = one_error_line(capsys, [*argv, "--device", "banana"], "bench")
    assert line.endswith("--device banana: not a torch device (cpu, cuda, cuda:N)")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    line = one_error_line(capsys, [*argv, "--device", "cuda"], "bench")
    assert line.endswith("--device cuda: no CUDA GPU is available here")


def test_check_device(monkeypatch):
    import torch

    assert check_device("cpu") == "cpu"
    for bad, message in [("banana", "not a torch device"), ("", "not a torch device"),
                         ("meta", "only cpu and cuda"), ("mps", "only cpu and cuda")]:
        with pytest.raises(InputError, match=message):
            check_device(bad)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert (check_device("cuda"), check_device("cuda:0")) == ("cuda", "cuda:0")
    with pytest.raises(InputError, match=r"^--device cuda:1: this machine has 1 CUDA GPU\(s\)$"):
        check_device("cuda:1")


def test_a_failed_run_leaves_no_config_or_empty_plans_behind(capsys, tmp_path):
    root = tiny_dataset(tmp_path / "data", frames=1)
    rgb = next((root / "seq000").glob("rgb/*"))
    rgb.write_text("not an image")  # the source opens, its first frame cannot be read
    out = tmp_path / "run"
    line = one_error_line(capsys, ["run", "--source", str(root), "--segmenter", "ground-truth",
                                   "--out", str(out)], "run")
    assert str(rgb) in line
    assert not out.exists()


def test_demo_never_overwrites_the_config_it_reads(tmp_path, capsys):
    import shutil

    from smallobstacle.config import CONFIG_DIR

    out = tmp_path / "out"
    out.mkdir()
    mine = out / "config.yaml"
    shutil.copy(CONFIG_DIR / "compact.yaml", mine)
    mine.write_text(mine.read_text() + "# my own notes\n")
    before = mine.read_text()
    assert main(["demo", "--segmenter", "ground-truth", "--frames", "1", "--config",
                 str(mine), "--out", str(out)]) == 2
    assert "the --config being read" in capsys.readouterr().err
    assert mine.read_text() == before


def _model_with_config_text(tmp_path, text: str):
    """A model file whose embedded config is ``text`` (tensors of a tiny network)."""
    from safetensors.torch import save_file

    from smallobstacle.models.config import model_config
    from smallobstacle.segmenters.network import MODEL_FORMAT, build_two_stage

    net = build_two_stage(model_config(TINY_MODEL))
    path = tmp_path / "bad-config.safetensors"
    save_file({k: v.contiguous() for k, v in net.state_dict().items()}, str(path),
              metadata={"format": MODEL_FORMAT, "config": text})
    return path


def _tiny_dataset(tmp_path):
    return tiny_dataset(tmp_path / "data")


@pytest.mark.parametrize("text, problem", [
    ("model: {width: [64\n", "its embedded config is not valid YAML (line 2)"),
    ("- just\n- a list\n", "its embedded config is not a mapping of sections (got list)"),
    ("plain text\n", "its embedded config is not a mapping of sections (got str)"),
])
def test_a_model_whose_embedded_config_is_broken_is_one_line(capsys, tmp_path, text, problem):
    model = _model_with_config_text(tmp_path, text)
    data = _tiny_dataset(tmp_path)
    for command, argv in (
            ("eval", ["eval", "--data", str(data), "--model", str(model)]),
            ("run", ["run", "--source", str(data), "--model", str(model),
                     "--out", str(tmp_path / "run")]),
            ("train", ["train", "--data", str(data), "--init", str(model), "--out",
                       str(tmp_path / "train"), "--epochs", "1", "--no-progress",
                       "--set", "train.batch_size=1"])):
        line = one_error_line(capsys, argv, command)
        assert line.endswith(f"{model}: {problem}"), line


def test_simulate_video_onto_an_unwritable_path_is_one_line_before_any_episode(capsys,
                                                                              tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    line = one_error_line(capsys, ["simulate", "--scenario", "indoor", "--episodes", "1",
                                   "--perception", "oracle", "--video",
                                   str(blocker / "ep.mp4")], "simulate")
    assert line.startswith(f"smallobstacle simulate: error: --video {blocker / 'ep.mp4'}: "
                           "cannot write there"), line


def test_a_ros2_bag_with_a_broken_metadata_yaml_is_one_line(capsys, tmp_path):
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: [5\n  x: {\n")
    line = one_error_line(capsys, ["run", "--source", str(bag), "--segmenter", "ground-truth",
                                   "--out", str(tmp_path / "out")], "run")
    assert line.startswith(f"smallobstacle run: error: bag {bag}: cannot read: "), line
    assert not (tmp_path / "out").exists()


def test_train_checks_val_and_the_one_batch_minimum_before_any_cache(capsys, tmp_path):
    data = _tiny_dataset(tmp_path)
    cache = tmp_path / "cache"
    line = one_error_line(capsys, ["train", "--data", str(data), "--val",
                                   str(tmp_path / "nowhere"), "--out", str(tmp_path / "t"),
                                   "--cache", str(cache), "--no-progress"], "train")
    assert "nowhere" in line and "no such file or folder" in line
    line = one_error_line(capsys, ["train", "--data", str(data), "--out", str(tmp_path / "t"),
                                   "--cache", str(cache), "--no-progress"], "train")
    assert line.endswith("2 frames in --data for 1 process(es): fewer than one batch of 8; "
                         "lower train.batch_size"), line
    assert not cache.exists()
