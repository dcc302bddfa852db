"""A tiny smallobstacle-v1 dataset written directly (not a test module): 32x24 frames of
random colour, a flat 2 m depth and all-road labels, for tests of readers and commands."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from smallobstacle.frame import CameraIntrinsics
from smallobstacle.labels import IGNORE, NOT_ROAD_CLASS, OBSTACLE, ROAD
from smallobstacle.sources.smallobs import SmallObsWriter

H, W = 24, 32


def tiny_dataset(root: Path, frames: int = 2, scenario: str | None = "indoor") -> Path:
    """``frames`` frames in one sequence ``seq000`` under ``root``; ``scenario=None``
    leaves the key out of meta.json."""
    meta = {"width": W, "height": H, "intrinsics": CameraIntrinsics.default(W, H).to_dict(),
            "camera_height_m": 1.2, "camera_pitch_deg": 15.0,
            "scene_classes": ["floor", "wall", "window", "ceiling", "furniture", "objects"],
            "road_scene_classes": ["floor"], "sequences": ["seq000"]}
    if scenario is not None:
        meta["scenario"] = scenario
    writer = SmallObsWriter(root, meta)
    writer.write_meta()
    rng = np.random.default_rng(0)
    for i in range(frames):
        writer.write_frame("seq000", i, rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                           np.full((H, W), 2.0, np.float32), np.zeros((H, W), np.uint8))
    return root


def generated_dataset(root: Path) -> Path:
    """2 sequences x 3 frames of the simulated indoor world at 96x72 (``smallobstacle
    generate``, seed 3) under ``root``, for training tests."""
    from smallobstacle.cli import main

    assert main(["generate", "--scenario", "indoor", "--sequences", "2", "--frames", "3",
                 "--width", "96", "--height", "72", "--seed", "3", "--out", str(root),
                 "--no-progress"]) == 0
    return root


GEOMETRY_CLASSES = ["floor", "wall", "window", "ceiling", "furniture", "objects"]


def geometry_dataset(root: Path, frames: int = 4,
                     road_classes: tuple[str, ...] | None = ("floor",)) -> Path:
    """What ``smallobstacle label`` writes, in small: one sequence, no flow files, stage-2
    labels road (bottom rows) / obstacle (a block on it) / 255 (the rest, unsure), scene
    labels floor (0) where road, ``"not road"`` (6) on the top rows, 255 elsewhere;
    ``road_classes``: meta's ``road_scene_classes`` (None: left out)."""
    meta = {"width": W, "height": H, "intrinsics": CameraIntrinsics.default(W, H).to_dict(),
            "camera_height_m": 0.5, "camera_pitch_deg": 10.0,
            "scene_classes": [*GEOMETRY_CLASSES, NOT_ROAD_CLASS], "sequences": ["seq000"],
            "scenario": "indoor"}
    if road_classes is not None:
        meta["road_scene_classes"] = list(road_classes)
    writer = SmallObsWriter(root, meta)
    writer.write_meta()
    rng = np.random.default_rng(1)
    for i in range(frames):
        label = np.full((H, W), IGNORE, np.uint8)
        label[14:] = ROAD
        label[16:20, 10 + i:16 + i] = OBSTACLE
        scene = np.where(label == ROAD, 0, IGNORE).astype(np.uint8)
        scene[:3] = len(GEOMETRY_CLASSES)              # NOT_ROAD_CLASS
        writer.write_frame("seq000", i, rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                           np.full((H, W), 2.0, np.float32), label, scene=scene)
    return root
