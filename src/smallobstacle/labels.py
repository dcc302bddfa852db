"""Class lists and mappings (paper Sec. 4.1, "Training scheme").

Stage 1 predicts *scene classes*; stage 2 predicts road / obstacle / others inside
the road ROI. 255 is "ignore" everywhere (not counted by losses or mIoU).

* Indoor (SUN RGB-D's 37 classes, merged like NYUDv2's structure classes): floor,
  wall, window and ceiling are kept; classes adjacent to them at a similar depth are
  merged into them (floor_mat → floor, blinds → window, as the paper says, and by
  the same rule door/picture/whiteboard → wall, curtain → window); the rest are
  furniture (large, not easily moved) or objects (small, easily carried).
* Outdoor (Cityscapes): the dataset's own categories, flat … vehicle; void → ignore.

Obstacle instances of a stage-2 label map (:func:`obstacle_instances`: the dataset's
instance map renumbered, or the 8-connected components of ``label == OBSTACLE``) are
defined here once, for the dataset reader and the metrics alike.
"""

from __future__ import annotations

import cv2
import numpy as np

from smallobstacle.frame import InputError

IGNORE = 255
# A training cache's stage-1 maps: known not road, scene class unknown (a dataset class
# the model lacks that the dataset does not call road, e.g. NOT_ROAD_CLASS).
NOT_ROAD = 254
# The extra scene class of geometry-labelled datasets (``smallobstacle label``): readings
# standing above the floor, whose class geometry cannot tell.
NOT_ROAD_CLASS = "not road"

# Stage 2 (Eq. 4): C = {road, obstacle, others}, and the dataset format's label/ PNGs.
STAGE2_CLASSES: tuple[str, ...] = ("road", "obstacle", "others")
ROAD, OBSTACLE, OTHERS = 0, 1, 2

INDOOR_SCENE_CLASSES: tuple[str, ...] = ("floor", "wall", "window", "ceiling", "furniture",
                                         "objects")
INDOOR_ROAD_CLASSES: tuple[str, ...] = ("floor",)

OUTDOOR_SCENE_CLASSES: tuple[str, ...] = ("flat", "construction", "object", "nature", "sky",
                                          "human", "vehicle")
OUTDOOR_ROAD_CLASSES: tuple[str, ...] = ("flat",)

# One stage 1 for a robot that goes indoors and out: the two lists side by side (13 classes;
# a dataset's own ids are mapped to these by name, :func:`scene_lut`).
BOTH_SCENE_CLASSES: tuple[str, ...] = (*INDOOR_SCENE_CLASSES, *OUTDOOR_SCENE_CLASSES)

SCENE_CLASSES = {"indoor": INDOOR_SCENE_CLASSES, "outdoor": OUTDOOR_SCENE_CLASSES,
                 "both": BOTH_SCENE_CLASSES}
ROAD_SCENE_CLASSES = {"indoor": INDOOR_ROAD_CLASSES, "outdoor": OUTDOOR_ROAD_CLASSES,
                      "both": (*INDOOR_ROAD_CLASSES, *OUTDOOR_ROAD_CLASSES)}

# SUN RGB-D toolbox seg37list, label ids 1..37 (0 = unlabelled).
SUNRGBD_37: tuple[str, ...] = (
    "wall", "floor", "cabinet", "bed", "chair", "sofa", "table", "door", "window",
    "bookshelf", "picture", "counter", "blinds", "desk", "shelves", "curtain", "dresser",
    "pillow", "mirror", "floor_mat", "clothes", "ceiling", "books", "fridge", "tv", "paper",
    "towel", "shower_curtain", "box", "whiteboard", "person", "night_stand", "toilet", "sink",
    "lamp", "bathtub", "bag",
)

_SUNRGBD_TO_SCENE: dict[str, str] = {
    "floor": "floor", "floor_mat": "floor",
    "wall": "wall", "door": "wall", "picture": "wall", "whiteboard": "wall",
    "window": "window", "blinds": "window", "curtain": "window",
    "ceiling": "ceiling",
    **{c: "furniture" for c in ("cabinet", "bed", "chair", "sofa", "table", "bookshelf",
                                "counter", "desk", "shelves", "dresser", "fridge",
                                "shower_curtain", "night_stand", "toilet", "sink",
                                "bathtub")},
    **{c: "objects" for c in ("pillow", "mirror", "clothes", "books", "tv", "paper", "towel",
                              "box", "person", "lamp", "bag")},
}


def sunrgbd_to_scene_lut() -> np.ndarray:
    """``(256,)`` uint8 lookup: SUN RGB-D label id (0 = unlabelled, 1..37) → indoor scene id."""
    lut = np.full(256, IGNORE, np.uint8)
    for i, name in enumerate(SUNRGBD_37, start=1):
        lut[i] = INDOOR_SCENE_CLASSES.index(_SUNRGBD_TO_SCENE[name])
    return lut


def scene_lut(data_classes: tuple[str, ...] | list[str],
              model_classes: tuple[str, ...] | list[str],
              data_road_classes: tuple[str, ...] | list[str] | None = None) -> np.ndarray:
    """``(256,)`` uint8 lookup from a dataset's scene ids (its ``scene_classes``) to a
    model's, by class name; ids whose name the model lacks, and 255, map to :data:`IGNORE`,
    except that where the dataset names its road classes (``data_road_classes``), a class
    the model lacks and the dataset does not call road maps to :data:`NOT_ROAD`."""
    lut = np.full(256, IGNORE, np.uint8)
    model = list(model_classes)
    for i, name in enumerate(data_classes):
        if name in model:
            lut[i] = model.index(name)
        elif data_road_classes is not None and name not in data_road_classes:
            lut[i] = NOT_ROAD
    return lut


def road_class_ids(scene_classes: tuple[str, ...] | list[str],
                   road_classes: tuple[str, ...] | list[str]) -> list[int]:
    """Indices of ``road_classes`` in ``scene_classes``; raises ValueError if one is absent."""
    return [list(scene_classes).index(c) for c in road_classes]


def obstacle_instances(label_or_mask: np.ndarray,
                       instance: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """GT obstacle instances: ``(int32 (H, W) ids, n)``, ids ``1..n``, ``0`` = no obstacle.

    Without ``instance``: the 8-connected components of ``label_or_mask == OBSTACLE``
    (a stage-2 label map, or a 0/1 or bool obstacle mask). With ``instance`` (the
    dataset's 16-bit map, 0 = none): its nonzero ids, renumbered ``1..n`` in
    increasing order.
    """
    if instance is not None:
        instance = np.asarray(instance)
        if instance.ndim != 2:
            raise InputError(f"instance map must be 2-D, got shape {instance.shape}")
        ids, inverse = np.unique(instance, return_inverse=True)
        offset = 1 if ids[0] != 0 else 0  # keep id 0 = none
        return (inverse.reshape(instance.shape) + offset).astype(np.int32), int(
            len(ids) - 1 + offset)
    mask = np.asarray(label_or_mask)
    if mask.ndim != 2:
        raise InputError(f"label map must be 2-D, got shape {mask.shape}")
    n, ids = cv2.connectedComponents((mask == OBSTACLE).astype(np.uint8), connectivity=8,
                                     ltype=cv2.CV_32S)
    return ids, int(n - 1)
