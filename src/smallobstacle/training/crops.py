"""Stage 2's training samples cut as at run time: the ROI's box from the full frame.

With ``model.stage2.roi_crop: [h, w]`` stage 2 runs on the road ROI's bounding box cut
from the *full-resolution* frame and resized to ``h × w`` (:mod:`smallobstacle.models.crop`),
where a 5 cm obstacle 3 m away is about twice as wide as in the 320×240 frame the main
cache holds. ``train.stage2_crops: true`` (with ``--stage 2``) trains stage 2 on the
same cut-outs: :func:`build_crop_cache` reads every labelled frame once at full
resolution, cuts the box of its *true* ROI (the filled outer contours of the true road,
:func:`smallobstacle.roi.road_roi`, the rule the labels use) widened to the aspect
ratio ``w / h`` (:func:`smallobstacle.models.crop.crop_box`), and stores

============ ===================== ==========================================
file         shape, dtype          contents
============ ===================== ==========================================
rgb          (N, h, w, 3) uint8    colour, bilinear
depth        (N, h, w) float16     metres, nearest, 0 = no reading
hha          (N, h, w, 3) uint8    HHA of the cut depth with the cut's intrinsics
                                   (:func:`smallobstacle.models.crop.crop_intrinsics`) against
                                   the run-time plane rule (tracker over the sequence,
                                   else the mounting, else ``model.hha_mounting``)
label        (N, h, w) uint8       stage 2: road, obstacle, others (outside the ROI
                                   and the box), 255 ignore; nearest
============ ===================== ==========================================

in ``CACHE/crops`` (``cache.json`` records the sources, their data fingerprints, the
crop size and the HHA mounting; a cache whose record differs is rebuilt and says why,
as the main cache). The samples carry no previous frame and no scene labels, so only
stage 2 trains on them, always on the true ROI (``train.predicted_roi_p`` does not apply:
stage 1's predicted ROI is not cut here). Validation on ``--val`` uses the validation
frames' crops the same way (stage 2 on the true ROI's cut-out: ``val_obstacle_iou``
measures stage 2 alone, not comparable with a run validated through stage 1).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np
from tqdm import tqdm

from smallobstacle import labels
from smallobstacle.frame import InputError
from smallobstacle.geometry.hha import DEFAULT_MOUNTING, hha, hha_ground
from smallobstacle.geometry.plane import GroundPlaneTracker
from smallobstacle.models.crop import crop_box, crop_intrinsics, cut
from smallobstacle.roi import road_roi
from smallobstacle.training.data import (  # noqa: F401  (CROPS: the folder's name)
    CROPS,
    MappedCache,
    claim_cache_folder,
    data_fingerprint,
    write_cache,
)

CROP_VERSION = 1
ARRAYS = ("rgb", "depth", "hha", "label")


@dataclass
class CropCache(MappedCache):
    """The arrays of a built crop cache (memory-mapped, read-only) and its record."""

    KEYS: ClassVar[tuple[str, ...]] = ARRAYS

    def __len__(self) -> int:
        return len(self.arrays["label"])

    @property
    def size(self) -> tuple[int, int]:
        """``(h, w)`` of the cut-outs."""
        return tuple(self.arrays["label"].shape[1:3])

    @property
    def anchors(self) -> np.ndarray:
        """Every cut-out is a training sample."""
        return np.arange(len(self))

    def sample(self, i: int) -> dict[str, np.ndarray]:
        """Cut-out ``i``: ``rgb``, ``depth`` (float32 m), ``hha``, ``label`` and an all-ignore
        ``scene`` (stage 1 does not train on crops)."""
        a = self.arrays
        label = np.array(a["label"][i])
        return {"rgb": np.array(a["rgb"][i]), "depth": a["depth"][i].astype(np.float32),
                "hha": np.array(a["hha"][i]), "label": label,
                "scene": np.full(label.shape, labels.IGNORE, np.uint8)}


def build_crop_cache(specs: list[str], root: str | Path, crop_size: tuple[int, int],
                     progress: bool = True,
                     hha_mounting: tuple[float, float] = DEFAULT_MOUNTING) -> CropCache:
    """The crop cache of the sources ``specs`` at ``root`` for cut-outs of ``crop_size =
    (h, w)`` (module docstring); the one already there is reused when its record matches.
    Frames whose true road is empty give no sample."""
    from smallobstacle.sources import open_source

    root = Path(root)
    want = {"version": CROP_VERSION, "kind": "stage2-crops",
            "sources": [str(s) for s in specs], "crop_size": [int(v) for v in crop_size],
            "data": [data_fingerprint(str(s)) for s in specs],
            "hha_mounting": [float(v) for v in hha_mounting]}
    info = claim_cache_folder(root)
    if info is not None:
        changed = [k for k in want if info.get(k) != want[k]]
        if not changed:
            return CropCache.open(root)
        print(f"crop cache {root}: rebuilt ({', '.join(changed)} changed)", file=sys.stderr)
    size = tuple(int(v) for v in crop_size)
    out: dict[str, list[np.ndarray]] = {k: [] for k in ARRAYS}
    empty = 0
    for spec in specs:
        tracker, previous = GroundPlaneTracker(), object()
        for frame in tqdm(open_source(spec), desc=f"crops {Path(str(spec)).name}",
                          unit="frame", disable=not progress, leave=False):
            label = frame.extras.get("label")
            if label is None:
                raise InputError(f"{spec}: frame {frame.name} has no stage-2 label; "
                                 "training needs labelled data")
            if frame.extras.get("sequence", frame.name) != previous:
                tracker.reset()
            previous = frame.extras.get("sequence", frame.name)
            depth = np.nan_to_num(frame.depth)
            plane, _ = hha_ground(depth, frame.intrinsics, tracker,
                                  (frame.camera_height_m, frame.camera_pitch_deg),
                                  hha_mounting)
            box = crop_box(road_roi(label == labels.ROAD), size)
            if box is None:
                empty += 1
                continue
            cut_depth = cut(depth, box, size)
            out["rgb"].append(cut(frame.rgb, box, size, cv2.INTER_LINEAR))
            out["depth"].append(cut_depth.astype(np.float16))
            out["hha"].append(hha(cut_depth, crop_intrinsics(frame.intrinsics, box, size),
                                  plane))
            out["label"].append(cut(label, box, size))
    if not out["label"]:
        raise InputError(f"no frame of {', '.join(map(str, specs))} has a road to cut")
    frames = len(out["label"])
    write_cache(root, ((key, np.stack(out.pop(key))) for key in ARRAYS),
                {**want, "frames": frames, "no_road": empty})
    return CropCache.open(root)
