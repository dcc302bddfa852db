"""TUM RGB-D sequence folders (Sturm et al., IROS 2012) as a :class:`FrameSource`.

The benchmark's layout::

    rgbd_dataset_freiburg1_xyz/
        rgb.txt            "timestamp filename" per line after '#' comments
        depth.txt          the same for the depth images
        rgb/1305031102.175304.png      colour, 8-bit (RGB as stored; read as BGR by OpenCV)
        depth/1305031102.160407.png    16-bit, 5000 units per metre, 0 = no reading
        groundtruth.txt    optional: "timestamp tx ty tz qx qy qz qw" (camera in world)

Colour and depth images are associated by nearest timestamp, at most
``max_time_diff_s`` (0.02 s, the benchmark's ``associate.py`` default) apart, one to one;
a colour image without a depth image that close is skipped (``unmatched timestamp``), as
are missing or unreadable images. Each frame's pose is the ground-truth pose nearest in
time (within the same limit), when ``groundtruth.txt`` exists. The release carries no
intrinsics: they come from the flags, else the TUM defaults (fx = fy = 525, cx = 319.5,
cy = 239.5) with a notice (:mod:`smallobstacle.geometry.camera`); no mounting either
(the ground-plane estimate supplies it). ``extras``: ``sequence`` (the folder's name),
``stamp_ns`` (the colour timestamp in exact nanoseconds, to stamp outputs), ``rgb_file``,
``depth_file``, ``depth_time_diff_s``.

Spec: ``tum:DIR``.
"""

from __future__ import annotations

from collections.abc import Iterator
from decimal import Decimal
from itertools import islice
from pathlib import Path

import cv2
import numpy as np

from smallobstacle.frame import Frame, InputError
from smallobstacle.geometry.camera import CameraFlags, intrinsics_notice, resolve_intrinsics
from smallobstacle.sources.stream import MAX_TIME_DIFF_S, SkipLog, associate

DEPTH_SCALE = 5000.0  # TUM depth units per metre


def read_list(path: Path) -> tuple[np.ndarray, list[str], list[int]]:
    """A TUM ``rgb.txt`` / ``depth.txt``: ``(timestamps (N,) float64 s, file names,
    timestamps in integer nanoseconds)`` (the last exact, from the decimal text), in file
    order; '#' lines and blank lines are skipped; a malformed line is an
    :class:`InputError` naming it."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(f"{path}: missing (a TUM folder has rgb.txt and depth.txt)") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot read: {e}") from None
    times, names, stamps = [], [], []
    for n, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            t = float(parts[0])
        except ValueError:
            t = float("nan")
        if len(parts) < 2 or not np.isfinite(t):
            raise InputError(f"{path}:{n}: expected 'timestamp filename', got {line!r}")
        times.append(t)
        names.append(parts[1])
        stamps.append(int(Decimal(parts[0]) * 1_000_000_000))
    return np.array(times, np.float64), names, stamps


class TumFolder:
    """A TUM RGB-D folder as a :class:`~smallobstacle.sources.base.FrameSource` (module
    docstring). ``camera``: the user's intrinsics flags; ``limit``: at most this many
    frames per pass (skipped ones included). Skips of the last pass: :attr:`skip_log`."""

    ground_truth: frozenset[str] = frozenset()

    def __init__(self, root: str | Path, *, camera: CameraFlags | None = None,
                 max_time_diff_s: float = MAX_TIME_DIFF_S, depth_scale: float = DEPTH_SCALE,
                 limit: int | None = None, name: str | None = None) -> None:
        root = Path(root)
        if not root.is_dir():
            raise InputError(f"TUM: {root}: no such folder")
        if not max_time_diff_s > 0 or not depth_scale > 0:
            raise InputError("TUM: max_time_diff_s and depth_scale must be positive")
        self.root, self.camera, self.limit = root, camera, limit
        self.depth_scale = float(depth_scale)
        self.name = name or f"tum:{root}"
        self.rgb_times, self.rgb_files, self.rgb_stamps = read_list(root / "rgb.txt")
        self.depth_times, self.depth_files, _ = read_list(root / "depth.txt")
        if not self.rgb_files:
            raise InputError(f"TUM: {root / 'rgb.txt'} lists no images")
        order = np.argsort(self.rgb_times, kind="stable")
        self.rgb_times = self.rgb_times[order]
        self.rgb_files = [self.rgb_files[i] for i in order]
        self.rgb_stamps = [self.rgb_stamps[i] for i in order]
        self.match = associate(self.rgb_times, self.depth_times, max_time_diff_s)
        self.poses = None
        if (root / "groundtruth.txt").is_file():
            from smallobstacle.sources.smallobs import read_tum

            times, poses = read_tum(root / "groundtruth.txt")
            nearest = associate(self.rgb_times, times, max_time_diff_s)
            self.poses = [None if i < 0 else poses[i] for i in nearest]
        self.skip_log = SkipLog(self.name)
        self._noticed = False

    @classmethod
    def from_spec(cls, spec: str, limit: int | None = None, **options) -> TumFolder:
        """``tum:DIR``."""
        path = spec.removeprefix("tum:")
        if not path:
            raise InputError(f"source {spec!r}: expected tum:DIR")
        return cls(path, limit=limit, name=spec, **options)

    def __len__(self) -> int:
        n = len(self.rgb_files)
        return n if self.limit is None else min(n, self.limit)

    def __iter__(self) -> Iterator[Frame]:
        self.skip_log.clear()
        for i in islice(range(len(self.rgb_files)), self.limit):
            frame = self._read(i)
            if frame is not None:
                yield frame

    def _read(self, i: int) -> Frame | None:
        rgb_file, t = self.rgb_files[i], float(self.rgb_times[i])
        name = f"{self.root.name}/{Path(rgb_file).stem}"

        def skip(reason: str, detail: str = "") -> None:
            self.skip_log.add(name, reason, detail, t)

        j = int(self.match[i])
        if j < 0:
            dt = np.min(np.abs(self.depth_times - t)) if len(self.depth_times) else np.inf
            return skip("unmatched timestamp", f"nearest depth {dt:.3f} s away")
        depth_file = self.depth_files[j]
        rgb_path, depth_path = self.root / rgb_file, self.root / depth_file
        for path in (rgb_path, depth_path):
            if not path.is_file():
                return skip("missing file", str(path))
        bgr = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR)
        if bgr is None:
            return skip("unreadable image", str(rgb_path))
        raw = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.ndim != 2 or raw.dtype != np.uint16:
            return skip("unreadable depth", f"{depth_path}: expected a 16-bit PNG")
        if bgr.shape[:2] != raw.shape:
            return skip("size mismatch", f"colour {bgr.shape[:2]}, depth {raw.shape}")
        h, w = raw.shape
        intrinsics, origin = resolve_intrinsics(None, self.camera, w, h)
        if not self._noticed:
            intrinsics_notice(self.name, origin, intrinsics, self.camera)
            self._noticed = True
        depth = raw.astype(np.float32) / np.float32(self.depth_scale)
        pose = None if self.poses is None else self.poses[i]
        return Frame(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth, intrinsics, timestamp=t,
                     pose=pose, name=name,
                     extras={"sequence": self.root.name, "stamp_ns": self.rgb_stamps[i],
                             "rgb_file": rgb_file,
                             "depth_file": depth_file,
                             "depth_time_diff_s": float(self.depth_times[j] - t)})
