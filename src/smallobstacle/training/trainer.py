"""The training loop of Sec. 4.1: stage 1, the flow network and stage 2, from a config.

One step on a batch of (previous, current) frame pairs, with the parts the ``--stage``
trains (the others run frozen, without gradients):

* **flow** (``flow`` and ``joint``): ``F_c→p`` from the two RGB frames against the
  simulator's ground-truth flow, end-point error over the valid pixels at the flow's 1/4
  grid; frames without a previous one are paired with themselves (zero flow).
* **stage 1** (``1`` and ``joint``): the previous frame's features (no gradient: at run
  time they come from the last step) are propagated by Eq. 1 into the current frame's
  skips, so the decoder learns on what it will see; loss: Eq. 2's pyramid loss over the
  five outputs against the scene classes.
* **stage 2** (``2`` and ``joint``): the input masked by the ROI (Eqs. 3-4): the ground
  truth's ROI, or with probability ``predicted_roi_p`` the ROI of stage 1's prediction,
  as at run time; labels outside the ROI are ignored (the network's output is *others*
  there anyway); Eq. 2's pyramid loss with ``stage2_class_weights``. The ground truth's
  ROI is every pixel not labelled *others* (:func:`label_roi`): an ignored pixel (255) is
  not known to lie outside the road's contour, so it stays in the input, out of the loss.

The ignore label 255 is out of every term: Eq. 2 leaves it out of the sum and of ``N``
(:func:`smallobstacle.training.losses.pyramid_loss`; a score map, or a batch, with no
labelled pixel adds exactly 0 and no gradient), the side outputs' labels are downsampled
nearest-neighbour so 255 stays 255, and the flow term counts only ``flow_valid`` pixels
(none for a pair without a flow file, :mod:`smallobstacle.training.data`).

``--mix DATA:SHARE``: each batch takes :func:`mix_count` of its samples from a second
cache (``mix``: labelled frames, e.g. simulated) and the rest from the training cache,
``SHARE`` of all samples over the run to within one, deterministically
(:func:`batch_samples`); an epoch is then ``floor(N / ((1 - SHARE) · batch))`` steps,
so it still shows each training frame about once.

``--keep W`` (with ``--init``): a frozen copy of the starting model runs beside the one
being trained, and where a pixel's label is 255 (stage 1: scene unknown and not known
to be non-road; stage 2: inside the ROI), :func:`~smallobstacle.training.losses.keep_loss`
pulls the final output towards the starting model's, weight ``W``: the far field, which
geometry labels do not reach, stays as the starting model saw it. It costs the starting
model's forward pass (stage 1 on both frames of the pair, stage 2 on the cut input).

The optimiser (SGD as in the paper, or AdamW), the learning rates of the two stages and
the schedule (the paper's ×0.8 every 50 epochs, or cosine over the run's budget of
epochs or minutes) come from the config's ``train`` section (:class:`TrainConfig`),
augmentation from its ``augment`` section (:class:`smallobstacle.training.augment.Augment`).

Under ``torchrun`` the step runs in :class:`torch.nn.parallel.DistributedDataParallel`
(NCCL on GPUs, gloo on CPUs) and each process takes its share of every epoch through a
:class:`torch.utils.data.DistributedSampler`; only rank 0 writes files. At the end the
buffers (BatchNorm statistics) are broadcast from rank 0 and the replicas compared:
``replica_max_abs_diff`` in the summary is 0 when every process holds the same weights.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from tqdm import tqdm

from smallobstacle.config import check_number, config_section
from smallobstacle.frame import InputError
from smallobstacle.labels import IGNORE, NOT_ROAD, OBSTACLE, OTHERS, ROAD
from smallobstacle.models.preprocess import IMAGENET_MEAN, IMAGENET_STD
from smallobstacle.models.rednet import pad_to_multiple
from smallobstacle.models.two_stage import TwoStageNet, apply_roi, roi_mask
from smallobstacle.training.augment import Augment
from smallobstacle.training.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint
from smallobstacle.training.data import TrainCache
from smallobstacle.training.losses import beyond_road, keep_loss, not_road_loss, pyramid_loss

log = logging.getLogger(__name__)

STAGES = ("1", "2", "flow", "joint")
OPTIMIZERS = ("sgd", "adamw")
SCHEDULES = ("step", "cosine")


@dataclass(frozen=True)
class TrainConfig:
    """The ``train`` section of a config (defaults: the paper's scheme, Sec. 4.1)."""

    optimizer: str = "sgd"          # "sgd" (the paper) or "adamw"
    lr_stage1: float = 0.002        # stage 1 and the flow network
    lr_stage2: float = 0.0002
    momentum: float = 0.9           # SGD
    weight_decay: float = 0.0001
    schedule: str = "step"          # "step": ×step_gamma every step_epochs; "cosine"
    step_epochs: int = 50
    step_gamma: float = 0.8
    warmup_steps: int = 0           # linear warm-up of the learning rates
    batch_size: int = 10            # per process
    epochs: int = 100               # budget unless --epochs / --minutes
    stage2_class_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    predicted_roi_p: float = 0.5    # chance that stage 2 trains on stage 1's predicted ROI
    stage2_crops: bool = False      # --stage 2 on the ROI cut-outs of training.crops
    flow_loss_weight: float = 0.5
    checkpoint_minutes: float = 5.0
    val_frames: int = 48            # frames of --val scored at each checkpoint
    seed: int = 0

    def __post_init__(self) -> None:
        if self.optimizer not in OPTIMIZERS:
            raise InputError(f"config train.optimizer {self.optimizer!r}: expected one of "
                             f"{', '.join(OPTIMIZERS)}")
        if self.schedule not in SCHEDULES:
            raise InputError(f"config train.schedule {self.schedule!r}: expected one of "
                             f"{', '.join(SCHEDULES)}")
        for key in ("lr_stage1", "lr_stage2", "step_gamma", "checkpoint_minutes"):
            check_number(f"train.{key}", getattr(self, key), 0)
        for key in ("momentum", "predicted_roi_p"):
            check_number(f"train.{key}", getattr(self, key), 0, 1, low_inclusive=True,
                         high_inclusive=True)
        for key in ("weight_decay", "flow_loss_weight"):
            check_number(f"train.{key}", getattr(self, key), 0, low_inclusive=True)
        for key in ("step_epochs", "batch_size", "epochs", "val_frames"):
            check_number(f"train.{key}", getattr(self, key), 1, low_inclusive=True,
                         integer=True)
        check_number("train.warmup_steps", self.warmup_steps, 0, low_inclusive=True,
                     integer=True)
        check_number("train.seed", self.seed, 0, low_inclusive=True, integer=True)
        if not isinstance(self.stage2_crops, bool):
            raise InputError(f"config train.stage2_crops: expected true or false, got "
                             f"{self.stage2_crops!r}")
        w = self.stage2_class_weights
        if isinstance(w, str) or not isinstance(w, list | tuple) or len(w) != 3:
            raise InputError(f"config train.stage2_class_weights: expected 3 numbers, got {w!r}")
        for x in w:
            check_number("train.stage2_class_weights", x, 0)


def check_keep(keep: float) -> None:
    """``--keep``'s weight: finite and >= 0 (0: off), else an InputError."""
    if not (math.isfinite(keep) and keep >= 0.0):
        raise InputError(f"--keep {keep}: expected a weight >= 0")


def train_config(cfg: dict | None) -> TrainConfig:
    """The typed ``train`` section (unknown keys and bad values are an InputError)."""
    tc = config_section(TrainConfig, (cfg or {}).get("train"), "train")
    return dataclasses.replace(tc, stage2_class_weights=tuple(float(x) for x in
                                                              tc.stage2_class_weights))


def augment_config(cfg: dict | None, size: tuple[int, int]) -> Augment:
    """The typed ``augment`` section, cropping to the network's input ``size``."""
    values = dict((cfg or {}).get("augment") or {})
    for key in ("scale", "blur_lengths"):
        if isinstance(values.get(key), list):
            values[key] = tuple(values[key])
    return dataclasses.replace(config_section(Augment, values, "augment"), out_size=size)


# ----------------------------------------------------------------------------- batches
def to_batch(samples: list[dict], device: torch.device) -> dict[str, Tensor]:
    """Augmented samples → network tensors (the normalisation of
    :func:`smallobstacle.models.preprocess.to_tensors`, batched): ``rgb``/``rgb_prev``
    ``(B,3,h,w)``, ``depth``/``depth_prev`` ``(B,1,h,w)`` metres, ``hha``/``hha_prev``
    ``(B,3,h,w)`` ImageNet-normalised (when the samples carry HHA), ``scene``/``label``
    ``(B,h,w)`` int64, ``flow`` ``(B,2,h,w)``, ``flow_valid`` ``(B,h,w)`` bool. A sample
    without a previous frame is its own previous frame, with zero flow everywhere valid."""
    def stack(key: str, fallback: str | None = None) -> np.ndarray:
        return np.stack([s[key] if key in s else s[fallback] for s in samples])

    mean, std = IMAGENET_MEAN * 255, IMAGENET_STD * 255
    out = {}
    for key in ("rgb", "rgb_prev"):
        rgb = (stack(key, "rgb").astype(np.float32) - mean) / std
        out[key] = torch.from_numpy(rgb.transpose(0, 3, 1, 2).copy())
    for key in ("depth", "depth_prev"):
        out[key] = torch.from_numpy(stack(key, "depth")[:, None].astype(np.float32))
    if "hha" in samples[0]:
        for key in ("hha", "hha_prev"):
            hha = (stack(key, "hha").astype(np.float32) - mean) / std
            out[key] = torch.from_numpy(hha.transpose(0, 3, 1, 2).copy())
    h, w = samples[0]["rgb"].shape[:2]
    flows = [s.get("flow", np.zeros((h, w, 2), np.float32)) for s in samples]
    valid = [s.get("flow_valid", np.ones((h, w), bool)) for s in samples]
    out["flow"] = torch.from_numpy(np.stack(flows).transpose(0, 3, 1, 2).copy())
    out["flow_valid"] = torch.from_numpy(np.stack(valid))
    out["scene"] = torch.from_numpy(stack("scene").astype(np.int64))
    out["label"] = torch.from_numpy(stack("label").astype(np.int64))
    return {k: v.to(device) for k, v in out.items()}


def normalise_depth(batch: dict[str, Tensor], max_depth: float,
                    encoding: str = "depth") -> None:
    """The depth branches' inputs in place, as ``to_tensors`` gives them: depth in metres
    → ``min(d / max_depth, 1)``; with ``encoding="hha"`` the HHA tensors take their place."""
    for key in ("depth", "depth_prev"):
        if encoding == "hha":
            batch[key] = batch[key.replace("depth", "hha")]
        else:
            batch[key] = torch.clamp(torch.nan_to_num(batch[key]) / max_depth, max=1.0)


def label_roi(label: Tensor) -> Tensor:
    """The ground truth's ROI (Eq. 3) from a stage-2 label map ``(B, H, W)`` → bool: every
    pixel not *others*; an ignored pixel (255) stays inside (it may lie inside the road's
    contour; its loss is ignored anyway, its input is not cut)."""
    return label != OTHERS


def mix_count(step: int, batch: int, share: float) -> int:
    """How many of batch ``step``'s ``batch`` samples (``step`` counted from 0 over the run)
    come from the ``--mix`` data: ``M(step + 1) - M(step)`` with ``M(k) = round(k · share ·
    batch)`` (halves up), so the first ``k`` batches hold ``M(k)`` mix samples in all, the
    asked share to within one sample however small the batch (share 0.3 at batch 2:
    1, 0, 1, 0, 1, 1, 0, 1, 0, 1: 6 of 20 samples; share 0.5 at batch 4: 2 in every
    batch). No randomness: the count depends on the step alone."""
    def upto(k: int) -> int:
        return math.floor(k * share * batch + 0.5)
    return upto(step + 1) - upto(step)


def mix_total(steps: int, batch: int, share: float) -> int:
    """``M(steps)``: the mix samples of the first ``steps`` batches (:func:`mix_count`)."""
    return math.floor(steps * share * batch + 0.5)


def flow_target(flow: Tensor, valid: Tensor, grid: tuple[int, int], factor: int
                ) -> tuple[Tensor, Tensor]:
    """Ground-truth flow ``(B,2,H,W)`` px and validity ``(B,H,W)`` → the flow network's grid
    ``(B,2,h,w)`` in its own pixels (valid-weighted mean over each ``factor``² cell, divided
    by ``factor``) and ``(B,h,w)`` weights (fraction of valid pixels in the cell)."""
    hp, wp = grid[0] * factor, grid[1] * factor
    pad = (0, wp - flow.shape[-1], 0, hp - flow.shape[-2])
    v = F.pad(valid[:, None].float(), pad)
    f = F.pad(flow * valid[:, None], pad)
    weight = F.avg_pool2d(v, factor)
    mean = F.avg_pool2d(f, factor) / weight.clamp(min=1e-6)
    return mean / factor, weight[:, 0]


class TrainStep(nn.Module):
    """One forward pass of the training losses (a module, so DDP can wrap it)."""

    def __init__(self, net: TwoStageNet, stage: str, tc: TrainConfig,
                 teacher: TwoStageNet | None = None, keep: float = 0.0) -> None:
        super().__init__()
        self.net, self.stage, self.tc, self.keep = net, stage, tc, keep
        self.teacher = teacher  # --keep's starting model, frozen
        if teacher is not None:
            teacher.eval().requires_grad_(False)
        self.register_buffer("class_weights", torch.tensor(tc.stage2_class_weights))

    def forward(self, batch: dict[str, Tensor], use_predicted_roi: Tensor
                ) -> dict[str, Tensor]:
        net, stage = self.net, self.stage
        size = tuple(batch["rgb"].shape[-2:])
        losses: dict[str, Tensor] = {}
        train1 = stage in ("1", "joint")
        train_flow = stage in ("flow", "joint") and net.flow is not None
        if self.training:  # frozen parts run as at inference (BatchNorm statistics kept)
            for name, trained in (("stage1", train1), ("flow", train_flow),
                                  ("stage2", stage in ("2", "joint"))):
                part = getattr(net, name)
                if part is not None:
                    part.train(trained)
        need1 = train1 or (stage in ("2", "joint") and bool(use_predicted_roi.any()))
        teacher = self.teacher if self.keep > 0 else None
        far = None  # --keep's pixels beyond the labelled road, both stages
        if teacher is not None:
            teacher.eval()
            far = beyond_road(batch["label"], ROAD)

        skips = t_skips = None  # propagated skips of the net and of --keep's teacher
        if net.flow is not None and (train1 or train_flow or need1):
            with torch.set_grad_enabled(train_flow or train1):
                rgb_c, rgb_p = pad_to_multiple(batch["rgb"]), pad_to_multiple(batch["rgb_prev"])
                flow, scales = net.flow(rgb_c, rgb_p)
            if train_flow:
                target, weight = flow_target(batch["flow"], batch["flow_valid"],
                                             tuple(flow.shape[-2:]),
                                             rgb_c.shape[-1] // flow.shape[-1])
                epe = torch.linalg.vector_norm(flow - target, dim=1)
                losses["flow"] = (epe * weight).sum() / weight.sum().clamp(min=1.0)
            if train1 or need1:
                with torch.no_grad():  # at run time the previous features come from the last step
                    prev = net.stage1.encode(batch["rgb_prev"], batch["depth_prev"])
                from smallobstacle.models.flow import propagate

                with torch.set_grad_enabled(train1):
                    skips = propagate(net.stage1.skip_features(prev), flow, scales or None)
                if teacher is not None and train1:
                    with torch.no_grad():
                        t_prev = teacher.stage1.encode(batch["rgb_prev"], batch["depth_prev"])
                        t_skips = propagate(teacher.stage1.skip_features(t_prev), flow.detach(),
                                            [s.detach() for s in scales] if scales else None)
        outputs1 = None
        if train1 or need1:
            with torch.set_grad_enabled(train1):
                features = net.stage1.encode(batch["rgb"], batch["depth"])
                outputs1 = net.stage1.decode(features, skips, size=size, side_outputs=train1)
            if train1:
                scene = batch["scene"]
                # known not road (NOT_ROAD), or scene unknown but stage 2 says obstacle /
                # others: not road, whatever the class (losses.py)
                not_road = (scene == NOT_ROAD) | ((scene == IGNORE) & (
                    (batch["label"] == OBSTACLE) | (batch["label"] == OTHERS)))
                losses["stage1"] = pyramid_loss(outputs1, scene.masked_fill(
                    scene == NOT_ROAD, IGNORE))
                if bool(not_road.any()):
                    losses["stage1"] = losses["stage1"] + not_road_loss(
                        outputs1, not_road, net.road_class_ids)
                if teacher is not None:
                    with torch.no_grad():
                        t_out1 = teacher.stage1.decode(
                            teacher.stage1.encode(batch["rgb"], batch["depth"]),
                            t_skips, size=size,
                            side_outputs=False)[0]
                    losses["keep"] = keep_loss(outputs1[0], t_out1,
                                               (scene == IGNORE) & ~not_road & far)

        if stage in ("2", "joint"):
            label = batch["label"]
            roi = label_roi(label)  # ground truth: inside the road contour (or unknown)
            if outputs1 is not None and bool(use_predicted_roi.any()):
                scene = outputs1[0].detach().argmax(1).to(torch.uint8).cpu().numpy()
                predicted = torch.from_numpy(np.stack([roi_mask(s, net.road_class_ids)
                                                       for s in scene])).to(roi.device)
                roi = torch.where(use_predicted_roi.view(-1, 1, 1), predicted.bool(), roi)
            target = torch.where(roi, label, torch.full_like(label, IGNORE))
            rgb, depth = apply_roi(batch["rgb"], batch["depth"], roi[:, None])
            features2 = net.stage2.encode(rgb, depth)
            outputs2 = net.stage2.decode(features2, size=size, side_outputs=True)
            losses["stage2"] = pyramid_loss(outputs2, target, weight=self.class_weights)
            if teacher is not None:
                with torch.no_grad():
                    t_out2 = teacher.stage2.decode(teacher.stage2.encode(rgb, depth), size=size,
                                                   side_outputs=False)[0]
                kept = keep_loss(outputs2[0], t_out2, roi & (label == IGNORE) & far)
                losses["keep"] = losses.get("keep", 0.0) + kept
        if not losses:
            raise InputError(f"--stage {stage}: nothing to train with this config (no flow net?)")
        weights = {"flow": self.tc.flow_loss_weight, "keep": self.keep}
        total = sum(losses[k] * weights.get(k, 1.0) for k in losses)
        losses["total"] = total
        return losses


# -------------------------------------------------------------------------- schedule
def learning_rate_factor(tc: TrainConfig, step: int, epoch_progress: float,
                         budget_progress: float) -> float:
    """The schedule's multiplier of the base learning rates (warm-up included).

    ``epoch_progress``: epochs done (fractional); ``budget_progress``: 0-1, the larger of
    epochs done / epoch budget and minutes done / minute budget."""
    warm = min(1.0, (step + 1) / tc.warmup_steps) if tc.warmup_steps else 1.0
    if tc.schedule == "step":  # the paper: ×0.8 every 50 epochs
        return warm * tc.step_gamma ** math.floor(epoch_progress / tc.step_epochs)
    return warm * 0.5 * (1.0 + math.cos(math.pi * min(1.0, budget_progress)))


def parameter_groups(net: TwoStageNet, stage: str, tc: TrainConfig) -> list[dict]:
    """Optimiser groups of the parts ``stage`` trains; the others get requires_grad False."""
    parts = {"stage1": stage in ("1", "joint"), "flow": stage in ("flow", "joint", "1"),
             "stage2": stage in ("2", "joint")}
    if stage == "1":  # stage 1 alone keeps the flow network it was given
        parts["flow"] = False
    groups = []
    for name, trained in parts.items():
        module = getattr(net, name)
        if module is None:
            continue
        for p in module.parameters():
            p.requires_grad_(trained)
        if trained:
            lr = tc.lr_stage2 if name == "stage2" else tc.lr_stage1
            groups.append({"params": list(module.parameters()), "lr": lr, "base_lr": lr,
                           "name": name})
    return groups


def make_optimizer(groups: list[dict], tc: TrainConfig) -> torch.optim.Optimizer:
    if tc.optimizer == "sgd":
        return torch.optim.SGD(groups, momentum=tc.momentum, weight_decay=tc.weight_decay)
    return torch.optim.AdamW(groups, weight_decay=tc.weight_decay)


# ------------------------------------------------------------------------ validation
@torch.no_grad()
def validate(net: TwoStageNet, cache: TrainCache, frames: int, max_depth: float,
             device: torch.device, encoding: str = "depth") -> dict[str, float]:
    """Scores on the first ``frames`` frames of ``cache`` spread over it, run as at
    inference (no propagation, stage 2 on stage 1's ROI): ``miou1``, ``road_iou``,
    ``obstacle_iou`` (stage 2, after the ROI), fractions 0-1."""
    from smallobstacle.evaluation.metrics import ConfusionMatrix
    from smallobstacle.models.two_stage import stage2_classes

    was_training = net.training
    net.eval()
    anchors = cache.anchors
    index = anchors[np.linspace(0, len(anchors) - 1, min(frames, len(anchors))).astype(int)]
    n1 = net.stage1.num_classes
    cm1, cm2 = ConfusionMatrix(n1), ConfusionMatrix(3)
    for i in index:
        s = cache.sample(int(i))
        batch = to_batch([s], device)
        normalise_depth(batch, max_depth, encoding)
        out = net(batch["rgb"], batch["depth"])
        scene = out.stage1.argmax(1)[0].cpu().numpy().astype(np.uint8)
        cm1.update(scene, np.where(s["scene"] == NOT_ROAD, IGNORE, s["scene"]))
        cm2.update(stage2_classes(out.stage2[0], out.roi[0]), s["label"])
    net.train(was_training)
    iou2 = cm2.iou()
    present = cm1.matrix.sum(1) > 0  # the classes of these frames' ground truth
    miou1 = float(np.nanmean(cm1.iou()[present])) if present.any() else float("nan")
    return {"miou1": miou1, "road_iou": float(iou2[0]), "obstacle_iou": float(iou2[1])}


@torch.no_grad()
def validate_crops(net: TwoStageNet, cache, frames: int, max_depth: float,
                   device: torch.device, encoding: str = "depth") -> dict[str, float]:
    """Stage 2 alone on ``frames`` ROI cut-outs of a
    :class:`~smallobstacle.training.crops.CropCache` spread over it, on their true ROI:
    ``road_iou``, ``obstacle_iou`` (``miou1`` NaN: stage 1 does not run)."""
    from smallobstacle.evaluation.metrics import ConfusionMatrix
    from smallobstacle.models.two_stage import stage2_classes

    was_training = net.training
    net.eval()
    cm2 = ConfusionMatrix(3)
    for i in np.linspace(0, len(cache) - 1, min(frames, len(cache))).astype(int):
        s = cache.sample(int(i))
        batch = to_batch([s], device)
        normalise_depth(batch, max_depth, encoding)
        roi = label_roi(s["label"])
        logits = net.segment2(batch["rgb"], batch["depth"],
                              torch.from_numpy(roi)[None, None].float().to(device))
        cm2.update(stage2_classes(logits[0], roi), s["label"])
    net.train(was_training)
    iou2 = cm2.iou()
    return {"miou1": float("nan"), "road_iou": float(iou2[0]), "obstacle_iou": float(iou2[1])}


# ------------------------------------------------------------------------------- loop
def distributed() -> tuple[int, int]:
    """``(rank, world_size)`` from torchrun's environment (``(0, 1)`` otherwise)."""
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def _rng_state(rng: np.random.Generator) -> dict:
    return rng.bit_generator.state


def batch_samples(cache: TrainCache, order: np.ndarray, mix: TrainCache | None, state: dict,
                  batch: int, mix_share: float, seed: list[int]) -> tuple[list[dict], int]:
    """The samples of the batch at ``state``'s step and epoch position, and how many of
    them come from ``mix``: :func:`mix_count` from ``mix``, the rest from ``order`` (this
    epoch's shuffled training frames, taken in turn, wrapping round at its end), both
    read off the step alone, so a resumed run draws what the uninterrupted one would.
    The mix frames are taken in turn from a permutation per pass over them, drawn with
    ``seed + [1, pass]``."""
    step, position = state["step"], state["position"]
    if not mix_share:
        b0 = position * batch
        return [cache.sample(i) for i in order[b0:b0 + batch]], 0
    epoch_start = step - position
    mixed = mix_count(step, batch, mix_share)
    first = position * batch - (mix_total(step, batch, mix_share)
                                - mix_total(epoch_start, batch, mix_share))
    picked = [cache.sample(int(order[(first + j) % len(order)]))
              for j in range(batch - mixed)]
    anchors, done = mix.anchors, mix_total(step, batch, mix_share)
    for j in range(done, done + mixed):
        sweep = np.random.default_rng([*seed, 1, j // len(anchors)]).permutation(anchors)
        picked.append(mix.sample(int(sweep[j % len(anchors)])))
    return picked, mixed


def train(config: dict, net: TwoStageNet, cache: TrainCache, out: Path, stage: str = "joint",
          epochs: int | None = None, minutes: float | None = None, resume: bool = False,
          val: TrainCache | None = None, device: str = "cpu", progress: bool = True,
          on_checkpoint=None, mix: TrainCache | None = None, mix_share: float = 0.0,
          keep: float = 0.0) -> dict:
    """Train ``net`` on ``cache`` and write checkpoints, ``metrics.csv``, ``curves.png``
    and ``model.safetensors`` into ``out``; returns the summary (also ``summary.json``).

    ``epochs`` / ``minutes``: the budget (the first reached ends the run; default the
    config's ``train.epochs``). ``resume``: continue from ``out``'s checkpoint.
    ``on_checkpoint(state)``: called after each checkpoint (rank 0), e.g. to export.
    ``mix``, ``mix_share``: ``--mix``'s cache (of the same kind as ``cache``) and the share
    of every batch's samples it gives (:func:`mix_count`; 0 <= share < 1).
    ``keep``: ``--keep``'s weight (0: off); a frozen copy of ``net`` as passed in (the
    starting model, taken before any checkpoint is loaded) is the term's teacher.
    """
    from smallobstacle.models.config import model_config

    if stage not in STAGES:
        raise InputError(f"--stage {stage!r}: expected one of {', '.join(STAGES)}")
    from smallobstacle.training.crops import CropCache

    tc = train_config(config)
    mc = model_config(config)
    crops = isinstance(cache, CropCache)  # stage 2 on the ROI cut-outs, the true ROI
    if crops and stage != "2":
        raise InputError(f"--stage {stage}: the ROI cut-outs train stage 2 only (--stage 2)")
    augment = augment_config(config, cache.size if crops else mc.size)
    roi_p = 0.0 if crops else tc.predicted_roi_p  # no stage-1 ROI is cut with the cut-outs
    if not 0.0 <= mix_share < 1.0:
        raise InputError(f"--mix share {mix_share}: expected 0 <= SHARE < 1")
    if mix_share and (mix is None or isinstance(mix, CropCache) != crops):
        raise InputError("--mix: its data must be cached like --data (frames or cut-outs)")
    check_keep(keep)
    epochs = epochs if epochs is not None else (None if minutes else tc.epochs)
    rank, world = distributed()
    dev = torch.device(device)
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if dev.type == "cuda" else "gloo")
    net.to(dev).train()
    teacher = copy.deepcopy(net) if keep > 0 else None  # before a checkpoint is loaded
    step_module = TrainStep(net, stage, tc, teacher, keep).to(dev)
    optimizer = make_optimizer(parameter_groups(net, stage, tc), tc)
    model = step_module
    if world > 1:
        model = nn.parallel.DistributedDataParallel(step_module, find_unused_parameters=True)

    state = {"epoch": 0, "position": 0, "step": 0, "elapsed_s": 0.0, "images": 0,
             "rng": None, "stage": stage, "mix_share": mix_share, "mix_images": 0,
             "keep": keep}
    checkpoint = latest_checkpoint(out) if resume else None
    if resume and checkpoint is None:
        raise InputError(f"{out}: --resume, but no checkpoint there")
    if checkpoint is not None:
        saved = load_checkpoint(checkpoint, net, optimizer)
        if saved.get("mix_share", 0.0) != mix_share:
            raise InputError(f"{checkpoint}: a run with --mix share "
                             f"{saved.get('mix_share', 0.0)}; resume it with that share")
        if saved.get("keep", 0.0) != keep:
            raise InputError(f"{checkpoint}: a run with --keep {saved.get('keep', 0.0)}; "
                             f"resume it with that weight")
        state.update(saved)
        if state.get("stage") != stage:
            raise InputError(f"{checkpoint}: a --stage {state.get('stage')} run; resume it "
                             f"with that --stage")
        log.info("resumed from %s (epoch %d, step %d)", checkpoint, state["epoch"],
                 state["step"])
    rng = np.random.default_rng([tc.seed, rank])
    if state["rng"] is not None:
        rng.bit_generator.state = state["rng"]

    from torch.utils.data import DistributedSampler

    anchors = cache.anchors
    sampler = DistributedSampler(range(len(anchors)), num_replicas=world, rank=rank,
                                 shuffle=True, seed=tc.seed, drop_last=True)
    # with --mix an epoch still shows each training frame about once
    per_epoch = (len(sampler) // tc.batch_size if not mix_share else
                 math.floor(len(sampler) / ((1.0 - mix_share) * tc.batch_size)))
    if per_epoch < 1:
        raise InputError(f"{len(anchors)} frames for {world} process(es): fewer than one batch "
                         f"of {tc.batch_size}; lower train.batch_size")
    csv_path = out / "metrics.csv"
    fields = ["step", "epoch", "elapsed_s", "lr", "images_per_s", "total", "stage1", "flow",
              "stage2", "keep", "val_miou1", "val_road_iou", "val_obstacle_iou"]
    if rank == 0 and not csv_path.exists():
        with open(csv_path, "w", newline="") as f:
            csv.writer(f).writerow(fields)
    elif rank == 0:  # resumed: keep the columns the run started with
        with open(csv_path, newline="") as f:
            fields = next(csv.reader(f), None) or fields
    start_elapsed, t_start = state["elapsed_s"], time.perf_counter()
    last_checkpoint = time.perf_counter()
    running: dict[str, list[float]] = {}
    bar = tqdm(total=(epochs or 0) * per_epoch or None, initial=state["step"], unit="step",
               desc=f"train --stage {stage}", disable=not progress or rank != 0)

    def elapsed() -> float:
        return start_elapsed + time.perf_counter() - t_start

    def budget_progress() -> float:
        done = state["epoch"] + state["position"] / per_epoch
        p = [done / epochs] if epochs else []
        if minutes:
            p.append(elapsed() / (60.0 * minutes))
        return max(p)

    def write_checkpoint(final: bool = False) -> None:
        nonlocal running
        state["elapsed_s"], state["rng"] = elapsed(), _rng_state(rng)
        if rank != 0:
            return
        row = {"step": state["step"], "epoch": round(state["epoch"] + state["position"]
                                                     / per_epoch, 3),
               "elapsed_s": round(state["elapsed_s"], 1),
               "lr": optimizer.param_groups[0]["lr"],
               "images_per_s": round(state["images"] / max(state["elapsed_s"], 1e-9), 3)}
        row.update({k: round(float(np.mean(v)), 5) for k, v in running.items()})
        if val is not None:
            check = validate_crops if isinstance(val, CropCache) else validate
            scores = check(net, val, tc.val_frames, mc.max_depth, dev, mc.depth_encoding)
            row.update({f"val_{k}": round(v, 4) for k, v in scores.items()})
        with open(csv_path, "a", newline="") as f:
            csv.DictWriter(f, fields).writerow({k: row.get(k, "") for k in fields})
        running = {}
        save_checkpoint(out, net, optimizer, state)
        from smallobstacle.segmenters.network import save_model

        save_model(net, config, out / "model.safetensors")
        plot_curves(csv_path, out / "curves.png")
        if on_checkpoint is not None:
            on_checkpoint(state)
        log.info("checkpoint at step %d%s", state["step"], " (final)" if final else "")

    stopped = "budget"
    try:
        while epochs is None or state["epoch"] < epochs:
            sampler.set_epoch(state["epoch"])
            order = anchors[list(iter(sampler))]
            while state["position"] < per_epoch:
                if minutes and elapsed() >= 60.0 * minutes:
                    raise StopIteration
                factor = learning_rate_factor(tc, state["step"], state["epoch"] +
                                              state["position"] / per_epoch, budget_progress())
                for g in optimizer.param_groups:
                    g["lr"] = g["base_lr"] * factor
                now = augment.at(budget_progress())  # augment.ramp: grown over the budget
                picked, mixed = batch_samples(cache, order, mix, state, tc.batch_size,
                                              mix_share, [tc.seed, rank])
                samples = [now(sample, rng) for sample in picked]
                batch = to_batch(samples, dev)
                normalise_depth(batch, mc.max_depth, mc.depth_encoding)
                use_predicted = torch.from_numpy(rng.random(len(samples)) < roi_p)
                losses = model(batch, use_predicted.to(dev))
                optimizer.zero_grad(set_to_none=True)
                losses["total"].backward()
                optimizer.step()
                if not torch.isfinite(losses["total"]):
                    raise InputError(f"the loss became {float(losses['total'])} at step "
                                     f"{state['step']}; lower the learning rates")
                for k, v in losses.items():
                    running.setdefault(k, []).append(float(v.detach()))
                state["position"] += 1
                state["step"] += 1
                state["images"] += len(samples) * world
                state["mix_images"] += mixed * world
                bar.update(1)
                bar.set_postfix(loss=f"{float(losses['total'].detach()):.3f}", lr=f"{factor:.2g}")
                if time.perf_counter() - last_checkpoint >= 60.0 * tc.checkpoint_minutes:
                    write_checkpoint()
                    last_checkpoint = time.perf_counter()
            state["epoch"] += 1
            state["position"] = 0
    except StopIteration:
        stopped = "minutes"
    bar.close()
    diff = 0.0
    if world > 1:  # BatchNorm statistics are per process: take rank 0's, then compare
        for b in net.buffers():
            torch.distributed.broadcast(b, 0)
        flat = torch.cat([t.detach().float().flatten() for t in net.state_dict().values()])
        gathered = [torch.empty_like(flat) for _ in range(world)]
        torch.distributed.all_gather(gathered, flat)
        diff = max(float((g - gathered[0]).abs().max()) for g in gathered)
    write_checkpoint(final=True)
    summary = {"stage": stage, "steps": state["step"], "epochs": round(
        state["epoch"] + state["position"] / per_epoch, 3), "stopped_by": stopped,
        "elapsed_s": round(state["elapsed_s"], 1), "images": state["images"],
        "images_per_s": round(state["images"] / max(state["elapsed_s"], 1e-9), 3),
        "world_size": world, "replica_max_abs_diff": diff}
    if mix is not None:  # --mix: the share asked and the samples drawn from its data
        summary.update(mix_share=mix_share, mix_images=state["mix_images"])
    if keep:
        summary.update(keep=keep)
    if rank == 0:
        (out / "summary.json").write_text(json.dumps(summary, indent=1))
    net.eval()
    return summary


def plot_curves(csv_path: Path, png_path: Path) -> None:
    """The losses and validation scores of ``metrics.csv`` against training time, as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    t = [float(r["elapsed_s"]) / 60 for r in rows]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.6))
    for key in ("total", "stage1", "stage2", "flow", "keep"):
        ys = [float(r[key]) if r.get(key) else np.nan for r in rows]
        if not all(np.isnan(ys)):
            ax1.plot(t, ys, marker=".", label=key)
    ax1.set(xlabel="training time (min)", ylabel="loss (mean since last point)", yscale="log")
    for key, name in (("val_miou1", "stage-1 mIoU"), ("val_road_iou", "road IoU"),
                      ("val_obstacle_iou", "obstacle IoU")):
        ys = [float(r[key]) if r.get(key) else np.nan for r in rows]
        if not all(np.isnan(ys)):
            ax2.plot(t, ys, marker=".", label=name)
    ax2.set(xlabel="training time (min)", ylabel="validation (no --val: empty)", ylim=(0, 1))
    for ax in (ax1, ax2):
        if ax.get_legend_handles_labels()[0]:
            ax.legend()
    fig.tight_layout()
    tmp = png_path.with_name(png_path.name + ".tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(png_path)


__all__ = ["STAGES", "TrainConfig", "TrainStep", "augment_config", "batch_samples", "check_keep",
           "flow_target", "label_roi", "learning_rate_factor", "mix_count", "mix_total",
           "plot_curves", "train", "train_config"]
