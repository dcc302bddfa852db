"""Label quality on the first frames of the test splits for several normal windows.

    .venv/bin/python docs/scripts/label-normal-window.py 60 5,9,15

(frames per split, then ``LabelRule.normal_window`` values; one JSON object: road and
obstacle precision / recall and the share ignored, per split and window.)
"""

import json
import sys

from smallobstacle.geometry.camera import CameraFlags, CameraGeometry, ground_plane
from smallobstacle.geometry.plane import GroundPlaneTracker
from smallobstacle.labelling.geometry import LabelRule, geometry_labels
from smallobstacle.labelling.quality import LabelQuality
from smallobstacle.sim.sensor import DepthSensor
from smallobstacle.sources import open_source
from smallobstacle.sources.base import with_sequence_starts

SPLITS = (("data/sim-indoor-test", "indoor"), ("data/sim-outdoor-test", "outdoor"))
KEEP = ("road", "obstacle", "ignored")


def sensor(frame, scenario: str) -> DepthSensor:
    fx = frame.intrinsics.fx
    return DepthSensor.structured_light(focal_px=fx) if scenario == "indoor" else \
        DepthSensor.stereo(fx)


def main(frames: int, windows: list[int]) -> dict:
    out = {}
    for split, scenario in SPLITS:
        quality = {w: LabelQuality() for w in windows}
        geometry = CameraGeometry(CameraFlags(None, None, None, None),
                                  tracker=GroundPlaneTracker(alpha=1.0))
        for starts, frame in with_sequence_starts(open_source(split, frames)):
            if starts:
                geometry.reset()
            geometry.mount(frame)
            plane = ground_plane(frame)
            if plane is None or geometry.tracker.misses or plane.confidence < 0.3:
                continue              # as `label`: a frame without its own plane is skipped
            sigma = sensor(frame, scenario).sigma
            for w in windows:
                made = geometry_labels(frame, plane, sigma, LabelRule(normal_window=w), 0)
                quality[w].update(frame, plane, made.stage2, frame.extras["label"],
                                  frame.extras.get("instance"))
        out[scenario] = {w: {k: v for k, v in quality[w].report().items() if k in KEEP}
                         for w in windows}
    return out


if __name__ == "__main__":
    print(json.dumps(main(int(sys.argv[1]), [int(w) for w in sys.argv[2].split(",")]),
                     indent=1))
