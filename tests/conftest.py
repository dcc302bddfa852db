"""Fixtures shared by the fine-tuning tests (test_train_ignore.py, test_train_keep.py)."""

from pathlib import Path

import pytest
import torch
import yaml
from tinyconfig import tiny_config
from tinydata import geometry_dataset

from smallobstacle.models.config import model_config
from smallobstacle.segmenters.network import build_two_stage, save_model


@pytest.fixture(scope="module")
def geo(tmp_path_factory) -> Path:
    """A geometry-labelled folder, as ``smallobstacle label`` writes (tinydata.py)."""
    return geometry_dataset(tmp_path_factory.mktemp("geo") / "geo")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> tuple[Path, Path]:
    """``(config file, model file)`` of the tiny config."""
    folder = tmp_path_factory.mktemp("model")
    cfg = tiny_config()
    (folder / "tiny.yaml").write_text(yaml.safe_dump(cfg))
    torch.manual_seed(0)
    save_model(build_two_stage(model_config(cfg)), cfg, folder / "init.safetensors")
    return folder / "tiny.yaml", folder / "init.safetensors"
