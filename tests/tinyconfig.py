"""A tiny, fast config of the compact network for training tests (not a test module)."""

from __future__ import annotations

from pathlib import Path

import yaml

from smallobstacle.config import load_config

SIZE = (48, 64)  # network input (h, w)


def tiny_config(**train) -> dict:
    """The compact config at 64x48 with a MobileNetV3-Small stage 2 (no ImageNet load), depth
    input (the tests that need HHA set it), no 2 cm rule, batch 2, no warm-up; ``train``
    overrides train-section keys."""
    cfg = load_config("compact")
    cfg["model"].update(width=SIZE[1], height=SIZE[0], depth_encoding="depth")
    cfg["model"]["stage2"]["roi_crop"] = None  # stage 2 on the whole (tiny) frame
    cfg["model"]["obstacle_min_height_m"] = None  # the network's classes as they come
    cfg["model"]["stage2"].update(encoder="mobilenet_v3_small", backbone_weights=None)
    cfg["train"].update({"batch_size": 2, "warmup_steps": 0, "checkpoint_minutes": 60.0,
                         "val_frames": 2, **train})
    return cfg


def tiny_config_file(folder: Path, **train) -> Path:
    """:func:`tiny_config` written as ``folder/tiny.yaml``."""
    path = Path(folder) / "tiny.yaml"
    path.write_text(yaml.safe_dump(tiny_config(**train)))
    return path
