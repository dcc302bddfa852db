"""What would two frames at once give on two cores? (issue 20, item 3)

``python docs/scripts/two-streams.py DATA [--frames N] [--precision fp32|int8 --onnx-dir
DIR]``: the shipped model's whole loop (:class:`smallobstacle.Pipeline`, onnxruntime) on
the first ``N`` frames of DATA (a smallobstacle-v1 folder, e.g. ``data/sim-indoor-test``),

* ``one loop, 2 threads``: one pipeline with two intra-op threads, frame after frame
  (what ``run`` and the ROS 2 node do);
* ``one loop, 1 thread``: the same on one thread;
* ``two loops, 1 thread each``: two pipelines on one thread each, each on its own copy of
  the frames, at once (two Python threads: onnxruntime, OpenCV and numpy's large loops
  leave Python's lock). Their frames per second together are what a pipeline that ran
  frame ``t + 1``'s first stage beside frame ``t``'s second could at best give, at the
  one-thread latency.

Prints frames per second and the median latency of a frame for each, as JSON.
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import threading
import time

from smallobstacle import Pipeline
from smallobstacle.sources import open_source


def _loop(pipe: Pipeline, frames, latencies: list[float]) -> None:
    for frame in frames:
        t = time.perf_counter()
        pipe.step(frame)
        latencies.append((time.perf_counter() - t) * 1e3)


def measure(n_loops: int, threads: int, frames, args) -> dict:
    """``n_loops`` pipelines of ``threads`` threads, each on all of ``frames``, at once."""
    pipes = [Pipeline.default(backend="onnxruntime", threads=threads,
                              precision=args.precision, onnx_dir=args.onnx_dir)
             for _ in range(n_loops)]
    for pipe in pipes:  # warm up: first-run allocations, the flow's previous frame
        _loop(pipe, frames[:3], [])
        pipe.reset()
    latencies: list[list[float]] = [[] for _ in pipes]
    workers = [threading.Thread(target=_loop, args=(p, frames, lat))
               for p, lat in zip(pipes, latencies, strict=True)]
    t = time.perf_counter()
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    wall = time.perf_counter() - t
    every = [v for lat in latencies for v in lat]
    return {"loops": n_loops, "threads_each": threads,
            "frames_per_s": round(n_loops * len(frames) / wall, 2),
            "median_latency_ms": round(statistics.median(every), 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data")
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--precision", choices=("fp32", "int8"), default="fp32")
    parser.add_argument("--onnx-dir", default=None)
    args = parser.parse_args()
    frames = list(itertools.islice(open_source(args.data), args.frames))
    report = {"data": args.data, "frames": len(frames), "precision": args.precision,
              "runs": [measure(1, 2, frames, args), measure(1, 1, frames, args),
                       measure(2, 1, frames, args)]}
    print(json.dumps(report))


if __name__ == "__main__":
    main()
