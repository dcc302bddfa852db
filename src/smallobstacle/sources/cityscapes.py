"""Cityscapes (Cordts et al., CVPR 2016) as a :class:`FrameSource` (paper Sec. 4.1, outdoor).

The release layout, one file per annotated frame ``STEM = {city}_{seq:06d}_{frame:06d}``::

    leftImg8bit/{split}/{city}/STEM_leftImg8bit.png       colour (8-bit RGB PNG)
    disparity/{split}/{city}/STEM_disparity.png           uint16: d = (p - 1) / 256 px, p = 0 none
    camera/{split}/{city}/STEM_camera.json                {"extrinsic": {baseline, pitch, roll,
                                                           yaw, x, y, z}, "intrinsic": {fx, fy,
                                                           u0, v0}} (metres, radians, pixels)
    gtFine/{split}/{city}/STEM_gtFine_labelIds.png         label ids of cityscapesscripts' table
    leftImg8bit_sequence/{split}/{city}/... frame - 1 ...  optional: the previous frame
    disparity_sequence/{split}/{city}/... frame - 1 ...    optional: its disparity

Depth (:func:`disparity_to_depth`): ``z = baseline · fx / d`` with ``d = (p − 1) / 256``;
``p = 0`` (no match) and ``p = 1`` (``d = 0``, infinitely far) are "no reading" (0).
Mounting from ``extrinsic``: it places the camera in the vehicle frame of ISO 8855 (origin on
the ground below the rear axle, x forward, y left, z up; cityscapesScripts' csCalibration),
so ``z`` is the camera's height above the ground and ``pitch`` (rad) a rotation about the
left-pointing y axis, positive when the camera looks down (the horizon row is
``v0 − fy · tan(pitch)``, above the centre for a positive pitch): ``camera_height_m = z``,
``camera_pitch_deg = degrees(pitch)``. Roll and yaw (a degree or less) are dropped.

Labels: the label ids map to the categories of ``cityscapesscripts.helpers.labels`` (flat 1 …
vehicle 7 = :data:`~smallobstacle.labels.OUTDOOR_SCENE_CLASSES` ``[catId − 1]``; void 0 →
255) for ``extras["scene"]``; ``extras["label"]`` (stage 2) takes the ``road_labels`` pixels
as road — by default the whole flat category (road, sidewalk, parking, rail track) as
:data:`~smallobstacle.labels.OUTDOOR_ROAD_CLASSES` says — and the Eq. 3 rule
(:func:`smallobstacle.roi.stage2_label`); the void labels that say nothing about what is
there (:data:`UNKNOWN_LABELS`) are 255 inside the road contour, the void ``static`` and
``dynamic`` objects are obstacles there. The test split's public labels are placeholders, so
``test`` frames carry no ground truth.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import islice
from pathlib import Path

import cv2
import numpy as np

from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.labels import IGNORE, OUTDOOR_ROAD_CLASSES, OUTDOOR_SCENE_CLASSES
from smallobstacle.roi import stage2_label

log = logging.getLogger(__name__)

SPLITS = ("train", "val", "test")
LABELLED_SPLITS = ("train", "val")
FPS = 17.0  # the sequences' frame rate
# Void labels that name no surface: inside the road contour they are ignored, not obstacle.
UNKNOWN_LABELS = ("unlabeled", "ego vehicle", "rectification border", "out of roi", "ground")
_STEM = re.compile(r"^(?P<city>.+)_(?P<seq>\d{6})_(?P<frame>\d{6})_leftImg8bit\.png$")


def _label_table():
    from cityscapesscripts.helpers.labels import labels

    return [label for label in labels if 0 <= label.id < 256]


def cityscapes_to_scene_lut() -> np.ndarray:
    """``(256,)`` uint8 lookup: Cityscapes label id → outdoor scene id (its category: catId
    1..7 → 0..6 in :data:`OUTDOOR_SCENE_CLASSES`), 255 for void and unknown ids."""
    lut = np.full(256, IGNORE, np.uint8)
    for label in _label_table():
        if label.categoryId > 0:
            lut[label.id] = OUTDOOR_SCENE_CLASSES.index(label.category)
    return lut


def cityscapes_label_ids(names: tuple[str, ...] | list[str]) -> list[int]:
    """Label ids of Cityscapes label names or category names (``"flat"`` = road, sidewalk,
    parking, rail track); raises :class:`InputError` for a name that is neither."""
    table = _label_table()
    ids = []
    for name in names:
        found = [lab.id for lab in table if name in (lab.name, lab.category)]
        if not found:
            raise InputError(f"Cityscapes: {name!r} is neither a label nor a category name")
        ids += found
    return sorted(set(ids))


def disparity_to_depth(p: np.ndarray, baseline: float, fx: float) -> np.ndarray:
    """Cityscapes disparity PNG ``(H, W)`` uint16 → float32 depth in metres (0 = no reading):
    ``d = (p − 1) / 256`` px for ``p > 1``, ``z = baseline · fx / d``."""
    p = np.asarray(p)
    valid = p > 1
    d = (p.astype(np.float64) - 1.0) / 256.0
    z = np.zeros(p.shape, np.float64)
    z[valid] = baseline * fx / d[valid]
    return z.astype(np.float32)


@dataclass(frozen=True)
class CityscapesCamera:
    """One ``camera.json``: intrinsics, stereo baseline (m), mounting height (m) and pitch
    (deg, positive down)."""

    intrinsics: CameraIntrinsics
    baseline_m: float
    height_m: float | None
    pitch_deg: float | None

    @classmethod
    def read(cls, path: Path) -> CityscapesCamera:
        try:
            cam = json.loads(path.read_text())
            ext, intr = cam["extrinsic"], cam["intrinsic"]
            intrinsics = CameraIntrinsics(float(intr["fx"]), float(intr["fy"]),
                                          float(intr["u0"]), float(intr["v0"]))
            baseline = float(ext["baseline"])
            z, pitch = float(ext.get("z", math.nan)), float(ext.get("pitch", math.nan))
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise InputError(f"{path}: not a Cityscapes camera file ({type(e).__name__}: "
                             f"{e})") from None
        if not baseline > 0:
            raise InputError(f"{path}: extrinsic.baseline must be positive, got {baseline}")
        pitch_deg = math.degrees(pitch) if abs(pitch) < math.pi / 2 else None
        return cls(intrinsics, baseline, z if z > 0 else None, pitch_deg)


class _Skip(Exception):
    """A frame that cannot be read: skipped and counted under ``reason``."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(reason)
        self.reason, self.detail = reason, detail


