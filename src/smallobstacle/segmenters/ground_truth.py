"""A segmenter that needs no network: the true labels of a simulated or annotated source.

:class:`GroundTruthSegmenter` (numpy only) lets the back half be run and measured on its
own, and with ``speckle`` gives the morphology scattered errors to clean up.
"""

from __future__ import annotations

import numpy as np

from smallobstacle import labels
from smallobstacle.frame import Frame, InputError
from smallobstacle.segmenters.base import SegResult


class GroundTruthSegmenter:
    """A stand-in segmenter that returns the frame's true stage-2 labels
    (``frame.extras["label"]``: 0 road, 1 obstacle, 2 others, 255 ignore).

    ``speckle`` > 0 flips that fraction of the binary road image's pixels at random
    (seeded by ``seed``), a crude stand-in for a network's scattered errors that gives
    the morphology (Sec. 3.3) something to clean up.
    """

    scene_classes = None  # the scene ids it returns are the data's own (``extras["scene"]``)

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
