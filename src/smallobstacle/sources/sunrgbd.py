"""SUN RGB-D (Song, Lichtenberg & Xiao, CVPR 2015) as a :class:`FrameSource` (paper Sec. 4.1).

The release layout (``SUNRGBD.zip``), one folder per image, found anywhere below the root
(``ROOT/SUNRGBD/`` when that exists, else ``ROOT``) as a folder holding ``intrinsics.txt``
and ``image/``::

    SUNRGBD/kv1/NYUdata/NYU0001/
        image/NYU0001.jpg       colour
        depth/NYU0001.png       16-bit depth, 3-bit circular shift, mm (:func:`sunrgbd_depth`)
        depth_bfx/NYU0001.png   the same, holes filled (``depth_folder="depth_bfx"``)
        intrinsics.txt          3x3 camera matrix, row-major, 3 lines
        label/label.png         37-class ids, 0 = unlabelled (converted; or label/label.npy)

Split (``split="train"`` = the 5285 trainval images, ``"test"`` = the 5050 test images):
``ROOT/{split}.txt`` if present (one image folder per line, relative to the image root or a
toolbox path such as ``/n/fs/sun3d/data/SUNRGBD/kv1/NYUdata/NYU0001``; an optional second
column names the folder's label PNG relative to ``ROOT``), else the toolbox's
``allsplit.mat`` (``alltrain`` / ``alltest``, at ``ROOT/allsplit.mat`` or
``ROOT/SUNRGBDtoolbox/traintestSUNRGBD/allsplit.mat``). Without a split: every image folder.

37-class labels, per folder, the first that exists: the split file's second column;
``label/label.png`` (uint8 or uint16) or ``label/label.npy`` in the folder (where the common
RGB-D segmentation preparations write them); the toolbox's ``Metadata/SUNRGBD2Dseg.mat``
(MATLAB v7.3, read with h5py when it is installed) matched to folders through
``Metadata/SUNRGBDMeta.mat``. The per-folder ``seg.mat`` (full vocabulary) is not read.

Each frame: ``rgb``, ``depth`` (metres, 0 = no reading), intrinsics from ``intrinsics.txt``,
mounting unknown (``None``); ``extras``: ``scene`` (the 6 indoor classes via
:func:`smallobstacle.labels.sunrgbd_to_scene_lut`, 255 unlabelled), ``label`` (stage 2 from
the floor by the Eq. 3 rule, :func:`smallobstacle.roi.stage2_label`), ``source_label37``,
``sequence`` (the folder: every image is its own sequence) and ``prev_rgb`` /
``prev_depth`` = ``None`` (no previous frame).
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import islice
from pathlib import Path

import cv2
import numpy as np

from smallobstacle.frame import CameraIntrinsics, Frame, InputError, depth_from_mm
from smallobstacle.labels import (
    IGNORE,
    INDOOR_ROAD_CLASSES,
    INDOOR_SCENE_CLASSES,
    road_class_ids,
    sunrgbd_to_scene_lut,
)
from smallobstacle.roi import stage2_label

log = logging.getLogger(__name__)

SPLITS = ("train", "test")
DEPTH_FOLDERS = ("depth", "depth_bfx")
_ALLSPLIT_KEYS = {"train": "alltrain", "test": "alltest"}


class _Skip(Exception):
    """A frame that cannot be read: skipped and counted under ``reason``."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(reason)
        self.reason, self.detail = reason, detail


MAX_DEPTH_M = 8.0  # the toolbox's read3dPoints.m sets every reading beyond 8 m to 8 m


def sunrgbd_depth(raw: np.ndarray, max_depth_m: float | None = MAX_DEPTH_M) -> np.ndarray:
    """A SUN RGB-D depth PNG ``(H, W)`` uint16 → float32 metres (0 = no reading): undo the
    toolbox's 3-bit circular shift, ``d = (raw >> 3) | (raw << 13)`` in uint16, millimetres,
    and clip at ``max_depth_m`` as the toolbox does (readings beyond it become it; None
    keeps them)."""
    raw = np.asarray(raw, np.uint16)
    depth = depth_from_mm((raw >> np.uint16(3)) | (raw << np.uint16(13)))
    return depth if max_depth_m is None else np.minimum(depth, np.float32(max_depth_m))


