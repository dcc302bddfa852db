"""Pyramid supervision loss of stage one (paper Eq. 2).

Each of the five score maps (final output and four side outputs) gets the pixel-mean
cross-entropy of Eq. 2 against the ground truth downsampled to its size; the stage-one
loss is their sum. Downsampling is nearest-neighbour on the label map
(``F.interpolate(mode="nearest")``: output pixel ``i`` takes label ``floor(i * H / h)``),
so labels are never blended and the ignore label survives. A map whose pixels are all
``ignore_index`` adds 0 (``F.cross_entropy``'s mean would give NaN).

:func:`not_road_loss` is stage one's loss where its scene class is unknown but the pixel
is known not to be road: its scene label is :data:`~smallobstacle.labels.NOT_ROAD` (a
dataset class the model lacks and the dataset does not call road), or it is 255 and the
stage-2 label says *obstacle* or *others*. Geometry labels (``smallobstacle label``)
know the floor and what stands on it, above it or above the horizon, never the scene
class of a wall; without this term stage one is shown road and nothing else, and learns
to call everything road.

:func:`keep_loss` is ``train --keep``'s term: where a pixel's label is 255 (geometry is
unsure, the far field beyond the sensor's reliable range), the model is pulled towards
what the starting model (``--init``) outputs there, so fine-tuning on the near field
does not erase what it knew of the far field: knowledge distillation (Hinton, Vinyals &
Dean 2015) against the model's own earlier self, as in Learning without Forgetting (Li &
Hoiem 2016), restricted to the pixels no label speaks for, and of those to the ones
beyond the labelled road (:func:`beyond_road`): above the farthest road label of their
image column. A 255 among the labelled floor (a dark tile the depth sensor did not
read) is the near field, where the starting model is what adapting corrects: kept
there, the shipped model's view from a 1.2 m camera left holes in the floor just ahead
of a 0.5 m one (the shift world: the adapted model called 27 % of the unread floor in
the image's bottom fifth non-road against 3.5 % of the read floor, and the robot
stopped, blocked; with the far field alone kept, 10 % and 0.5 %:
``docs/scripts/near-band-recall.py``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from smallobstacle.frame import InputError
from smallobstacle.labels import IGNORE


def downsample_labels(target: Tensor, size: tuple[int, int]) -> Tensor:
    """``(B, H, W)`` long labels → ``(B, h, w)`` long, nearest neighbour."""
    if tuple(target.shape[-2:]) == tuple(size):
        return target
    return F.interpolate(target[:, None].float(), size=tuple(size), mode="nearest")[:, 0].long()


def pyramid_loss(outputs: Sequence[Tensor] | Tensor, target: Tensor,
                 ignore_index: int = IGNORE, weight: Tensor | None = None) -> Tensor:
    """Sum over score maps of the cross-entropy of Eq. 2.

    Args:
        outputs: ``(B, C, h_k, w_k)`` float logits, e.g. the five training outputs of
            :class:`~smallobstacle.models.rednet.RedNet`; a single tensor is one output.
        target: ``(B, H, W)`` int64 class ids at full resolution (``ignore_index`` = ignore).
        ignore_index: label excluded from the loss (and from ``N`` in Eq. 2).
        weight: optional ``(C,)`` class weights for the cross-entropy.

    Returns:
        Scalar tensor: ``sum_k CE(outputs[k], downsample(target, (h_k, w_k)))``.
    """
    if isinstance(outputs, Tensor):
        outputs = [outputs]
    if target.ndim != 3 or target.dtype.is_floating_point:
        raise InputError(f"pyramid_loss: target must be (B, H, W) integer, got "
                         f"{tuple(target.shape)} {target.dtype}")
    target = target.long()
    total = None
    for out in outputs:
        if out.ndim != 4 or out.shape[0] != target.shape[0]:
            raise InputError(f"pyramid_loss: output {tuple(out.shape)} does not match target "
                             f"{tuple(target.shape)}")
        labels = downsample_labels(target, tuple(out.shape[-2:]))
        # mean over the counted pixels (weighted like F.cross_entropy's "mean"); an output
        # with no counted pixel contributes 0 instead of NaN
        loss_sum = F.cross_entropy(out, labels, weight=weight, ignore_index=ignore_index,
                                   reduction="sum")
        counted = labels[labels != ignore_index]
        n = counted.new_tensor(counted.numel()) if weight is None else weight[counted].sum()
        loss = loss_sum / n.to(loss_sum.dtype).clamp(min=1e-12)
        total = loss if total is None else total + loss
    if total is None:
        raise InputError("pyramid_loss: no outputs")
    return total


def not_road_loss(outputs: Sequence[Tensor] | Tensor, not_road: Tensor,
                  road_class_ids: Sequence[int]) -> Tensor:
    """Sum over score maps of the mean ``-log(1 - p_road)`` over the ``not_road`` pixels.

    Args:
        outputs: ``(B, C, h_k, w_k)`` stage-one logits (as :func:`pyramid_loss`).
        not_road: ``(B, H, W)`` bool at full resolution, pixels known not to be road.
        road_class_ids: the scene classes that are road.

    Returns:
        Scalar tensor; 0 where no pixel is counted. ``log(1 - p_road)`` is computed as
        ``logsumexp(non-road logits) - logsumexp(all logits)`` (stable).
    """
    if isinstance(outputs, Tensor):
        outputs = [outputs]
    total = None
    for out in outputs:
        mask = downsample_labels(not_road.long(), tuple(out.shape[-2:])).bool()
        other = [c for c in range(out.shape[1]) if c not in set(road_class_ids)]
        log_not_road = (torch.logsumexp(out[:, other], dim=1) - torch.logsumexp(out, dim=1))
        loss = -(log_not_road * mask).sum() / mask.sum().clamp(min=1)
        total = loss if total is None else total + loss
    if total is None:
        raise InputError("not_road_loss: no outputs")
    return total


def beyond_road(label: Tensor, road: int) -> Tensor:
    """``(B, H, W)`` bool: the pixels of ``label`` ``(B, H, W)`` above the topmost pixel
    labelled ``road`` in their column (all of a column without one): the far field beyond
    the labelled road, where :func:`keep_loss` counts (module docstring)."""
    is_road = (label == road).to(torch.uint8)
    return torch.cummax(is_road, dim=1).values == 0


def keep_loss(student: Tensor, teacher: Tensor, mask: Tensor) -> Tensor:
    """Mean over the ``mask`` pixels of ``KL(p_teacher || p_student)`` (softmax over classes).

    Args:
        student: ``(B, C, H, W)`` float logits of the model being trained.
        teacher: ``(B, C, H, W)`` float logits of the starting model (no gradient).
        mask: ``(B, H, W)`` bool, the pixels the term counts (e.g. labelled 255).

    Returns:
        Scalar tensor, 0 (with zero gradient) when ``mask`` is empty or the two agree.
    """
    if student.shape != teacher.shape or student.ndim != 4:
        raise InputError(f"keep_loss: student {tuple(student.shape)} and teacher "
                         f"{tuple(teacher.shape)} must be the same (B, C, H, W)")
    if tuple(mask.shape) != (student.shape[0], *student.shape[-2:]):
        raise InputError(f"keep_loss: mask {tuple(mask.shape)} does not match "
                         f"{tuple(student.shape)}")
    log_t = F.log_softmax(teacher.detach().float(), dim=1)
    kl = (log_t.exp() * (log_t - F.log_softmax(student.float(), dim=1))).sum(1)
    return (kl * mask).sum() / mask.sum().clamp(min=1)
