"""What every segmenter returns, and a segmenter that needs no network.

A segmenter is any object with ``step(frame) -> SegResult`` and ``reset()``: the
two-stage network (:class:`smallobstacle.segmenter.Segmenter`, which imports torch) or
:class:`GroundTruthSegmenter` here (numpy only), which reads the labels a simulated or
annotated source carries and so lets the back half be run and measured on its own.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from smallobstacle import labels
from smallobstacle.frame import Frame, InputError

PARTS = ("stage1", "flow", "roi", "stage2", "total")


@dataclass
class SegResult:
    """One frame's segmentation, every map ``(H, W)`` uint8 at the input frame's size."""

    scene: np.ndarray      # stage-1 scene classes (ModelConfig.scene_classes)
    roi: np.ndarray        # Eq. 3 mask, 1 inside the filled road contour
    stage2: np.ndarray     # stage-2 classes: 0 road, 1 obstacle, 2 others (others outside ROI)
    road: np.ndarray       # the binarised road image: 1 road, 0 obstacle or others
    timings_ms: dict = field(default_factory=dict)  # keys PARTS
    propagated: bool = False  # stage 1 used the previous frame's propagated features


class GroundTruthSegmenter:
    """A stand-in segmenter that returns the frame's true stage-2 labels
    (``frame.extras["label"]``: 0 road, 1 obstacle, 2 others, 255 ignore).

    ``speckle`` > 0 flips that fraction of the binary road image's pixels at random
    (seeded by ``seed``), a crude stand-in for a network's scattered errors that gives
    the morphology (Sec. 3.3) something to clean up.
    """

    def __init__(self, speckle: float = 0.0, seed: int = 0) -> None:
        if not 0.0 <= speckle < 0.5:
            raise InputError(f"speckle must lie in [0, 0.5), got {speckle}")
        self.speckle = speckle
        self._rng = np.random.default_rng(seed)
        self._seed = seed

    def reset(self) -> None:
        """Restart the speckle stream, so a replayed stream gives the same results."""
        self._rng = np.random.default_rng(self._seed)

    def step(self, frame: Frame) -> SegResult:
        label = frame.extras.get("label")
        if label is None:
            raise InputError(f"frame {frame.name or '?'}: the ground-truth segmenter needs "
                             "labels, and this source has none (use --segmenter network)")
        road = (label == labels.ROAD).astype(np.uint8)
        if self.speckle:
            road ^= (self._rng.random(road.shape) < self.speckle).view(np.uint8)
        scene = frame.extras.get("scene")
        return SegResult(scene=np.full(label.shape, labels.IGNORE, np.uint8)
                         if scene is None else scene,
                         roi=(label != labels.OTHERS).astype(np.uint8), stage2=label, road=road,
                         timings_ms={"total": 0.0})
