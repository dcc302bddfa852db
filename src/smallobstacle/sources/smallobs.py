"""Reader and writer of the small-obstacle dataset format ``smallobstacle-v1``.

The format is specified in ``docs/dataset-format.md`` (``meta.json``, per-sequence
``rgb/ depth/ label/`` and the optional ``scene/ instance/ flow/ path/ poses.txt``).
This module is the only code that touches those files.

Completeness rule (what makes a frame exist)
--------------------------------------------
Every file is written atomically: encoded in memory, written to a hidden temporary
name in the same folder (``.NNNNNN.png.<pid>.partial``), then renamed with
:func:`os.replace`. :meth:`SmallObsWriter.write_frame` writes ``label/NNNNNN.png``
**last**, after every other file of the frame. Hence:

    frame ``k`` of a sequence counts iff ``rgb/k.png``, ``depth/k.png`` and
    ``label/k.png`` all exist under their final names.

A sequence's frames are the leading run ``0 .. n-1`` of complete frames (the
format numbers frames without gaps); anything after the first incomplete index
is ignored and noted in :attr:`SmallObsDataset.notes`. Temporary ``.partial``
files are never read. An optional file (scene, instance, flow, path) missing for a
complete frame is ``None`` for that frame.

Optical flow (``flow/NNNNNN.flo``)
----------------------------------
Middlebury ``.flo``: float32 magic ``202021.25``, int32 width, int32 height, then
``height * width * 2`` float32 ``(dx, dy)`` interleaved, row-major, little-endian.
The flow goes from this frame to the previous one (``x_prev = x + dx``). Pixels
without a flow are written as the Middlebury "unknown" value ``1e10`` in both
components (readers treat ``|v| > 1e9`` as unknown); :func:`read_flo` returns them
as ``NaN`` together with a boolean ``valid`` mask.

Poses (``poses.txt``)
---------------------
TUM format, one line per frame in frame order: ``timestamp tx ty tz qx qy qz qw``,
the camera in the world (camera frame as OpenCV). Lines starting with ``#`` are
comments. The timestamp of a frame is taken from here; without ``poses.txt`` it is
the frame index.

Metrics that need optional files
--------------------------------
:meth:`SmallObsDataset.unavailable_metrics` names, with the reason, each metric of
Sec. 4.2 that the files present cannot support: no ``path/`` -> no Hausdorff
distance; no ``scene/`` (or no ``scene_classes`` in meta) -> no mIoU1; no ``flow/``
-> no temporal consistency from ground-truth flow. Without ``instance/``, obstacle
instances are the 8-connected components of ``label == 1`` (ODR and NOFP still work).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from smallobstacle.frame import CameraIntrinsics, Frame, InputError, depth_from_mm, depth_to_mm
from smallobstacle.labels import IGNORE, obstacle_instances

FORMAT = "smallobstacle-v1"
FLO_MAGIC = np.float32(202021.25)
FLO_UNKNOWN = np.float32(1e10)        # written for invalid flow
FLO_UNKNOWN_THRESH = 1e9              # |v| above this reads back as unknown (Middlebury)
REQUIRED_DIRS = ("rgb", "depth", "label")
LABEL_VALUES = (0, 1, 2, IGNORE)
METRICS = ("miou1", "miou2", "odr", "nofp", "hausdorff", "temporal_consistency")
_FRAME_NAME = re.compile(r"^(\d{6})\.(png|flo|json)$")


def frame_name(index: int, ext: str = "png") -> str:
    """``000042.png`` for ``index = 42``."""
    return f"{index:06d}.{ext}"


def frame_file(sequence_dir: Path, sub: str, index: int) -> Path:
    """``sequence_dir/sub/NNNNNN.ext``: ``.flo`` for ``flow``, ``.json`` for ``path``, else
    ``.png``."""
    ext = {"flow": "flo", "path": "json"}.get(sub, "png")
    return Path(sequence_dir) / sub / frame_name(index, ext)


# ----------------------------------------------------------------------------- atomic I/O


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary name in the same folder and :func:`os.replace`."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.partial")
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def _encode_png(image: np.ndarray, what: str) -> bytes:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise InputError(f"{what}: OpenCV could not encode a PNG")
    return buf.tobytes()


def _read_png(path: Path, dtype: np.dtype, channels: int) -> np.ndarray:
    """Read a PNG unchanged and check its dtype and channel count; RGB order for 3 channels."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise InputError(f"{path}: unreadable image")
    got = 1 if raw.ndim == 2 else raw.shape[2]
    if raw.dtype != dtype or got != channels:
        bits = 8 * np.dtype(dtype).itemsize
        raise InputError(f"{path}: expected {bits}-bit {channels}-channel PNG, got "
                         f"{raw.dtype} with {got} channel(s)")
    return cv2.cvtColor(raw, cv2.COLOR_BGR2RGB) if channels == 3 else raw