def read_intrinsics(path: Path) -> CameraIntrinsics:
    """``intrinsics.txt``: the 3x3 camera matrix, row-major → :class:`CameraIntrinsics`."""
    try:
        k = np.loadtxt(path, dtype=np.float64)
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: cannot read a 3x3 matrix ({e})") from None
    if k.shape != (3, 3):
        raise InputError(f"{path}: expected a 3x3 matrix, got shape {k.shape}")
    return CameraIntrinsics(k[0, 0], k[1, 1], k[0, 2], k[1, 2])


def folder_key(path: str) -> str:
    """An image folder's name relative to the ``SUNRGBD`` folder: ``kv1/NYUdata/NYU0001`` from
    ``/n/fs/sun3d/data/SUNRGBD/kv1/NYUdata/NYU0001/`` (as the toolbox writes them) or from
    ``SUNRGBD/kv1/NYUdata/NYU0001``; a path without a ``SUNRGBD`` part is kept as it is."""
    parts = [p for p in str(path).replace("\\", "/").split("/") if p]
    if "SUNRGBD" in parts:
        parts = parts[parts.index("SUNRGBD") + 1:]
    return "/".join(parts)


def _strings(value) -> list[str]:
    """A MATLAB cell array of char as scipy reads it (``squeeze_me=True``) → list of str."""
    return [str(v) for v in np.atleast_1d(value).ravel()]


def read_allsplit(path: Path, split: str) -> list[str]:
    """Folder keys of ``split`` from the toolbox's ``allsplit.mat`` (``alltrain`` / ``alltest``)."""
    from scipy.io import loadmat

    key = _ALLSPLIT_KEYS[split]
    try:
        mat = loadmat(path, squeeze_me=True, variable_names=[key])
    except (OSError, ValueError, NotImplementedError) as e:
        raise InputError(f"{path}: cannot read ({e})") from None
    if key not in mat:
        raise InputError(f"{path}: no {key!r} cell array")
    return [folder_key(s) for s in _strings(mat[key])]


def read_split_file(path: Path) -> list[tuple[str, str | None]]:
    """``(folder key, label path or None)`` per line of a split file (``#`` comments)."""
    entries = []
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        if len(fields) > 2:
            raise InputError(f"{path}:{n}: expected 'FOLDER [LABEL]', got {line.strip()!r}")
        entries.append((folder_key(fields[0]), fields[1] if len(fields) == 2 else None))
    return entries


