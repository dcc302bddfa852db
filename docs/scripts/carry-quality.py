"""How good the labels carried back from nearer views are (issue 34, item 2's target).

    .venv/bin/python docs/scripts/carry-quality.py data/sim-indoor-test data/sim-outdoor-test
    .venv/bin/python docs/scripts/carry-quality.py --labels geometry data/sim-indoor-test

Each labelled ``smallobstacle-v1`` split (with ``poses.txt`` and ``instance/``) is labelled
as if it had no labels, then carried back
(:func:`smallobstacle.labelling.carry.carry_back`, the split's own sensor's ``sigma(z)``:
:meth:`DepthSensor.for_scenario <smallobstacle.sim.sensor.DepthSensor.for_scenario>`),
and compared with its true labels. The frames' own labels (``--labels``):

* ``standin``: the true stage-2 label where the reading lies within the sensor's reliable
  range (``3 sigma(z) <= 5 cm``:
  :func:`~smallobstacle.geometry.sensing.reliable_range_m`), else 255: perfect near
  labels, what carrying can do at best;
* ``geometry``: :func:`smallobstacle.labelling.geometry.geometry_labels` on the tracked
  ground plane (a :class:`~smallobstacle.geometry.plane.GroundPlaneTracker` per sequence,
  seeded; a frame without a plane: all 255), as ``label`` makes them.

Measured:

* **far instances**: a true obstacle instance of a frame (the instance map's ids, stable
  over a sequence) whose median horizontal distance from the camera is over 4 m and whose
  object comes within the reliable range later in the same sequence, within the horizon
  (a later frame where the median of its readings' depth is within it); it *receives an
  obstacle label* when a connected component of the frame's obstacle label lies more
  than half on it (ODR's success rule, :func:`~smallobstacle.evaluation.metrics.instance_scores`).
  Counted with the carried labels and with the frame's own alone (geometry alone: none
  expected), per frame-instance and per object (labelled in at least one far frame);
* **carried-label precision**: of the pixels the frame left 255 and carrying labelled
  road / obstacle, where the truth is not 255, the share the truth gives that class; by
  the pixel's reading (0-4 m, 4-6 m, 6+ m, no reading);
* the labels before and after: per class precision and pixels, the share ignored, and
  the frame's own labels carrying made 255 (how many of them were right);
* carrying's :class:`~smallobstacle.labelling.carry.CarryStats` and its time (seconds,
  this machine, loaded by whatever else runs).

Prints one JSON object (``--out FILE`` also writes it).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from smallobstacle.evaluation.metrics import instance_scores
from smallobstacle.geometry.camera_pose import camera_poses
from smallobstacle.geometry.sensing import reliable_range_m
from smallobstacle.labelling.carry import LabelledView, carry_back
from smallobstacle.labels import IGNORE, OBSTACLE, ROAD, obstacle_instances
from smallobstacle.sim.sensor import DepthSensor
from smallobstacle.sources.smallobs import SmallObsDataset

FAR_M = 4.0
MIN_HEIGHT_M = 0.05
BANDS = (("0-4m", 0.0, 4.0), ("4-6m", 4.0, 6.0), ("6m+", 6.0, math.inf))
CLASSES = {"road": ROAD, "obstacle": OBSTACLE}


def ratio(num, den):
    return None if den == 0 else round(float(num) / float(den), 4)


def horizontal_distance(frame, pose) -> np.ndarray:
    """``(H, W)`` horizontal distance (m) from the camera to each pixel's reading, else to
    where its ray meets the floor (world z = 0, z up, as the simulator's world); inf above
    the horizon."""
    k = frame.intrinsics
    rows, cols = np.mgrid[0:frame.height, 0:frame.width]
    rays = np.stack([(cols - k.cx) / k.fx, (rows - k.cy) / k.fy, np.ones(rows.shape)], -1)
    world = rays @ pose[:3, :3].T                       # the ray per unit camera z, world axes
    origin = pose[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(world[..., 2] < -1e-9, -origin[2] / world[..., 2], np.inf)
    z = np.where(frame.valid_depth, frame.depth, t_floor)
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(z), z * np.hypot(world[..., 0], world[..., 1]), np.inf)


def own_labels(kind: str, samples, sigma, reliable_m: float) -> list[np.ndarray]:
    if kind == "standin":
        out = []
        for s in samples:
            near = s.frame.valid_depth & (s.frame.depth <= reliable_m)
            out.append(np.where(near, s.label, IGNORE).astype(np.uint8))
        return out
    from smallobstacle.geometry.plane import GroundPlaneTracker
    from smallobstacle.labelling.geometry import geometry_labels

    tracker = GroundPlaneTracker(rng=np.random.default_rng(0))   # one per sequence
    out = []
    for s in samples:
        plane = tracker.update(s.frame.depth, s.frame.intrinsics)
        out.append(np.full(s.label.shape, IGNORE, np.uint8) if plane is None
                   else geometry_labels(s.frame, plane, sigma).stage2)
    return out


class Tally:
    """Counts over a split."""

    def __init__(self) -> None:
        self.carried = {c: {"pixels": 0, "true": 0, "bands": {b[0]: [0, 0] for b in BANDS}
                            | {"no reading": [0, 0]}} for c in CLASSES}
        self.before = {c: [0, 0] for c in CLASSES}
        self.after = {c: [0, 0] for c in CLASSES}
        self.ignored = [0, 0, 0]            # before, after, pixels
        self.cleared = [0, 0]               # own labels made 255, of them right
        self.far = {"carried": [0, 0], "own": [0, 0]}   # [labelled, total] frame-instances
        self.objects: dict[tuple, list[bool]] = {}       # (sequence, id) -> [carried, own]

    def pixels(self, own, carried, true, depth) -> None:
        valid = true != IGNORE
        new = (own == IGNORE) & (carried != IGNORE)
        reading = np.isfinite(depth) & (depth > 0)
        for name, c in CLASSES.items():
            sel = new & (carried == c) & valid
            right = sel & (true == c)
            t = self.carried[name]
            t["pixels"] += int(sel.sum())
            t["true"] += int(right.sum())
            for band, lo, hi in BANDS:
                inband = reading & (depth > lo) & (depth <= hi)
                t["bands"][band][0] += int((sel & inband).sum())
                t["bands"][band][1] += int((right & inband).sum())
            t["bands"]["no reading"][0] += int((sel & ~reading).sum())
            t["bands"]["no reading"][1] += int((right & ~reading).sum())
            for store, lab in ((self.before, own), (self.after, carried)):
                store[name][0] += int(((lab == c) & valid).sum())
                store[name][1] += int(((lab == c) & (true == c)).sum())
        self.ignored[0] += int((own == IGNORE).sum())
        self.ignored[1] += int((carried == IGNORE).sum())
        self.ignored[2] += own.size
        gone = (own != IGNORE) & (carried == IGNORE)
        self.cleared[0] += int(gone.sum())
        self.cleared[1] += int((gone & (true == own)).sum())

    def report(self) -> dict:
        def precision(pair):
            return {"pixels": pair[0], "precision": ratio(pair[1], pair[0])}

        carried = {name: {"pixels": t["pixels"], "precision": ratio(t["true"], t["pixels"]),
                          "by_reading": {b: precision(v) for b, v in t["bands"].items()}}
                   for name, t in self.carried.items()}
        objects = list(self.objects.values())
        return {
            "far_instances": {
                "frame_instances": self.far["carried"][1],
                "labelled": self.far["carried"][0],
                "share": ratio(*self.far["carried"]),
                "labelled_by_own_labels_alone": self.far["own"][0],
                "objects": len(objects),
                "objects_labelled": sum(o[0] for o in objects),
                "objects_labelled_by_own_labels_alone": sum(o[1] for o in objects)},
            "carried": carried,
            "before": {c: precision(v) for c, v in self.before.items()},
            "after": {c: precision(v) for c, v in self.after.items()},
            "ignored_share": {"before": ratio(self.ignored[0], self.ignored[2]),
                              "after": ratio(self.ignored[1], self.ignored[2])},
            "own_labels_made_ignore": {"pixels": self.cleared[0],
                                       "were_right": ratio(self.cleared[1], self.cleared[0])},
        }


def far_instances(tally: Tally, seq_name: str, samples, own, carried, poses,
                  reliable_m: float, horizon_s: float) -> None:
    """Count the far instances of one sequence (module docstring)."""
    n = len(samples)
    dist: list[dict[int, float]] = []       # per frame: raw id -> median horizontal distance
    near: list[set[int]] = []               # per frame: ids whose readings lie within range
    for s, pose in zip(samples, poses, strict=True):
        inst = s.instance
        if inst is None or pose is None:
            dist.append({})
            near.append(set())
            continue
        hd = horizontal_distance(s.frame, pose)
        d, ids = {}, {}
        depth = s.frame.depth
        reading = s.frame.valid_depth
        for g in np.unique(inst[inst > 0]).tolist():
            mask = inst == g
            d[g] = float(np.median(hd[mask]))
            z = depth[mask & reading]
            ids[g] = len(z) > 0 and float(np.median(z)) <= reliable_m
        dist.append(d)
        near.append({g for g, ok in ids.items() if ok})
    for f in range(n):
        s = samples[f]
        if not dist[f]:
            continue
        t = s.frame.timestamp
        later = set().union(*[near[g] for g in range(f + 1, n)
                              if samples[g].frame.timestamp - t <= horizon_s] or [set()])
        far = [g for g, d in dist[f].items() if d > FAR_M and g in later]
        if not far:
            continue
        gt, _ = obstacle_instances(s.label, s.instance)
        raw = np.unique(s.instance)
        raw = raw[raw > 0]                   # renumbered 1..n in this order
        scored = {}
        for key, lab in (("carried", carried[f]), ("own", own[f])):
            scored[key] = instance_scores(lab == OBSTACLE, gt)["detected"]
        for g in far:
            k = int(np.searchsorted(raw, g))
            hit_c, hit_o = bool(scored["carried"][k]), bool(scored["own"][k])
            tally.far["carried"][0] += hit_c
            tally.far["carried"][1] += 1
            tally.far["own"][0] += hit_o
            tally.far["own"][1] += 1
            o = tally.objects.setdefault((seq_name, g), [False, False])
            o[0] |= hit_c
            o[1] |= hit_o


def measure(root: Path, kind: str, horizon_s: float, max_sequences: int | None,
            options: dict) -> dict:
    data = SmallObsDataset(root)
    fx = data.sequences[0].intrinsics.fx
    sensor = DepthSensor.for_scenario(data.meta.get("scenario", "indoor"), fx)
    reliable_m = reliable_range_m(sensor.sigma, MIN_HEIGHT_M, sensor.max_range_m)
    tally = Tally()
    seconds, frames, stats = 0.0, 0, {}
    for seq in data.sequences[:max_sequences]:
        samples = list(seq)
        frames += len(samples)
        poses = camera_poses([s.frame for s in samples])
        own = own_labels(kind, samples, sensor.sigma, reliable_m)
        views = [LabelledView(s.frame.depth, s.frame.intrinsics, p, s.frame.timestamp, o,
                              seq.name) for s, p, o in zip(samples, poses, own, strict=True)]
        start = time.perf_counter()
        carried, st = carry_back(views, horizon_s, sensor.sigma, **options)
        seconds += time.perf_counter() - start
        for key, value in st.to_json().items():
            stats[key] = stats.get(key, 0) + value
        for s, o, c in zip(samples, own, carried, strict=True):
            tally.pixels(o, c, s.label, s.frame.depth)
        far_instances(tally, seq.name, samples, own, carried, poses, reliable_m, horizon_s)
    return {"data": str(root), "labels": kind, "sensor": sensor.kind,
            "reliable_range_m": reliable_m, "horizon_s": horizon_s, "frames": frames,
            "carry_seconds": round(seconds, 2), **tally.report(), "stats": stats}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="+", type=Path, help="labelled smallobstacle-v1 splits")
    parser.add_argument("--labels", choices=("standin", "geometry"), default="standin")
    parser.add_argument("--horizon-s", type=float, default=5.0)
    parser.add_argument("--stride", type=int, default=2)
    parser.add_argument("--footprint", type=float, default=1.0)
    parser.add_argument("--sigmas", type=float, default=3.0)
    parser.add_argument("--no-roi", action="store_true",
                        help="keep carried obstacles outside the road's ROI too")
    parser.add_argument("--max-sequences", type=int, default=None)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    options = {"stride": args.stride, "footprint": args.footprint, "sigmas": args.sigmas,
               "inside_roi": not args.no_roi}
    report = {"splits": [measure(d, args.labels, args.horizon_s, args.max_sequences, options)
                         for d in args.data], "options": options}
    text = json.dumps(report)
    if args.out:
        args.out.write_text(json.dumps(report, indent=1) + "\n")
    print(text)


if __name__ == "__main__":
    main()
