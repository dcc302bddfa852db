"""The frame-source interface every reader implements.

A source is an iterable of :class:`~smallobstacle.frame.Frame` s in stream order that
says which ground truth its frames carry. Sources that hold several sequences (a dataset
of recorded walks) name each frame's sequence in ``frame.extras["sequence"]``; a consumer
resets its stateful parts (the segmenter's flow propagation) whenever that name changes,
which :func:`with_sequence_starts` does for it.

Ground truth rides along in ``frame.extras`` under these keys (:data:`GROUND_TRUTH`):
``label`` (stage 2, uint8 0 road / 1 obstacle / 2 others / 255 ignore), ``scene``
(stage-1 classes), ``instance`` (int32 obstacle ids, 0 = none), ``flow`` and
``flow_valid`` (current → previous frame), ``path_mean`` ((N, 2) rows/cols, the
annotators' mean walking route).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Protocol, runtime_checkable

from smallobstacle.frame import Frame

GROUND_TRUTH = ("label", "scene", "instance", "flow", "flow_valid", "path_mean")


@runtime_checkable
class FrameSource(Protocol):
    """Frames in stream order, and the ground-truth keys each of them carries."""

    name: str                      # what the user named (``--source``)
    ground_truth: frozenset[str]   # a subset of GROUND_TRUTH present in every frame

    def __iter__(self) -> Iterator[Frame]:
        """The frames; ``frame.extras["sequence"]`` names the sequence where there are
        several (absent = one stream)."""
        ...


def with_sequence_starts(frames: Iterable[Frame]) -> Iterator[tuple[bool, Frame]]:
    """``(starts_a_sequence, frame)`` for every frame: True on the first frame and
    whenever ``frame.extras["sequence"]`` differs from the previous frame's."""
    previous = object()
    for frame in frames:
        sequence = frame.extras.get("sequence")
        yield sequence != previous, frame
        previous = sequence