class ToolboxLabels:
    """The 37-class labels of the toolbox's ``SUNRGBD2Dseg.mat`` (MATLAB v7.3 = HDF5, read
    with h5py) by folder key; the order is ``SUNRGBDMeta.mat``'s (``sequenceName`` or
    ``rgbpath`` of each entry, read with scipy)."""

    def __init__(self, seg_path: Path, meta_path: Path) -> None:
        try:
            import h5py  # noqa: F401  (optional: checked here, used in read)
        except ImportError:
            raise InputError(f"{seg_path}: reading SUNRGBD2Dseg.mat (MATLAB v7.3) needs h5py "
                             "(pip install h5py), or convert the labels to label/label.png "
                             "in each image folder") from None
        if not meta_path.is_file():
            raise InputError(f"{meta_path}: missing (needed to match SUNRGBD2Dseg.mat's "
                             "labels to image folders)")
        from scipy.io import loadmat

        try:
            meta = loadmat(meta_path, squeeze_me=True, struct_as_record=False,
                           variable_names=["SUNRGBDMeta"])["SUNRGBDMeta"]
        except (OSError, ValueError, KeyError, NotImplementedError) as e:
            raise InputError(f"{meta_path}: cannot read SUNRGBDMeta ({e})") from None
        keys = []
        for entry in np.atleast_1d(meta):
            name = getattr(entry, "sequenceName", None)
            if not isinstance(name, str) or not name:
                rgbpath = str(getattr(entry, "rgbpath", ""))
                name = rgbpath.rsplit("/", 2)[0]  # drop image/NAME.jpg
            keys.append(folder_key(name))
        self.path = seg_path
        self.index = {key: i for i, key in enumerate(keys)}
        self._file = None
        self._refs = None
        self._open()  # checked now, before any frame
        if len(self._refs) != len(self.index):
            n = len(self._refs)
            self.close()
            raise InputError(f"{seg_path}: {n} labels but {meta_path.name} has "
                             f"{len(self.index)} entries")

    def _open(self) -> None:
        import h5py

        if self._file is None:
            try:
                self._file = h5py.File(self.path, "r")
                self._refs = np.asarray(self._file["SUNRGBD2Dseg"]["seglabel"]).ravel()
            except (OSError, KeyError) as e:
                self.close()
                raise InputError(f"{self.path}: no SUNRGBD2Dseg.seglabel ({e})") from None

    def __contains__(self, key: str) -> bool:
        return key in self.index

    def read(self, key: str) -> np.ndarray:
        """``(H, W)`` 37-class ids of the folder ``key`` (MATLAB stores them transposed)."""
        self._open()
        try:
            return np.asarray(self._file[self._refs[self.index[key]]]).T
        except (OSError, KeyError, ValueError) as e:
            raise _Skip("unreadable label", f"{self.path}: {e}") from None

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
        self._file, self._refs = None, None


@dataclass
class _Entry:
    key: str          # folder name relative to the SUNRGBD folder
    folder: Path
    label: Path | None = None  # an explicit label file (split file's second column)


def _find_one(folder: Path, patterns: tuple[str, ...]) -> Path | None:
    for pattern in patterns:
        found = sorted(folder.glob(pattern))
        if found:
            return found[0]
    return None


