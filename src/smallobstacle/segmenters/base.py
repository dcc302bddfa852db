"""The segmenter interface: what every segmenter returns and the two methods it has.

A segmenter turns a stream of :class:`~smallobstacle.frame.Frame` s into the binary road
image the back half plans on (Sec. 3.1-3.2). Implementations:

* :class:`smallobstacle.segmenters.network.NetworkSegmenter`: the two-stage RGB-D network
  (imports torch);
* :class:`smallobstacle.segmenters.ground_truth.GroundTruthSegmenter`: the true labels a
  simulated or annotated source carries (numpy only), which measures the back half alone.

This module is numpy-only, so the pipeline needs torch only when the network is used.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from smallobstacle.frame import Frame

PARTS = ("encoding", "stage1", "flow", "roi", "stage2", "total")  # encoding: to tensors (HHA)


@dataclass
class SegResult:
    """One frame's segmentation, every map ``(H, W)`` uint8 at the input frame's size."""

    scene: np.ndarray      # stage-1 scene classes (ModelConfig.scene_classes), 255 unknown
    roi: np.ndarray        # Eq. 3 mask, 1 inside the filled road contour
    stage2: np.ndarray     # stage-2 classes: 0 road, 1 obstacle, 2 others (others outside ROI)
    road: np.ndarray       # the binarised road image: 1 road, 0 obstacle or others
    timings_ms: dict = field(default_factory=dict)  # keys PARTS (a segmenter may omit some)
    propagated: bool = False  # stage 1 used the previous frame's propagated features
    plane_source: str | None = None  # HHA input: the ground plane's origin (geometry.hha)
    flow_source: str | None = None  # propagated by "network" or "motion" flow (None: not)


@runtime_checkable
class Segmenter(Protocol):
    """A stateful segmenter of one stream of frames.

    ``step(frame)`` segments the next frame of the stream (it may use earlier frames, as
    the network's flow propagation does); ``reset()`` forgets the stream, so the next
    ``step`` is treated as the first frame of a new one.
    """

    def step(self, frame: Frame) -> SegResult:
        """Segment one frame; every map of the result has ``frame``'s size."""
        ...

    def reset(self) -> None:
        """Forget the previous frames (start of a new stream or sequence)."""
        ...
