"""How much of the true floor just ahead each model calls road, read and unread by the depth
sensor: the bottom fifth of every sixth frame of a labelled split, each frame on its own
(no propagation), onnxruntime.

    python docs/scripts/near-band-recall.py data/shift-eval shipped runs/adapt/shift.safetensors

Prints, per model, the share of true-road pixels of the band it calls road where the
depth has a reading and where it has none (a dark tile), with the pixel counts.
"""

from __future__ import annotations

import sys

import cv2
import numpy as np

from smallobstacle.labels import ROAD
from smallobstacle.segmenters.network import NetworkSegmenter
from smallobstacle.sources import dataset_frames


def near_band_recall(data: str, model: str | None, every: int = 6, band: float = 0.8) -> dict:
    seg = NetworkSegmenter.from_model(model, backend="onnxruntime")
    counts = {"read": [0, 0], "unread": [0, 0]}
    for i, frame in enumerate(dataset_frames(data)):
        if i % every:
            continue
        seg.reset()
        road = seg.step(frame).road
        if road.shape != frame.depth.shape:
            road = cv2.resize(road, (frame.width, frame.height), interpolation=cv2.INTER_NEAREST)
        label = frame.extras["label"]
        near = np.zeros(label.shape, bool)
        near[int(band * label.shape[0]):] = True
        floor = near & (label == ROAD)
        read = frame.depth > 0
        for key, mask in (("read", floor & read), ("unread", floor & ~read)):
            counts[key][0] += int((road[mask] > 0).sum())
            counts[key][1] += int(mask.sum())
    return {k: {"road_share": round(a / max(b, 1), 3), "pixels": b} for k, (a, b) in counts.items()}


if __name__ == "__main__":
    data, models = sys.argv[1], sys.argv[2:]
    for model in models:
        print(model, near_band_recall(data, None if model == "shipped" else model))