@dataclass
class _Entry:
    split: str
    city: str
    seq: str
    frame: str

    @property
    def stem(self) -> str:
        return f"{self.city}_{self.seq}_{self.frame}"

    def path(self, root: Path, folder: str, suffix: str, frame: str | None = None) -> Path:
        stem = f"{self.city}_{self.seq}_{frame}" if frame else self.stem
        return root / folder / self.split / self.city / f"{stem}_{suffix}"


class Cityscapes:
    """Cityscapes' annotated frames as a :class:`~smallobstacle.sources.base.FrameSource`.

    Args:
        root: the folder holding ``leftImg8bit/``, ``disparity/``, ``camera/``, ``gtFine/``.
        split: ``"train"``, ``"val"``, ``"test"`` or ``None`` (train and val, those present;
            test only when named, or when it is the only split there).
        road_labels: Cityscapes label or category names that are road for stage 2 (default:
            the category of :data:`OUTDOOR_ROAD_CLASSES`, ``flat``); e.g.
            ``("sidewalk",)`` for a robot that must keep to the pavement.
        annotation: ``"gtFine"`` or ``"gtCoarse"`` (``STEM_{annotation}_labelIds.png``).
        limit: at most this many frames per pass.

    Frames come in sorted (split, city, sequence, frame) order, each its own sequence
    (``{split}/{city}_{seq}``); a frame that cannot be read is skipped with a warning and
    counted in :attr:`skipped` by reason (reset at each pass).
    """

    scene_classes: tuple[str, ...] = OUTDOOR_SCENE_CLASSES
    road_scene_classes: tuple[str, ...] = OUTDOOR_ROAD_CLASSES

    def __init__(self, root: str | Path, split: str | None = None, *,
                 road_labels: tuple[str, ...] | None = None, annotation: str = "gtFine",
                 limit: int | None = None, name: str | None = None) -> None:
        root = Path(root)
        if not root.is_dir():
            raise InputError(f"Cityscapes: {root}: no such folder")
        if split is not None and split not in SPLITS:
            raise InputError(f"Cityscapes: unknown split {split!r} (expected one of "
                             f"{', '.join(SPLITS)})")
        if annotation not in ("gtFine", "gtCoarse"):
            raise InputError(f"Cityscapes: annotation must be gtFine or gtCoarse, got "
                             f"{annotation!r}")
        self.root, self.annotation, self.limit = root, annotation, limit
        self.name = name or f"cityscapes:{root}" + (f":{split}" if split else "")
        images = root / "leftImg8bit"
        if split is None:  # the labelled splits present, else test
            present = [s for s in SPLITS if (images / s).is_dir()]
            self.splits = tuple(s for s in present if s in LABELLED_SPLITS) or tuple(present)
            if not self.splits:
                raise InputError(f"Cityscapes: {images}: no train, val or test folder")
        else:
            self.splits = (split,)
        for s in self.splits:
            for folder in ("leftImg8bit", "disparity", "camera"):
                if not (root / folder / s).is_dir():
                    raise InputError(f"Cityscapes: {root / folder / s}: no such folder")
        self.labelled = all(s in LABELLED_SPLITS and (root / annotation / s).is_dir()
                            for s in self.splits)
        self.ground_truth = frozenset(("label", "scene") if self.labelled else ())
        self.entries = self._entries()
        if not self.entries:
            raise InputError(f"Cityscapes: no *_leftImg8bit.png under {images}/"
                             f"{'|'.join(self.splits)}")
        self.road_labels = tuple(road_labels or OUTDOOR_ROAD_CLASSES)
        self._road_ids = cityscapes_label_ids(self.road_labels)
        self._unknown_ids = cityscapes_label_ids(UNKNOWN_LABELS)
        self._lut = cityscapes_to_scene_lut()
        self.skipped: Counter[str] = Counter()

    @classmethod
    def from_spec(cls, spec: str, limit: int | None = None) -> Cityscapes:
        """``cityscapes:PATH[:train|val|test]``."""
        body = spec.removeprefix("cityscapes:")
        path, _, last = body.rpartition(":")
        path, split = (path, last) if path and last in SPLITS else (body, None)
        if not path:
            raise InputError(f"source {spec!r}: expected cityscapes:PATH[:train|val|test]")
        return cls(path, split, limit=limit, name=spec)

    def _entries(self) -> list[_Entry]:
        entries = []
        for split in self.splits:
            for path in (self.root / "leftImg8bit" / split).glob("*/*_leftImg8bit.png"):
                m = _STEM.match(path.name)
                if m and m["city"] == path.parent.name:
                    entries.append(_Entry(split, m["city"], m["seq"], m["frame"]))
        order = {s: i for i, s in enumerate(SPLITS)}
        return sorted(entries, key=lambda e: (order[e.split], e.city, e.seq, e.frame))

    def __len__(self) -> int:
        n = len(self.entries)
        return n if self.limit is None else min(n, self.limit)

    def __iter__(self) -> Iterator[Frame]:
        self.skipped = Counter()
        return islice(self._frames(), self.limit)

    def _frames(self) -> Iterator[Frame]:
        for entry in self.entries:
            try:
                frame = self._read(entry)
            except (_Skip, InputError) as e:  # InputError: what Frame refuses
                reason, detail = (e.reason, e.detail) if isinstance(e, _Skip) else (
                    "invalid frame", str(e))
                self.skipped[reason] += 1
                log.warning("%s: skipped %s: %s%s", self.name, entry.stem, reason,
                            f" ({detail})" if detail else "")
                continue
            yield frame

    def _image(self, path: Path) -> np.ndarray | None:
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR) if path.is_file() else None
        return None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def _depth(self, path: Path, camera: CityscapesCamera) -> np.ndarray | None:
        p = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
        if p is None or p.dtype != np.uint16 or p.ndim != 2:
            return None
        return disparity_to_depth(p, camera.baseline_m, camera.intrinsics.fx)

    def _read(self, entry: _Entry) -> Frame:
        image = entry.path(self.root, "leftImg8bit", "leftImg8bit.png")
        rgb = self._image(image)
        if rgb is None:
            raise _Skip("unreadable image", str(image))
        cam_path = entry.path(self.root, "camera", "camera.json")
        if not cam_path.is_file():
            raise _Skip("missing camera", str(cam_path))
        try:
            camera = CityscapesCamera.read(cam_path)
        except InputError as e:
            raise _Skip("bad camera", str(e)) from None
        disparity = entry.path(self.root, "disparity", "disparity.png")
        if not disparity.is_file():
            raise _Skip("missing disparity", str(disparity))
        depth = self._depth(disparity, camera)
        if depth is None:
            raise _Skip("unreadable disparity", f"{disparity}: expected a 16-bit PNG")
        if depth.shape != rgb.shape[:2]:
            raise _Skip("size mismatch", f"image {rgb.shape[:2]}, disparity {depth.shape}")
        extras: dict = {"sequence": f"{entry.split}/{entry.city}_{entry.seq}"}
        if self.labelled:
            extras.update(self._labels(entry, rgb.shape[:2]))
        prev = f"{int(entry.frame) - 1:06d}"
        prev_rgb = self._image(entry.path(self.root, "leftImg8bit_sequence",
                                          "leftImg8bit.png", prev))
        prev_depth = self._depth(entry.path(self.root, "disparity_sequence", "disparity.png",
                                            prev), camera)
        if prev_rgb is not None and prev_rgb.shape != rgb.shape:
            prev_rgb = None
        if prev_rgb is None or (prev_depth is not None and prev_depth.shape != depth.shape):
            prev_depth = None
        extras.update(prev_rgb=prev_rgb, prev_depth=prev_depth)
        return Frame(rgb, depth, camera.intrinsics, timestamp=int(entry.frame) / FPS,
                     camera_height_m=camera.height_m, camera_pitch_deg=camera.pitch_deg,
                     name=f"{entry.split}/{entry.city}/{entry.stem}", extras=extras)

    def _labels(self, entry: _Entry, shape: tuple[int, int]) -> dict:
        path = entry.path(self.root, self.annotation, f"{self.annotation}_labelIds.png")
        if not path.is_file():
            raise _Skip("missing label", str(path))
        ids = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if ids is None or ids.ndim != 2 or ids.dtype != np.uint8:
            raise _Skip("unreadable label", f"{path}: expected an 8-bit label-id PNG")
        if ids.shape != shape:
            raise _Skip("size mismatch", f"image {shape}, labels {ids.shape}")
        road = np.isin(ids, self._road_ids)
        label = stage2_label(road, surface=~np.isin(ids, self._unknown_ids))
        return {"scene": self._lut[ids], "label": label, "source_label_ids": ids}
