"""Issue 35, an experiment (not shipped): the motion's flow with the flow network's scale
functions ``S`` (Eq. 1) replaced by their per-channel means instead of 1.

With the motion's flow the flow network does not run, so nothing gives ``S`` and the
segmenter propagates with ``S = 1``; the shipped model was trained with the network's
``S``, whose channel means on the validation splits are 0.5-7.8 (1.2-1.6 on average per
level outdoors). This script measures the flow network's mean ``S`` per level and
channel on the calibration frames (their poses hidden, so the network runs), then runs
``smallobstacle eval --flow-source motion`` with those means in place of 1 (torch):

    python docs/scripts/motion-mean-scale.py --calibrate data/val8-indoor data/val8-outdoor \
        --frames 60 -- eval --data data/sim-outdoor-test --flow-source motion --json

Everything after ``--`` is the ``smallobstacle`` command line.
"""

from __future__ import annotations

import argparse
import sys

import torch

from smallobstacle.cli import main
from smallobstacle.models.two_stage import propagate_by
from smallobstacle.segmenters import network
from smallobstacle.sources import dataset_frames


def mean_scales(roots: list[str], frames: int) -> list[torch.Tensor]:
    """The flow network's ``S`` averaged over pixels and frames: one ``(C_l,)`` per level."""
    seg = network.NetworkSegmenter.from_model(None, backend="torch")
    flow_net, sums, count = seg.backend.net.flow, None, 0
    forward = flow_net.forward

    def recording(rgb_c, rgb_p):
        nonlocal sums, count
        flow, scales = forward(rgb_c, rgb_p)
        means = [s.detach().mean(dim=(0, 2, 3)) for s in scales]
        sums = means if sums is None else [a + b for a, b in zip(sums, means, strict=True)]
        count += 1
        return flow, scales

    flow_net.forward = recording
    for root in roots:
        seg.reset()
        for i, frame in enumerate(dataset_frames(root)):
            if i >= frames:
                break
            frame.pose = None  # the flow network, so that S is computed
            seg.step(frame)
    return [s / count for s in sums]


def with_scales(means: list[torch.Tensor]) -> None:
    """The torch backend's motion propagation with ``means`` as ``S``."""
    scales = [m.view(1, -1, 1, 1) for m in means]

    @torch.inference_mode()
    def propagate_motion(self, rgb_c, rgb_p, prev, flow):
        skips, err = propagate_by(rgb_c, rgb_p, prev, torch.from_numpy(flow).to(self.device),
                                  scales)
        return skips, float(err[0])

    network.TorchBackend.propagate_motion = propagate_motion


if __name__ == "__main__":
    argv = sys.argv[1:]
    split = argv.index("--") if "--" in argv else len(argv)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calibrate", nargs="+", required=True)
    parser.add_argument("--frames", type=int, default=60)
    args = parser.parse_args(argv[:split])
    means = mean_scales(args.calibrate, args.frames)
    print("mean S per level:", [round(float(m.mean()), 3) for m in means], file=sys.stderr)
    with_scales(means)
    sys.exit(main(argv[split + 1:]))
