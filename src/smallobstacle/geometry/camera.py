"""Camera geometry for any source: the intrinsics and the mounting of every frame.

Intrinsics, first found: the source's own (a bag's ``CameraInfo``, a dataset's camera
files), else the ``--fx --fy --cx --cy`` flags, else the TUM / Kinect defaults (fx = fy =
525 at 640 px wide, principal point at the centre) with a one-line notice. Readers call
:func:`resolve_intrinsics`.

Mounting (camera height and pitch, needed for metric paths), per value, first found: the
``--camera-height-m`` / ``--camera-pitch-deg`` flags, else the frame's own (a simulated
or ``smallobstacle-v1`` source's metadata), else estimated from the depth by
:class:`~smallobstacle.geometry.plane.GroundPlaneTracker` (RANSAC ground plane, tracked
over the stream). The estimate is used when its confidence reaches ``min_confidence``;
``frame.extras["ground_plane"]`` carries it (``GroundPlane.to_json()``, or None when no
plane was found) and ``frame.extras["mounting"]`` says where the mounting came from
(``flags``, ``source``, ``estimated``, ``unknown``, or a mix such as
``flags+estimated``). :meth:`CameraGeometry.mount` does this frame by frame.

One ground plane per frame: every user of the plane on a stream (the mounting estimate
here, the network's HHA and its 2 cm rule, the range detector, the fused segmenter) asks
:func:`ground_plane`, which fits it once per frame with the stream's tracker and hands
the same :class:`~smallobstacle.geometry.plane.GroundPlane` to each.
:meth:`CameraGeometry.mount` attaches a :class:`StreamPlane` to the frame
(``frame.extras["stream_plane"]``); the first user's request fits it, the others read
that fit. A frame without one (a segmenter used alone) is fitted by the asking
segmenter's own tracker, as before; :func:`with_stream_plane` lets a segmenter that
combines others share its own fit with them.
"""

from __future__ import annotations

import copy
import logging
import math
from dataclasses import dataclass

from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.geometry.plane import GroundPlane, GroundPlaneTracker

log = logging.getLogger(__name__)

STREAM_PLANE = "stream_plane"  # the frame.extras key of the frame's StreamPlane


@dataclass(frozen=True)
class CameraFlags:
    """What the user said about the camera (all optional): intrinsics in pixels (``fy``
    defaults to ``fx``, ``cx``/``cy`` to the image centre; give ``fx`` for any of them to
    count) and the mounting (metres, degrees, pitch positive looking down)."""

    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    camera_height_m: float | None = None
    camera_pitch_deg: float | None = None

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy", "camera_height_m", "camera_pitch_deg"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise InputError(f"--{name.replace('_', '-')} must be a finite number")
        if self.fx is None and any(v is not None for v in (self.fy, self.cx, self.cy)):
            raise InputError("--fy/--cx/--cy need --fx (the focal length in pixels)")
        for name in ("fx", "fy", "camera_height_m"):
            value = getattr(self, name)
            if value is not None and value <= 0:
                raise InputError(f"--{name.replace('_', '-')} must be positive, got {value}")
        if self.camera_pitch_deg is not None and not -90 < self.camera_pitch_deg < 90:
            raise InputError(f"--camera-pitch-deg must lie in (-90, 90), got "
                             f"{self.camera_pitch_deg}")

    def intrinsics(self, width: int, height: int) -> CameraIntrinsics | None:
        """The flags' intrinsics for a ``width`` x ``height`` image, or None without ``fx``."""
        if self.fx is None:
            return None
        return CameraIntrinsics(self.fx, self.fx if self.fy is None else self.fy,
                                (width - 1) / 2.0 if self.cx is None else self.cx,
                                (height - 1) / 2.0 if self.cy is None else self.cy)


def resolve_intrinsics(found: CameraIntrinsics | None, flags: CameraFlags | None,
                       width: int, height: int) -> tuple[CameraIntrinsics, str]:
    """The intrinsics of a ``width`` x ``height`` image: ``found`` (the source's own), else
    the flags, else the TUM defaults. Returns them and what gave them: ``"source"``,
    ``"flags"`` or ``"default"`` (the caller tells the user once, :func:`intrinsics_notice`)."""
    given = None if flags is None else flags.intrinsics(width, height)
    if found is not None:
        return found, "source"
    if given is not None:
        return given, "flags"
    return CameraIntrinsics.default(width, height), "default"


