"""Label quality on the first frames of the test splits for several normal windows.

    .venv/bin/python docs/scripts/label-normal-window.py 60 5,9,15

(frames per split, then ``LabelRule.normal_window`` values; one JSON object: road and
obstacle precision / recall and the share ignored, per split and window.)
"""
import sys, json, numpy as np
from smallobstacle.geometry.camera import CameraFlags, CameraGeometry, ground_plane
from smallobstacle.geometry.plane import GroundPlaneTracker
from smallobstacle.labelling.geometry import LabelRule, geometry_labels
from smallobstacle.labelling.quality import LabelQuality
from smallobstacle.sim.sensor import DepthSensor
from smallobstacle.sources import open_source
from smallobstacle.sources.base import with_sequence_starts
from smallobstacle.labels import SCENE_CLASSES

windows = [int(w) for w in sys.argv[2].split(",")]
out = {}
for split, scenario in (("data/sim-indoor-test", "indoor"), ("data/sim-outdoor-test", "outdoor")):
    src = open_source(split, int(sys.argv[1]))
    q = {w: LabelQuality() for w in windows}
    geo = CameraGeometry(CameraFlags(None, None, None, None), tracker=GroundPlaneTracker(alpha=1.0))
    for starts, f in with_sequence_starts(src):
        if starts:
            geo.reset()
        geo.mount(f)
        plane = ground_plane(f)
        if plane is None or geo.tracker.misses or plane.confidence < 0.3:
            continue
        sensor = DepthSensor.structured_light(focal_px=f.intrinsics.fx) if scenario == "indoor" else DepthSensor.stereo(f.intrinsics.fx)
        for w in windows:
            lab = geometry_labels(f, plane, sensor.sigma, LabelRule(normal_window=w), 0).stage2
            q[w].update(f, plane, lab, f.extras["label"], f.extras.get("instance"))
    out[scenario] = {w: {k: v for k, v in q[w].report().items() if k in ("road", "obstacle", "ignored")} for w in windows}
print(json.dumps(out, indent=1))