class SunRGBD:
    """The SUN RGB-D release as a :class:`~smallobstacle.sources.base.FrameSource`.

    Args:
        root: the folder holding ``SUNRGBD/`` (and optionally ``SUNRGBDtoolbox/``), or the
            ``SUNRGBD`` folder itself.
        split: ``"train"`` (5285 trainval), ``"test"`` (5050) or ``None`` (every folder).
        depth_folder: ``"depth"`` (the sensor's reading, holes = 0) or ``"depth_bfx"``.
        size: ``(height, width)`` to resize every frame to (intrinsics scaled), or ``None``.
        limit: at most this many frames per pass.

    Frames come in sorted folder order; a frame that cannot be read is skipped with a
    warning and counted in :attr:`skipped` by reason (reset at each pass).
    """

    scene_classes: tuple[str, ...] = INDOOR_SCENE_CLASSES
    road_scene_classes: tuple[str, ...] = INDOOR_ROAD_CLASSES

    def __init__(self, root: str | Path, split: str | None = None, *,
                 depth_folder: str = "depth", size: tuple[int, int] | None = None,
                 limit: int | None = None, name: str | None = None) -> None:
        root = Path(root)
        if not root.is_dir():
            raise InputError(f"SUN RGB-D: {root}: no such folder")
        if split is not None and split not in SPLITS:
            raise InputError(f"SUN RGB-D: unknown split {split!r} (expected one of "
                             f"{', '.join(SPLITS)})")
        if depth_folder not in DEPTH_FOLDERS:
            raise InputError(f"SUN RGB-D: depth_folder must be one of {', '.join(DEPTH_FOLDERS)}"
                             f", got {depth_folder!r}")
        self.root, self.split, self.depth_folder = root, split, depth_folder
        self.size, self.limit = size, limit
        self.name = name or f"sunrgbd:{root}" + (f":{split}" if split else "")
        self.image_root = root / "SUNRGBD" if (root / "SUNRGBD").is_dir() else root
        self.entries = self._entries()
        if not self.entries:
            raise InputError(f"SUN RGB-D: {self.image_root}: no image folders (folders with "
                             "intrinsics.txt and image/)")
        self.toolbox = self._toolbox()
        labelled = sum(self._has_label(e) for e in self.entries)
        if 0 < labelled < len(self.entries):
            log.warning("%s: %d of %d image folders have no 37-class label and are skipped",
                        self.name, len(self.entries) - labelled, len(self.entries))
        self.labelled = labelled > 0
        self.ground_truth = frozenset(("label", "scene") if self.labelled else ())
        self.skipped: Counter[str] = Counter()
        self._lut = sunrgbd_to_scene_lut()
        self._road_ids = road_class_ids(self.scene_classes, self.road_scene_classes)

    @classmethod
    def from_spec(cls, spec: str, limit: int | None = None) -> SunRGBD:
        """``sunrgbd:PATH[:train|test]``."""
        body = spec.removeprefix("sunrgbd:")
        path, _, last = body.rpartition(":")
        path, split = (path, last) if path and last in SPLITS else (body, None)
        if not path:
            raise InputError(f"source {spec!r}: expected sunrgbd:PATH[:train|test]")
        return cls(path, split, limit=limit, name=spec)

    # -- layout ----------------------------------------------------------------------
    def _split_file(self) -> Path | None:
        return self.root / f"{self.split}.txt" if self.split else None

    def _allsplit(self) -> Path | None:
        for path in (self.root / "allsplit.mat",
                     self.root / "SUNRGBDtoolbox" / "traintestSUNRGBD" / "allsplit.mat"):
            if path.is_file():
                return path
        return None

    def _entries(self) -> list[_Entry]:
        if self.split is None:
            folders = sorted(p.parent for p in self.image_root.rglob("intrinsics.txt")
                             if (p.parent / "image").is_dir())
            return [_Entry(f.relative_to(self.image_root).as_posix(), f) for f in folders]
        split_file, allsplit = self._split_file(), self._allsplit()
        if split_file.is_file():
            listed = read_split_file(split_file)
            where = split_file
        elif allsplit is not None:
            listed, where = [(k, None) for k in read_allsplit(allsplit, self.split)], allsplit
        else:
            raise InputError(f"SUN RGB-D: no split {self.split!r}: neither {split_file} nor "
                             f"{self.root / 'SUNRGBDtoolbox/traintestSUNRGBD/allsplit.mat'}")
        entries = [_Entry(key, self.image_root / key,
                          self.root / label if label else None) for key, label in listed]
        missing = [e for e in entries if not (e.folder / "intrinsics.txt").is_file()]
        if missing:
            raise InputError(f"SUN RGB-D: {len(missing)} of {len(entries)} folders listed in "
                             f"{where} are missing, e.g. {missing[0].folder / 'intrinsics.txt'}")
        return sorted(entries, key=lambda e: e.key)

    def _toolbox(self) -> ToolboxLabels | None:
        for meta_dir in (self.root / "SUNRGBDtoolbox" / "Metadata", self.root):
            seg = meta_dir / "SUNRGBD2Dseg.mat"
            if seg.is_file():
                if all(self._own_label(e) for e in self.entries):
                    return None  # converted labels everywhere: the .mat is not needed
                return ToolboxLabels(seg, meta_dir / "SUNRGBDMeta.mat")
        return None

    @staticmethod
    def _own_label(entry: _Entry) -> Path | None:
        if entry.label is not None:
            return entry.label
        for name in ("label.png", "label.npy"):
            if (entry.folder / "label" / name).is_file():
                return entry.folder / "label" / name
        return None

    def _has_label(self, entry: _Entry) -> bool:
        return self._own_label(entry) is not None or (
            self.toolbox is not None and entry.key in self.toolbox)

    # -- reading ---------------------------------------------------------------------
    def __len__(self) -> int:
        n = len(self.entries)
        return n if self.limit is None else min(n, self.limit)

    def __iter__(self) -> Iterator[Frame]:
        self.skipped = Counter()
        try:
            yield from islice(self._frames(), self.limit)
        finally:
            if self.toolbox is not None:
                self.toolbox.close()

    def _skip(self, entry: _Entry, reason: str, detail: str = "") -> None:
        self.skipped[reason] += 1
        log.warning("%s: skipped %s: %s%s", self.name, entry.key, reason,
                    f" ({detail})" if detail else "")

    def _frames(self) -> Iterator[Frame]:
        for entry in self.entries:
            try:
                frame = self._read(entry)
            except _Skip as s:
                self._skip(entry, s.reason, s.detail)
                continue
            except InputError as e:  # what Frame refuses
                self._skip(entry, "invalid frame", str(e))
                continue
            yield frame

    def _label37(self, entry: _Entry, shape: tuple[int, int]) -> np.ndarray:
        """The folder's ``(H, W)`` uint8 37-class ids (0 unlabelled; ids above 37 become
        255 through the scene LUT)."""
        path = self._own_label(entry)
        if path is None:
            if self.toolbox is None or entry.key not in self.toolbox:
                raise _Skip("missing label")
            label, where = self.toolbox.read(entry.key), f"{self.toolbox.path} {entry.key}"
        elif not path.is_file():
            raise _Skip("missing label", str(path))
        elif path.suffix == ".npy":
            try:
                label, where = np.load(path, allow_pickle=False), str(path)
            except (OSError, ValueError) as e:
                raise _Skip("unreadable label", f"{path}: {e}") from None
        else:
            label, where = cv2.imread(str(path), cv2.IMREAD_UNCHANGED), str(path)
            if label is None:
                raise _Skip("unreadable label", str(path))
        if np.issubdtype(label.dtype, np.floating):  # MATLAB's doubles
            if not np.isfinite(label).all() or (label != np.round(label)).any():
                raise _Skip("bad label", f"{where}: not integer ids")
            label = label.astype(np.int64)
        if label.shape != shape or not np.issubdtype(label.dtype, np.integer):
            raise _Skip("bad label", f"{where}: {label.dtype} {label.shape}, image {shape}")
        return np.clip(label, 0, 255).astype(np.uint8)

    def _read(self, entry: _Entry) -> Frame:
        image = _find_one(entry.folder, ("image/*.jpg", "image/*.png"))
        depth_png = _find_one(entry.folder, (f"{self.depth_folder}/*.png",))
        if image is None:
            raise _Skip("missing image", str(entry.folder / "image"))
        if depth_png is None:
            raise _Skip("missing depth", str(entry.folder / self.depth_folder))
        bgr = cv2.imread(str(image), cv2.IMREAD_COLOR)
        if bgr is None:
            raise _Skip("unreadable image", str(image))
        raw = cv2.imread(str(depth_png), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
            raise _Skip("unreadable depth", f"{depth_png}: expected a 16-bit PNG")
        try:
            intrinsics = read_intrinsics(entry.folder / "intrinsics.txt")
        except InputError as e:
            raise _Skip("bad intrinsics", str(e)) from None
        rgb, depth = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), sunrgbd_depth(raw)
        if rgb.shape[:2] != depth.shape:
            raise _Skip("size mismatch", f"image {rgb.shape[:2]}, depth {depth.shape}")
        label37 = self._label37(entry, depth.shape) if self.labelled else None
        if self.size is not None and rgb.shape[:2] != tuple(self.size):
            h, w = self.size
            intrinsics = intrinsics.scaled(w / rgb.shape[1], h / rgb.shape[0])
            rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_LINEAR)
            depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
            if label37 is not None:
                label37 = cv2.resize(label37, (w, h), interpolation=cv2.INTER_NEAREST)
        extras = {"sequence": entry.key, "prev_rgb": None, "prev_depth": None}
        if label37 is not None:
            scene = self._lut[label37]
            road = np.isin(scene, self._road_ids)
            extras.update(scene=scene, label=stage2_label(road, surface=scene != IGNORE),
                          source_label37=label37)
        return Frame(rgb, depth, intrinsics, name=entry.key, extras=extras)
