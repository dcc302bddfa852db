"""The whole loop body of the paper's system (Sec. 3, Fig. 2): ``Pipeline.step(frame)``.

    frame ──▶ segmenter (stage 1 + flow, ROI, stage 2) ──▶ binary road image
          ──▶ back half (closing, erosion, dilation; destination; APF) ──▶ Plan

The pipeline is stateful per stream (the segmenter keeps the previous frame's
features); call :meth:`Pipeline.reset` between streams. Any
:class:`~smallobstacle.segmenters.base.Segmenter` (``step(frame) -> SegResult``,
``reset()``) can be the segmenter: the two-stage network
(:class:`smallobstacle.segmenters.network.NetworkSegmenter`) or
:class:`~smallobstacle.segmenters.ground_truth.GroundTruthSegmenter`, which reads the true
labels a simulated or annotated source carries and so measures the back half alone.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smallobstacle import labels
from smallobstacle.frame import Frame
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.planning.apf import Plan
from smallobstacle.planning.backhalf import BackHalf
from smallobstacle.segmenters.base import Segmenter, SegResult


@dataclass
class PipelineResult:
    """One frame's outcome: the plan, the segmentation, the refined road (``(H, W)`` uint8,
    1 = road) it was planned on, and timings in ms (segmenter parts, back-half parts,
    ``total``)."""

    plan: Plan
    seg: SegResult
    refined_road: np.ndarray
    timings_ms: dict[str, float]


def ground_model(frame: Frame) -> GroundModel | None:
    """The frame's ground-plane model, or None when its mounting is unknown."""
    if frame.camera_height_m is None or frame.camera_pitch_deg is None:
        return None
    return GroundModel(frame.intrinsics, frame.camera_height_m, frame.camera_pitch_deg)


def costmap_cloud(frame: Frame, result: PipelineResult):
    """The frame's marking and clearing points for a costmap
    (:func:`smallobstacle.geometry.cloud.obstacle_cloud` on the segmenter's binary road
    and the frame's depth), in the robot frame (``base_link``: the frame's camera offset
    applied, :func:`~smallobstacle.geometry.poses.camera_offset`), or None when the
    mounting is unknown."""
    from smallobstacle.geometry.cloud import Cloud, obstacle_cloud
    from smallobstacle.geometry.poses import camera_offset, transform_points

    ground = ground_model(frame)
    if ground is None:
        return None
    cloud, offset = obstacle_cloud(result.seg.road, frame.depth, ground), camera_offset(frame)
    return Cloud(transform_points(cloud.obstacles, offset), transform_points(cloud.free, offset))


def robot_path(frame: Frame, plan: Plan) -> Plan:
    """``plan`` with its metric path in the robot frame (``base_link``: the frame's camera
    offset applied, :func:`~smallobstacle.geometry.poses.camera_offset`), for a published
    ``nav_msgs/Path``; the plan itself stays in the frame under the camera."""
    import dataclasses

    from smallobstacle.geometry.poses import camera_offset, transform_points

    if plan.path_m is None:
        return plan
    return dataclasses.replace(plan, path_m=transform_points(plan.path_m, camera_offset(frame)))


class Pipeline:
    """Segmenter → back half, one frame at a time."""

    def __init__(self, segmenter: Segmenter, back_half: BackHalf) -> None:
        self.segmenter = segmenter
        self.back_half = back_half

    @classmethod
    def default(cls, model: str | Path | None = None, backend: str | None = None,
                threads: int = 2, precision: str = "fp32",
                onnx_dir: str | Path | None = None) -> Pipeline:
        """The shipped model (or the model file ``model``) and the back half of its config:

        >>> from smallobstacle import Pipeline
        >>> pipe = Pipeline.default()
        >>> result = pipe.step(frame)        # result.plan.path_m, result.plan.status, ...

        ``precision="int8"`` runs onnxruntime's INT8 graphs that ``smallobstacle export
        --precision int8`` wrote to ``onnx_dir`` (none ship with the package: the closest to
        float come from a 12-minute search, with 7-bit weights for CPUs without VNNI,
        docs/benchmarks.md#int8-on-onnxruntime);
        ``backend`` defaults to torch, onnxruntime for INT8.
        """
        from smallobstacle.config import planning_config, postprocess_config
        from smallobstacle.segmenters.network import NetworkSegmenter

        backend = backend or ("onnxruntime" if precision == "int8" else "torch")
        segmenter = NetworkSegmenter.from_model(model, backend=backend, threads=threads,
                                                precision=precision, onnx_dir=onnx_dir)
        config = segmenter.config
        return cls(segmenter, BackHalf(postprocess_config(config), planning_config(config)))

    def reset(self) -> None:
        """Forget the previous frame (start of a new stream)."""
        self.segmenter.reset()

    def step(self, frame: Frame) -> PipelineResult:
        t0 = time.perf_counter()
        seg = self.segmenter.step(frame)
        t1 = time.perf_counter()
        plan, refined, back = self.back_half.run(seg.road, ground_model(frame),
                                                 seg.stage2 == labels.OBSTACLE)
        t2 = time.perf_counter()
        timings = {f"seg_{k}": v for k, v in seg.timings_ms.items()}
        timings.update({k: v for k, v in back.items() if k != "total"})
        timings.update(segmentation=(t1 - t0) * 1e3, back_half=(t2 - t1) * 1e3,
                       total=(t2 - t0) * 1e3)
        return PipelineResult(plan, seg, refined, timings)