def flo_bytes(flow: np.ndarray, valid: np.ndarray | None = None) -> bytes:
    """Middlebury ``.flo`` bytes of ``flow`` ``(H, W, 2)`` float ``[dx, dy]``.

    ``valid``: optional ``(H, W)`` bool; invalid (and non-finite) pixels become ``1e10``.
    """
    flow = np.asarray(flow, np.float32)
    if flow.ndim != 3 or flow.shape[2] != 2:
        raise InputError(f"flow: expected shape (H, W, 2), got {flow.shape}")
    bad = ~np.isfinite(flow).all(axis=2)
    if valid is not None:
        bad |= ~np.asarray(valid, bool)
    out = np.where(bad[..., None], FLO_UNKNOWN, flow).astype("<f4")
    h, w = flow.shape[:2]
    header = np.array([FLO_MAGIC], "<f4").tobytes() + np.array([w, h], "<i4").tobytes()
    return header + out.tobytes()


def write_flo(path: Path, flow: np.ndarray, valid: np.ndarray | None = None) -> None:
    """Write ``flow`` (``(H, W, 2)`` ``[dx, dy]``) as Middlebury ``.flo`` atomically."""
    atomic_write_bytes(Path(path), flo_bytes(flow, valid))


def read_flo(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a Middlebury ``.flo``: ``(flow (H, W, 2) float32 with NaN where unknown, valid)``."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(f"{path}: cannot read: {e.strerror}") from None
    if len(data) < 12 or np.frombuffer(data[:4], "<f4")[0] != FLO_MAGIC:
        raise InputError(f"{path}: not a Middlebury .flo file (bad magic number)")
    w, h = (int(v) for v in np.frombuffer(data[4:12], "<i4"))
    if w <= 0 or h <= 0 or len(data) != 12 + 8 * w * h:
        raise InputError(f"{path}: .flo header says {w}x{h} but holds {len(data) - 12} bytes")
    flow = np.frombuffer(data[12:], "<f4").reshape(h, w, 2).astype(np.float32)
    valid = (np.abs(flow) <= FLO_UNKNOWN_THRESH).all(axis=2) & np.isfinite(flow).all(axis=2)
    flow[~valid] = np.nan
    return flow, valid


# ---------------------------------------------------------------------------- poses (TUM)


def poses_to_tum(timestamps: np.ndarray, poses: np.ndarray) -> str:
    """TUM text ``timestamp tx ty tz qx qy qz qw`` per line for ``(N,)`` times, ``(N, 4, 4)``."""
    poses = np.asarray(poses, np.float64)
    quats = Rotation.from_matrix(poses[:, :3, :3]).as_quat()  # x, y, z, w
    lines = ["# timestamp tx ty tz qx qy qz qw (camera in world, OpenCV camera frame)"]
    for t, pose, q in zip(timestamps, poses, quats, strict=True):
        values = [float(t), *pose[:3, 3], *q]
        lines.append(" ".join(repr(float(v)) for v in values))
    return "\n".join(lines) + "\n"


def read_tum(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory: ``(timestamps (N,) float64, poses (N, 4, 4) float64)``."""
    path = Path(path)
    rows = []
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot read: {e}") from None
    for n, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            values = [float(v) for v in line.split()]
        except ValueError:
            values = []
        if len(values) != 8 or not np.isfinite(values).all():
            raise InputError(f"{path}:{n}: expected 8 numbers 'timestamp tx ty tz qx qy qz qw'")
        rows.append(values)
    table = np.array(rows, np.float64).reshape(-1, 8)
    poses = np.tile(np.eye(4), (len(table), 1, 1))
    if len(table):
        if (np.linalg.norm(table[:, 4:], axis=1) < 1e-9).any():
            raise InputError(f"{path}: a quaternion has zero norm")
        poses[:, :3, :3] = Rotation.from_quat(table[:, 4:]).as_matrix()
        poses[:, :3, 3] = table[:, 1:4]
    return table[:, 0], poses


# --------------------------------------------------------------------------------- writer


class SmallObsWriter:
    """Writes a ``smallobstacle-v1`` dataset under ``root``; every file atomically.

    ``meta``: the ``meta.json`` content without ``format`` (added here), e.g.
    ``{"width": 640, "height": 480, "intrinsics": {...}, "camera_height_m": 1.2,
    "camera_pitch_deg": 15.0, "scenario": "indoor", "scene_classes": [...],
    "road_scene_classes": [...], "sequences": [...]}``.
    """

    def __init__(self, root: Path | str, meta: dict) -> None:
        self.root = Path(root)
        self.meta = {"format": FORMAT, **meta}

    def write_meta(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        text = json.dumps(self.meta, indent=2, sort_keys=False) + "\n"
        atomic_write_bytes(self.root / "meta.json", text.encode())

    def sequence_dir(self, sequence: str) -> Path:
        return self.root / sequence

    def write_frame(self, sequence: str, index: int, rgb: np.ndarray, depth: np.ndarray,
                    label: np.ndarray, scene: np.ndarray | None = None,
                    instance: np.ndarray | None = None, flow: np.ndarray | None = None,
                    flow_valid: np.ndarray | None = None, path: dict | None = None) -> None:
        """Write frame ``index`` of ``sequence``; ``label`` goes last (the completeness rule).

        ``rgb`` ``(H, W, 3)`` uint8 RGB; ``depth`` ``(H, W)`` float32 metres (0/NaN = none);
        ``label``/``scene`` ``(H, W)`` uint8; ``instance`` ``(H, W)`` uint16; ``flow``
        ``(H, W, 2)`` float32 ``[dx, dy]`` to the previous frame with optional ``flow_valid``;
        ``path`` ``{"annotators": [[[row, col], ...], ...], "mean": [[row, col], ...]}``.
        """
        seq = self.sequence_dir(sequence)
        files: list[tuple[str, bytes]] = [
            ("rgb", _encode_png(cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR),
                                "rgb")),
            ("depth", _encode_png(depth_to_mm(depth), "depth")),
        ]
        if scene is not None:
            files.append(("scene", _encode_png(np.asarray(scene, np.uint8), "scene")))
        if instance is not None:
            files.append(("instance", _encode_png(np.asarray(instance, np.uint16), "instance")))
        if flow is not None:
            files.append(("flow", flo_bytes(flow, flow_valid)))
        if path is not None:
            files.append(("path", (json.dumps(path, separators=(",", ":")) + "\n").encode()))
        files.append(("label", _encode_png(np.asarray(label, np.uint8), "label")))  # last
        for sub, data in files:
            target = frame_file(seq, sub, index)
            target.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(target, data)

    def write_poses(self, sequence: str, timestamps: np.ndarray, poses: np.ndarray) -> None:
        seq = self.sequence_dir(sequence)
        seq.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(seq / "poses.txt", poses_to_tum(timestamps, poses).encode())

    def write_sequence_meta(self, sequence: str, overrides: dict) -> None:
        seq = self.sequence_dir(sequence)
        seq.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(seq / "meta.json", (json.dumps(overrides, indent=2) + "\n").encode())


def complete_frames(sequence_dir: Path) -> int:
    """Number of leading complete frames ``0 .. n-1`` (rgb, depth and label under final names)."""
    sets = []
    for sub in REQUIRED_DIRS:
        try:
            names = os.listdir(Path(sequence_dir) / sub)
        except FileNotFoundError:
            return 0
        sets.append({int(m.group(1)) for m in map(_FRAME_NAME.match, names)
                     if m and m.group(2) == "png"})
    done = set.intersection(*sets)
    n = 0
    while n in done:
        n += 1
    return n


def remove_partials(folder: Path) -> int:
    """Delete temporary ``.partial`` files left below ``folder`` by an interrupted writer."""
    count = 0
    for p in Path(folder).rglob(".*.partial"):
        p.unlink(missing_ok=True)
        count += 1
    return count


# --------------------------------------------------------------------------------- reader


@dataclass
class Sample:
    """One frame of a dataset with its ground truth.

    ``label`` ``(H, W)`` uint8 (0 road, 1 obstacle, 2 others, 255 ignore); ``scene``
    ``(H, W)`` uint8 scene ids or ``None``; ``instance`` ``(H, W)`` uint16 or ``None``;
    ``flow`` ``(H, W, 2)`` float32 ``[dx, dy]`` to the previous frame, NaN where unknown,
    with ``flow_valid`` ``(H, W)`` bool, or both ``None``; ``path_mean`` ``(N, 2)`` float64
    ``[row, col]`` and ``path_annotators`` a list of such arrays, or ``None``.
    """

    frame: Frame
    label: np.ndarray
    scene: np.ndarray | None
    instance: np.ndarray | None
    flow: np.ndarray | None
    flow_valid: np.ndarray | None
    path_mean: np.ndarray | None
    path_annotators: list[np.ndarray] | None
    sequence: str
    index: int

    def obstacle_instances(self) -> np.ndarray:
        """``(H, W)`` int32 obstacle instance ids ``1..n`` (0 = none): ``instance``'s ids
        renumbered in increasing order if present, else the 8-connected components of
        ``label == 1`` (docs/dataset-format.md); :func:`smallobstacle.labels.
        obstacle_instances`, the form ``metrics.instance_scores`` takes."""
        return obstacle_instances(self.label, self.instance)[0]


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{path}: not valid JSON: {e}".splitlines()[0]) from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object")
    return data


def _check_meta(meta: dict, where: Path) -> None:
    if meta.get("format") != FORMAT:
        raise InputError(f"{where}: format is {meta.get('format')!r}, expected {FORMAT!r}")
    for key in ("width", "height", "intrinsics"):
        if key not in meta:
            raise InputError(f"{where}: missing key {key!r}")
    if not all(isinstance(meta[k], int) and meta[k] > 0 for k in ("width", "height")):
        raise InputError(f"{where}: width and height must be positive integers")


class Sequence:
    """One sequence folder: ``len()``, indexing and iteration give :class:`Sample` s."""

    def __init__(self, root: Path, name: str, meta: dict) -> None:
        self.name = name
        self.dir = root / name
        if not self.dir.is_dir():
            raise InputError(f"{self.dir}: sequence listed in meta.json is missing")
        override = self.dir / "meta.json"
        self.meta = {**meta, **(_read_json(override) if override.exists() else {})}
        _check_meta(self.meta, override if override.exists() else root / "meta.json")
        try:
            self.intrinsics = CameraIntrinsics.from_dict(self.meta["intrinsics"])
        except InputError as e:
            raise InputError(f"{self.dir}: {e}") from None
        self.width, self.height = self.meta["width"], self.meta["height"]
        self.num_frames = complete_frames(self.dir)
        self._present = {sub: self._indices(sub) for sub in ("scene", "instance", "flow",
                                                             "path")}
        self.timestamps: np.ndarray | None = None
        self.poses: np.ndarray | None = None
        if (self.dir / "poses.txt").exists():
            self.timestamps, self.poses = read_tum(self.dir / "poses.txt")
            if len(self.poses) < self.num_frames:
                raise InputError(f"{self.dir / 'poses.txt'}: {len(self.poses)} poses for "
                                 f"{self.num_frames} frames")

    def _indices(self, sub: str) -> set[int]:
        try:
            names = os.listdir(self.dir / sub)
        except FileNotFoundError:
            return set()
        return {int(m.group(1)) for m in map(_FRAME_NAME.match, names) if m}

    def has(self, sub: str) -> bool:
        """Whether any complete frame has the optional ``sub`` file (scene/instance/flow/path)."""
        return any(i < self.num_frames for i in self._present[sub])

    def __len__(self) -> int:
        return self.num_frames

    def __iter__(self) -> Iterator[Sample]:
        for i in range(self.num_frames):
            yield self[i]

    def __getitem__(self, index: int) -> Sample:
        if not 0 <= index < self.num_frames:
            raise IndexError(f"{self.name}: frame {index} out of range 0..{self.num_frames - 1}")
        shape = (self.height, self.width)
        rgb = self._image("rgb", index, np.uint8, 3, shape)
        depth = depth_from_mm(self._image("depth", index, np.uint16, 1, shape))
        label = self._image("label", index, np.uint8, 1, shape)
        bad = ~np.isin(label, LABEL_VALUES)
        if bad.any():
            raise InputError(f"{self._file('label', index)}: label values "
                             f"{sorted(set(np.unique(label[bad]).tolist()))[:5]} are not "
                             "0 road, 1 obstacle, 2 others or 255 ignore")
        scene = instance = flow = valid = mean = annotators = None
        if index in self._present["scene"]:
            scene = self._image("scene", index, np.uint8, 1, shape)
        if index in self._present["instance"]:
            instance = self._image("instance", index, np.uint16, 1, shape)
        if index in self._present["flow"]:
            flow, valid = read_flo(self._file("flow", index))
            if flow.shape[:2] != shape:
                raise InputError(f"{self._file('flow', index)}: size {flow.shape[1]}x"
                                 f"{flow.shape[0]}, expected {self.width}x{self.height}")
        if index in self._present["path"]:
            mean, annotators = self._path(index)
        timestamp = float(index)
        pose = None
        if self.poses is not None:
            timestamp, pose = float(self.timestamps[index]), self.poses[index]
        frame = Frame(rgb=rgb, depth=depth, intrinsics=self.intrinsics, timestamp=timestamp,
                      pose=pose, camera_height_m=self.meta.get("camera_height_m"),
                      camera_pitch_deg=self.meta.get("camera_pitch_deg"),
                      name=f"{self.name}/{frame_name(index, 'png')[:-4]}")
        return Sample(frame, label, scene, instance, flow, valid, mean, annotators,
                      self.name, index)

    def _file(self, sub: str, index: int) -> Path:
        return frame_file(self.dir, sub, index)

    def _image(self, sub: str, index: int, dtype, channels: int,
               shape: tuple[int, int]) -> np.ndarray:
        path = self._file(sub, index)
        image = _read_png(path, dtype, channels)
        if image.shape[:2] != shape:
            raise InputError(f"{path}: size {image.shape[1]}x{image.shape[0]}, meta.json says "
                             f"{shape[1]}x{shape[0]}")
        return image

    def _path(self, index: int) -> tuple[np.ndarray, list[np.ndarray] | None]:
        path = self._file("path", index)
        data = _read_json(path)

        def points(value, what: str) -> np.ndarray:
            try:
                arr = np.asarray(value, np.float64)
            except (TypeError, ValueError):
                arr = np.empty((0,))
            if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) == 0 or not np.isfinite(arr).all():
                raise InputError(f"{path}: {what} must be a non-empty list of [row, col]")
            return arr

        if "mean" not in data:
            raise InputError(f"{path}: missing key 'mean'")
        mean = points(data["mean"], "mean")
        annotators = data.get("annotators")
        if annotators is not None:
            annotators = [points(a, f"annotators[{k}]") for k, a in enumerate(annotators)]
        return mean, annotators


class SmallObsDataset:
    """A ``smallobstacle-v1`` dataset at ``root``: ``.sequences``, iteration over samples.

    Raises :class:`InputError` for a missing or malformed ``meta.json`` or a wrong format
    string; file-level problems raise :class:`InputError` naming the file when read.
    """

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputError(f"{self.root}: no such dataset folder")
        meta_path = self.root / "meta.json"
        if not meta_path.exists():
            raise InputError(f"{meta_path}: missing (not a {FORMAT} dataset)")
        self.meta = _read_json(meta_path)
        _check_meta(self.meta, meta_path)
        names = self.meta.get("sequences")
        if names is None:  # not listed: every sub-folder with an rgb/ folder
            names = sorted(p.name for p in self.root.iterdir() if (p / "rgb").is_dir())
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise InputError(f"{meta_path}: 'sequences' must be a list of folder names")
        self.sequences = [Sequence(self.root, n, self.meta) for n in names]
        self.notes: list[str] = []
        for seq in self.sequences:
            extra = self._indices_after(seq)
            if extra:
                self.notes.append(f"{seq.name}: frames from {seq.num_frames} on are ignored "
                                  f"(frame {seq.num_frames} is incomplete)")
        if not any(s.has("instance") for s in self.sequences):
            self.notes.append("no instance/: obstacle instances are the 8-connected "
                              "components of label == 1")

    @staticmethod
    def _indices_after(seq: Sequence) -> bool:
        names = os.listdir(seq.dir / "label") if (seq.dir / "label").is_dir() else []
        return any(m and int(m.group(1)) >= seq.num_frames for m in map(_FRAME_NAME.match, names))

    def __len__(self) -> int:
        return sum(len(s) for s in self.sequences)

    def __iter__(self) -> Iterator[Sample]:
        for seq in self.sequences:
            yield from seq

    def unavailable_metrics(self) -> dict[str, str]:
        """``{metric: reason}`` for each metric of :data:`METRICS` these files cannot support."""
        missing: dict[str, str] = {}
        if not any(s.has("scene") for s in self.sequences):
            missing["miou1"] = "no scene/ files (stage-1 scene classes)"
        elif not all(s.meta.get("scene_classes") for s in self.sequences if s.has("scene")):
            missing["miou1"] = "meta.json has no scene_classes for the scene/ files"
        if not any(s.has("path") for s in self.sequences):
            missing["hausdorff"] = "no path/ files (ground-truth walking route)"
        if not any(s.has("flow") for s in self.sequences):
            missing["temporal_consistency"] = "no flow/ files (ground-truth optical flow)"
        return missing

    def available_metrics(self) -> list[str]:
        """The metrics of :data:`METRICS` that these files support."""
        missing = self.unavailable_metrics()
        return [m for m in METRICS if m not in missing]
