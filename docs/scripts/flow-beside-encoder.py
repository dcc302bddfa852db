"""Would the flow graph gain from running beside the stage-1 encoder? (issue 20, item 3)

``python docs/scripts/flow-beside-encoder.py DATA [--threads N] [--runs R]``: the shipped
model on onnxruntime with ``N`` intra-op threads per graph (default 2), on the fourth frame
of DATA (a smallobstacle-v1 folder, e.g. ``data/sim-indoor-test``; three frames before it
give the previous frame's features). Prints the median milliseconds of the stage-1 encoder
and of the flow graph (flow and warp of the skips) one after the other, of the two at once
(the flow in a second thread; onnxruntime leaves Python's lock while a graph runs), and of
each alone, three times over.
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from smallobstacle.geometry.hha import hha_ground
from smallobstacle.models.preprocess import to_tensors
from smallobstacle.segmenters.network import NetworkSegmenter
from smallobstacle.sources import open_source


def median_ms(fn, runs: int) -> float:
    fn()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1e3)
    return round(float(np.median(times)), 2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--runs", type=int, default=30)
    args = parser.parse_args()
    seg = NetworkSegmenter.from_model(backend="onnxruntime", threads=args.threads)
    frames = list(open_source(args.data))[:4]
    for frame in frames[:3]:
        seg.step(frame)
    frame, b = frames[3], seg.backend
    plane, _ = hha_ground(frame.depth, frame.intrinsics, seg.tracker,
                          (frame.camera_height_m, frame.camera_pitch_deg),
                          seg.model_config.hha_mounting)
    rgb, depth = b.inputs(*to_tensors(frame, seg.size, seg.model_config.max_depth, plane))
    prev_rgb, prev_features = seg._prev_rgb, seg._prev_features
    pool = ThreadPoolExecutor(1)

    def in_sequence():
        b.encode(rgb, depth)
        b.propagate(rgb, prev_rgb, prev_features)

    def side_by_side():
        flow = pool.submit(b.propagate, rgb, prev_rgb, prev_features)
        b.encode(rgb, depth)
        flow.result()

    for _ in range(3):
        print(f"threads {args.threads}: in sequence {median_ms(in_sequence, args.runs)} ms, "
              f"side by side {median_ms(side_by_side, args.runs)} ms, encoder "
              f"{median_ms(lambda: b.encode(rgb, depth), args.runs)} ms, flow "
              f"{median_ms(lambda: b.propagate(rgb, prev_rgb, prev_features), args.runs)} ms")


if __name__ == "__main__":
    main()