def intrinsics_notice(where: str, origin: str, intrinsics: CameraIntrinsics,
                      flags: CameraFlags | None) -> None:
    """One line on where ``intrinsics`` came from, when it matters to the user."""
    k = intrinsics
    if origin == "default":
        log.warning("%s: no camera intrinsics in the source or flags: using the TUM defaults "
                    "fx=fy=%.1f cx=%.1f cy=%.1f (set --fx --fy --cx --cy)", where, k.fx, k.cx,
                    k.cy)
    elif origin == "source" and flags is not None and flags.fx is not None:
        log.warning("%s: --fx/--fy/--cx/--cy ignored: the source's own intrinsics are used "
                    "(fx=%.1f fy=%.1f cx=%.1f cy=%.1f)", where, k.fx, k.fy, k.cx, k.cy)


class CameraGeometry:
    """Gives each frame its mounting (module docstring); one per stream, :meth:`reset`
    between sequences.

    Args:
        flags: the user's camera flags (height / pitch used when given).
        tracker: the ground-plane tracker for frames without mounting (default one).
        min_confidence: the estimate's confidence below which the mounting stays unknown.
    """

    def __init__(self, flags: CameraFlags | None = None,
                 tracker: GroundPlaneTracker | None = None, min_confidence: float = 0.3
                 ) -> None:
        self.flags = flags or CameraFlags()
        self.tracker = tracker or GroundPlaneTracker()
        self.min_confidence = float(min_confidence)

    def reset(self) -> None:
        """A new sequence: forget the tracked ground plane."""
        self.tracker.reset()

    def mount(self, frame: Frame) -> Frame:
        """``frame`` with ``camera_height_m`` / ``camera_pitch_deg`` set where they can be
        and the stream's plane attached (``extras["stream_plane"]``, fitted here only when
        the mounting is unknown, else at its first user's request); in place, returned
        for chaining."""
        height, pitch = self.flags.camera_height_m, self.flags.camera_pitch_deg
        origins = ["flags"] if height is not None or pitch is not None else []
        if (height is None and frame.camera_height_m is not None) or (
                pitch is None and frame.camera_pitch_deg is not None):
            origins.append("source")
        height = frame.camera_height_m if height is None else height
        pitch = frame.camera_pitch_deg if pitch is None else pitch
        frame.extras[STREAM_PLANE] = StreamPlane(self.tracker, frame.depth, frame.intrinsics)
        if height is None or pitch is None:
            plane = ground_plane(frame)
            frame.extras["ground_plane"] = None if plane is None else plane.to_json()
            if plane is not None and plane.confidence >= self.min_confidence \
                    and -90 < plane.camera_pitch_deg < 90:
                origins.append("estimated")
                height = plane.camera_height_m if height is None else height
                pitch = plane.camera_pitch_deg if pitch is None else pitch
        if height is None or pitch is None:
            height = pitch = None
            origins = []
        frame.camera_height_m, frame.camera_pitch_deg = height, pitch
        frame.extras["mounting"] = "+".join(origins) or "unknown"
        return frame


class StreamPlane:
    """The stream's ground plane on one frame, fitted once: the first :meth:`get` updates
    the stream's ``tracker`` on this frame's ``depth`` (``(H, W)`` metres) and
    ``intrinsics``; every later :meth:`get` returns that same plane (or None). Ask it
    while the frame is the stream's newest (the tracker follows the frames in order)."""

    def __init__(self, tracker: GroundPlaneTracker, depth, intrinsics: CameraIntrinsics
                 ) -> None:
        self.tracker, self.depth, self.intrinsics = tracker, depth, intrinsics
        self.fitted = False
        self.plane: GroundPlane | None = None

    def get(self) -> GroundPlane | None:
        if not self.fitted:
            self.plane = self.tracker.update(self.depth, self.intrinsics)
            self.fitted = True
        return self.plane


def ground_plane(frame: Frame, tracker: GroundPlaneTracker | None = None
                 ) -> GroundPlane | None:
    """The ground plane of ``frame``: the stream's (``frame.extras["stream_plane"]``, fitted
    once for all its users), else ``tracker``'s update on the frame's depth (a segmenter
    used alone tracks its own), else None."""
    shared = frame.extras.get(STREAM_PLANE)
    if shared is not None:
        return shared.get()
    return None if tracker is None else tracker.update(frame.depth, frame.intrinsics)


def with_stream_plane(frame: Frame, tracker: GroundPlaneTracker) -> Frame:
    """``frame`` when it carries the stream's plane, else a shallow copy (the same arrays,
    its own ``extras``) whose plane ``tracker`` fits at the first request: so the
    segmenters one segmenter combines share one fit per frame."""
    if STREAM_PLANE in frame.extras:
        return frame
    shared = copy.copy(frame)
    shared.extras = {**frame.extras, STREAM_PLANE: StreamPlane(tracker, frame.depth,
                                                                frame.intrinsics)}
    return shared
