"""A live Intel RealSense camera as a :class:`FrameSource`, through ``pyrealsense2``.

``pyrealsense2`` is an optional extra (``pip install smallobstacle[realsense]``); without
it, opening the source is an :class:`InputError` that says so. The colour and depth
streams start at the same size and rate; each depth frame is aligned to the colour
camera (``rs.align(rs.stream.color)``), so the two images share the colour camera's
pixels and intrinsics, read from the device's colour stream profile. (Aligning colour to
depth instead would black out the colour wherever depth is missing, and the road image
the planner works on comes from the colour.) Depth is scaled to metres by the device's
depth scale; 0 stays "no reading".

The stream is live and endless: ``limit`` (``run --max-frames``) or Ctrl-C ends it. A
frame that does not arrive within ``timeout_ms`` is skipped with a warning and counted
(:attr:`RealSense.skip_log`); ``max_failures`` such frames in a row end the stream.
Each frame: ``timestamp`` (the device's, seconds), ``extras``: ``stamp_ns``,
``frame_number``, ``sequence`` ("realsense"). Spec: ``realsense`` or
``realsense:WIDTHxHEIGHT[@FPS]`` (default 640x480 at 30 fps).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from itertools import count, islice

import numpy as np

from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.sources.stream import SkipLog

INSTALL_HINT = "pip install smallobstacle[realsense]"


def import_pyrealsense2():
    """The ``pyrealsense2`` module, or an :class:`InputError` naming the extra."""
    try:
        import pyrealsense2
    except ImportError:
        raise InputError(f"source 'realsense' needs pyrealsense2: {INSTALL_HINT}") from None
    return pyrealsense2


class RealSense:
    """A live RealSense camera as a :class:`~smallobstacle.sources.base.FrameSource`
    (module docstring)."""

    ground_truth: frozenset[str] = frozenset()

    def __init__(self, width: int = 640, height: int = 480, fps: int = 30, *,
                 timeout_ms: int = 5000, max_failures: int = 5, limit: int | None = None,
                 name: str = "realsense") -> None:
        if width <= 0 or height <= 0 or fps <= 0:
            raise InputError(f"realsense: bad stream {width}x{height}@{fps}")
        self.rs = import_pyrealsense2()
        self.width, self.height, self.fps = int(width), int(height), int(fps)
        self.timeout_ms, self.max_failures = int(timeout_ms), int(max_failures)
        self.limit, self.name = limit, name
        self.skip_log = SkipLog(name)

    @classmethod
    def from_spec(cls, spec: str, limit: int | None = None, **options) -> RealSense:
        """``realsense`` or ``realsense:WIDTHxHEIGHT[@FPS]``."""
        body = spec.removeprefix("realsense").removeprefix(":")
        if not body:
            return cls(limit=limit, name=spec, **options)
        m = re.fullmatch(r"(\d+)x(\d+)(?:@(\d+))?", body)
        if m is None:
            raise InputError(f"source {spec!r}: expected realsense[:WIDTHxHEIGHT[@FPS]]")
        fps = int(m[3]) if m[3] else 30
        return cls(int(m[1]), int(m[2]), fps, limit=limit, name=spec, **options)

    def __iter__(self) -> Iterator[Frame]:
        self.skip_log.clear()
        return islice(self._frames(), self.limit)

    def _frames(self) -> Iterator[Frame]:
        rs = self.rs
        pipeline, config = rs.pipeline(), rs.config()
        config.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        config.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        try:
            profile = pipeline.start(config)
        except RuntimeError as e:
            raise InputError(f"realsense: cannot start {self.width}x{self.height}@{self.fps}: "
                             f"{e}") from None
        try:
            scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
            k = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
            intrinsics = CameraIntrinsics(k.fx, k.fy, k.ppx, k.ppy)
            align = rs.align(rs.stream.color)
            failures = 0
            for n in count():
                try:
                    frames = align.process(pipeline.wait_for_frames(self.timeout_ms))
                    depth, colour = frames.get_depth_frame(), frames.get_color_frame()
                    if not depth or not colour:
                        raise RuntimeError("an incomplete frame set")
                except RuntimeError as e:
                    self.skip_log.add(f"realsense/{n:06d}", "no frame", str(e))
                    failures += 1
                    if failures >= self.max_failures:
                        return
                    continue
                failures = 0
                stamp_ms = float(frames.get_timestamp())
                raw = np.asanyarray(depth.get_data())
                yield Frame(np.array(colour.get_data(), np.uint8),
                            raw.astype(np.float32) * np.float32(scale), intrinsics,
                            timestamp=stamp_ms * 1e-3, name=f"realsense/{n:06d}",
                            extras={"stamp_ns": int(round(stamp_ms * 1e6)),
                                    "frame_number": int(frames.get_frame_number()),
                                    "sequence": "realsense"})
        finally:
            pipeline.stop()
