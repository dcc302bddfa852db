"""Segmenters: frames in, binary road images out (the front half of Fig. 2).

The interface (:class:`Segmenter`, :class:`SegResult`) is in :mod:`.base`; each
implementation has its own module. Only the numpy-only parts are imported here; the
network (:mod:`smallobstacle.segmenters.network`) imports torch and is imported by name.
"""

from smallobstacle.segmenters.base import PARTS, Segmenter, SegResult
from smallobstacle.segmenters.ground_truth import GroundTruthSegmenter

__all__ = ["PARTS", "GroundTruthSegmenter", "SegResult", "Segmenter"]
