"""The two-stage RGB-D segmentation of Sec. 3.1 (Fig. 2, Fig. 4, Eqs. 1, 3, 4).

Stage 1, with flow-guided skips (Fig. 4): both frames go through the stage-1 encoder
(the previous frame's features are kept from the previous step, so each frame is
encoded once). Every scale of the previous frame's fused features except the last
encoder layer — features 0–3, strides 2–16 — is propagated to the current frame by
Eq. 1 (:func:`smallobstacle.models.flow.propagate`) and *replaces* the current frame's
own feature as the input of that skip connection ("the inputs of skip connection are
replaced by the propagated feature maps"); inside the decoder each skip is squeezed by
its 1×1 layer and fused into the output of the current frame's transposed-convolution
stage by element-wise summation, as in RedNet. The deepest feature (stride 32) always
comes from the current frame. Without a previous frame (first frame, after a reset,
at a scene cut) the skips are the current frame's own features: plain RedNet, which is
also what propagation gives for zero flow and ``S = 1``.

ROI (Eq. 3): the road classes of stage 1's class map form a binary road image; the
outer contours of *all* its connected components (``cv2.findContours`` with
``RETR_EXTERNAL``) are filled (``cv2.drawContours``, ``FILLED``), so holes — obstacles
standing on the road — lie inside the ROI. All components are kept rather than the
largest one: the road may be split by an obstacle across it, and the far part must still
reach stage 2. The ROI is computed on the CPU with OpenCV between the two torch stages.

Stage 2 (Eq. 4): ``Obstacle_seg = W2(I_c ⊗ Mask)``. ``I_c`` is the network input
(normalised RGB and depth tensors) and the product zeroes every pixel outside the ROI,
which in the input space is the ImageNet-mean colour and "no depth reading" (the value
RedNet pads with); pixels inside, road or not, are unchanged. Stage 2 predicts
{road, obstacle, others}; outside the ROI its classes are set to *others*, the label
those pixels have in training, and the binary road image is ``stage2 == road``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from smallobstacle.labels import OTHERS, ROAD
from smallobstacle.models.flow import FlowNet, photometric_error, propagate
from smallobstacle.models.preprocess import IMAGENET_STD
from smallobstacle.models.rednet import pad_to_multiple
from smallobstacle.roi import road_roi

N_SKIPS = 4  # features 0..3 (strides 2..16) feed skips; feature 4 (stride 32) does not


def propagate_by(rgb_c: Tensor, rgb_p: Tensor, prev_features: Sequence[Tensor], flow: Tensor,
                 scales: Sequence[Tensor] | None = None) -> tuple[list[Tensor], Tensor]:
    """Eq. 1 by a given ``flow`` ``(B, 2, H/4, W/4)`` over the input padded to a multiple
    of 32 (the network's or the camera's motion: :mod:`smallobstacle.geometry.motion_flow`)
    on features 0..3; returns (propagated, photometric error ``(B,)`` in 0–1 intensity)."""
    rgb_c, rgb_p = pad_to_multiple(rgb_c), pad_to_multiple(rgb_p)
    skips = propagate(list(prev_features[:N_SKIPS]), flow, scales)
    # In 0-1 intensity: undo the ImageNet std (the mean cancels in the difference).
    std = torch.tensor(IMAGENET_STD, dtype=rgb_c.dtype, device=rgb_c.device).view(1, 3, 1, 1)
    return skips, photometric_error(rgb_c * std, rgb_p * std, flow)


def road_image(classes: np.ndarray, road_class_ids: Sequence[int]) -> np.ndarray:
    """``(H, W)`` class ids → ``(H, W)`` uint8, 1 where the class is one of the road classes."""
    return np.isin(classes, np.asarray(road_class_ids)).astype(np.uint8)


def roi_mask(scene: np.ndarray, road_class_ids: Sequence[int]) -> np.ndarray:
    """Eq. 3: ``(H, W)`` stage-1 class ids → ``(H, W)`` uint8 ROI, 1 inside a road contour
    (:func:`smallobstacle.roi.road_roi`: all road components' outer contours filled, the
    robot's row below the image counted as road)."""
    return road_roi(road_image(scene, road_class_ids))


def apply_roi(rgb: Tensor, depth: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    """Eq. 4's ``I_c ⊗ Mask``: ``(B,3,H,W)``, ``(B,1,H,W)`` × ``(B,1,H,W)`` {0, 1} mask."""
    mask = mask.to(rgb.dtype)
    return rgb * mask, depth * mask


@dataclass
class TwoStageOutput:
    """Logits at the network input size; ``roi`` ``(B, H, W)`` uint8 numpy."""

    stage1: Tensor      # (B, C1, H, W) scene-class logits
    roi: np.ndarray     # (B, H, W) uint8 Eq. 3 mask
    stage2: Tensor      # (B, 3, H, W) road / obstacle / others logits
    features: list[Tensor]  # the current frame's 5 stage-1 encoder features, for next time
    photometric_error: Tensor | None  # (B,) when a previous frame was given


class TwoStageNet(nn.Module):
    """Stage 1 (scene classes, propagated skips) → ROI → stage 2 (road/obstacle/others).

    Args:
        stage1: a :class:`~smallobstacle.models.rednet.RedNet` over the scene classes.
        stage2: a RedNet with 3 classes (:data:`smallobstacle.labels.STAGE2_CLASSES`).
        flow: a :class:`~smallobstacle.models.flow.FlowNet` whose ``scale_channels`` are
            ``stage1.channels[:4]``, or ``None`` to run without propagation.
        road_class_ids: stage-1 classes that are road (``labels.road_class_ids``).

    The pieces (:meth:`encode1`, :meth:`propagate`, :meth:`decode1`, :func:`roi_mask`,
    :meth:`segment2`) are the parts the Segmenter times and the ONNX graphs export.
    """

    def __init__(self, stage1: nn.Module, stage2: nn.Module, flow: FlowNet | None,
                 road_class_ids: Sequence[int]) -> None:
        super().__init__()
        self.stage1, self.stage2, self.flow = stage1, stage2, flow
        self.road_class_ids = [int(i) for i in road_class_ids]
        if flow is not None and list(flow.scale_channels) not in ([],
                                                                list(stage1.channels[:N_SKIPS])):
            raise ValueError(f"flow scale_channels {flow.scale_channels} do not match stage 1's "
                             f"skip channels {list(stage1.channels[:N_SKIPS])}")

    def encode1(self, rgb: Tensor, depth: Tensor) -> list[Tensor]:
        """Stage-1 encoder: ``(B,3,H,W)``, ``(B,1,H,W)`` → five fused features, strides 2..32."""
        return self.stage1.encode(rgb, depth)

    def propagate(self, rgb_c: Tensor, rgb_p: Tensor,
                  prev_features: Sequence[Tensor]) -> tuple[list[Tensor], Tensor]:
        """Eq. 1 on features 0..3 of the previous frame; returns (propagated, photometric error).

        ``rgb_c``, ``rgb_p``: ``(B, 3, H, W)`` network-input RGB of the two frames. The error
        ``(B,)`` is the mean absolute difference in 0–1 intensity between ``I_c`` and ``I_p``
        warped by the flow, over the input padded to a multiple of 32 (the padding adds 0).
        """
        if self.flow is None:
            raise ValueError("this TwoStageNet has no flow network")
        # The features cover the input padded to a multiple of 32: so must the flow.
        flow, scales = self.flow(pad_to_multiple(rgb_c), pad_to_multiple(rgb_p))
        return propagate_by(rgb_c, rgb_p, prev_features, flow, scales or None)

    def decode1(self, features: Sequence[Tensor], skips: Sequence[Tensor] | None,
                size: tuple[int, int]) -> Tensor:
        """Stage-1 decoder → final ``(B, C1, H, W)`` logits for an input of ``size = (H, W)``;
        ``skips`` (propagated) replace features 0..3 as the skip inputs."""
        return self.stage1.decode(list(features), None if skips is None else list(skips),
                                  size=size, side_outputs=False)[0]

    def segment2(self, rgb: Tensor, depth: Tensor, roi: Tensor) -> Tensor:
        """Eq. 4: stage-2 logits ``(B, 3, H, W)`` of the input masked by ``roi`` ``(B,1,H,W)``."""
        rgb, depth = apply_roi(rgb, depth, roi)
        features = self.stage2.encode(rgb, depth)
        return self.stage2.decode(features, size=tuple(rgb.shape[-2:]), side_outputs=False)[0]

    def forward(self, rgb: Tensor, depth: Tensor, prev_rgb: Tensor | None = None,
                prev_features: Sequence[Tensor] | None = None) -> TwoStageOutput:
        """One frame: ``rgb`` ``(B,3,H,W)``, ``depth`` ``(B,1,H,W)`` network inputs.

        With ``prev_rgb`` and ``prev_features`` (from the previous call's ``features``) the
        skips are propagated; otherwise the current frame's own features are used.
        """
        features = self.encode1(rgb, depth)
        skips, err = None, None
        if prev_features is not None and prev_rgb is not None and self.flow is not None:
            skips, err = self.propagate(rgb, prev_rgb, prev_features)
        logits1 = self.decode1(features, skips, tuple(rgb.shape[-2:]))
        scene = logits1.argmax(1).to(torch.uint8).cpu().numpy()
        roi = np.stack([roi_mask(s, self.road_class_ids) for s in scene])
        roi_t = torch.from_numpy(roi).to(rgb.device)[:, None]
        logits2 = self.segment2(rgb, depth, roi_t)
        return TwoStageOutput(logits1, roi, logits2, features, err)


def class_map(logits: np.ndarray) -> np.ndarray:
    """``(…, C, H, W)`` float logits (no NaN) → ``(…, H, W)`` uint8 classes: the first
    largest logit, as ``logits.argmax(-3)``.

    One pass per class over whole planes, holding the best logit so far: twice as fast as
    numpy's ``argmax`` along the strided class axis for the network's few classes."""
    best = logits[..., 0, :, :].copy()
    classes = np.zeros(best.shape, np.uint8)
    larger = np.empty(best.shape, bool)
    for c in range(1, logits.shape[-3]):
        np.greater(logits[..., c, :, :], best, out=larger)
        np.maximum(best, logits[..., c, :, :], out=best)
        classes[larger] = c
    return classes


def stage2_classes(logits2: Tensor | np.ndarray, roi: np.ndarray) -> np.ndarray:
    """Stage-2 class map ``(…, H, W)`` uint8 from logits ``(…, 3, H, W)``; *others* outside ROI."""
    classes = np.asarray(logits2.argmax(-3).to(torch.uint8).cpu().numpy()
                         if isinstance(logits2, Tensor) else class_map(logits2))
    return np.where(roi.astype(bool), classes, np.uint8(OTHERS)).astype(np.uint8)


def binary_road(stage2: np.ndarray) -> np.ndarray:
    """The paper's binarised image: ``(H, W)`` uint8, 1 = road, 0 = obstacle or others."""
    return (stage2 == ROAD).astype(np.uint8)
