"""train --init-parts PART=MODEL: a model joined from stage-wise runs."""

from pathlib import Path

import pytest
import torch
import yaml
from tinyconfig import tiny_config

from smallobstacle.cli import main
from smallobstacle.segmenters.network import load_model


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> tuple[Path, Path, Path, Path]:
    root = tmp_path_factory.mktemp("parts")
    data = root / "data"
    assert main(["generate", "--scenario", "indoor", "--sequences", "1", "--frames", "3",
                 "--width", "96", "--height", "72", "--seed", "3", "--out", str(data),
                 "--no-progress"]) == 0
    config = root / "tiny.yaml"
    config.write_text(yaml.safe_dump(tiny_config()))
    base = ["train", "--config", str(config), "--data", str(data), "--epochs", "1",
            "--no-progress", "--cache", str(root / "cache")]
    torch.manual_seed(0)
    assert main([*base, "--stage", "1", "--out", str(root / "one")]) == 0
    assert main([*base, "--stage", "2", "--out", str(root / "two")]) == 0
    return data, config, root / "one" / "model.safetensors", root / "two" / "model.safetensors"


def test_stage1_and_flow_from_one_run_and_stage2_from_another(runs, tmp_path, capsys):
    data, config, one, two = runs
    capsys.readouterr()
    assert main(["train", "--config", str(config), "--data", str(data), "--epochs", "1",
                 "--no-progress", "--stage", "flow", "--out", str(tmp_path / "joined"),
                 "--init-parts", f"stage1={one},stage2={two}"]) == 0
    assert f"stage1 from {one}; stage2 from {two}; flow starts fresh" in (
        capsys.readouterr().err)
    _, joined, _ = load_model(tmp_path / "joined" / "model.safetensors")
    for part, source in (("stage1", one), ("stage2", two)):  # frozen in a flow run
        theirs = getattr(load_model(source)[1], part).state_dict()
        mine = getattr(joined, part).state_dict()
        assert all(torch.equal(mine[k], theirs[k]) for k in theirs), part


def test_init_parts_errors_are_one_line(runs, tmp_path, capsys):
    data, config, one, _ = runs
    base = ["train", "--config", str(config), "--data", str(data), "--epochs", "1",
            "--no-progress", "--out", str(tmp_path / "x")]
    assert main([*base, "--init-parts", "stage1"]) == 2
    assert "--init-parts stage1: takes stage1 from --init MODEL: name --init, or write " \
           "stage1=MODEL" in capsys.readouterr().err
    assert main([*base, "--init-parts", f"stage3={one}"]) == 2
    assert "expected one or more of stage1, flow, stage2 (or PART=MODEL)" in (
        capsys.readouterr().err)
    assert main([*base, "--init-parts", "stage1="]) == 2
    capsys.readouterr()
