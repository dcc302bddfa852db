"""Flow-guided feature propagation (paper Sec. 3.1, Eq. 1; Deep Feature Flow, Zhu et al. 2017).

The paper estimates the flow field ``F_c→p`` between the previous frame ``I_p`` and the
current frame ``I_c`` with Deep Feature Flow's FlowNet-inception and propagates the
previous frame's encoder features to the current frame:

    f_c(x) = S_c→p(x) · Σ_i B(i, x + F_c→p(x)) f_p(i)                          (Eq. 1)

with ``B`` the bilinear kernel and ``S_c→p`` a per-pixel, per-channel scale function.

:class:`FlowNet` is a light FlowNetS-style encoder–decoder sized for two CPU cores
(0.45 M parameters with the compact config's MobileNetV3-Small skips, 0.46 M with
ResNet-18's; 0.7 GFLOP at 320×240; its latency is in docs/benchmarks.md): the two RGB
frames, stacked to 6 channels, are read at ``input_scale`` (1/2) of the frame; four stride-2
stages reach 1/32 of the frame, and a decoder refines the flow coarse-to-fine (each
level predicts a residual on the upsampled coarser flow, as FlowNetS's refinement) up
to 1/4 of the frame. One 1×1 head per propagated feature level predicts
``S_c→p = exp(head)``, positive by construction and exactly 1 at initialisation (the
head starts at zero), as does the flow (zero-initialised predictors): an untrained
FlowNet propagates features unchanged.

Units and conventions, used by :func:`warp` and everything that calls it:

* ``flow`` is ``(B, 2, H, W)``, channels ``[dx, dy]``, in pixels *of the grid it is
  sampled on* (its own ``H × W``), and points from the current frame to the previous
  one: current pixel ``x`` takes its value from the previous frame at ``x + F(x)``.
* Resizing a flow map to ``h × w`` interpolates it bilinearly and multiplies ``dx`` by
  ``w / W`` and ``dy`` by ``h / H``; both resizing and sampling use
  ``align_corners=False`` (pixel ``i`` covers ``[i, i + 1)`` and its centre is
  ``i + 0.5``), so a displacement means the same physical shift at every scale.
* Samples falling outside the previous feature map take the nearest border value
  (``padding_mode="border"``): newly revealed content gets its neighbour's features,
  not zeros.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from smallobstacle.config import check_number, config_section
from smallobstacle.frame import InputError

# network: the flow network's estimate; motion: the camera's motion where consecutive
# frames carry poses (smallobstacle.geometry.motion_flow), else the network's; auto: the
# same as motion, without the notice that a stream has no poses
FLOW_SOURCES = ("network", "motion", "auto")


@dataclass(frozen=True)
class FlowConfig:
    """The ``model.flow`` section of a config.

    ``scene_cut``: the mean absolute difference, in 0–1 intensity, between the current
    frame and the previous one warped by the estimated flow (:func:`photometric_error`),
    above which the Segmenter treats the frame as a scene cut and does not propagate.
    """

    enabled: bool = True      # False: stage 1 is plain RedNet, no flow network
    width: int = 24           # FlowNet first-stage channels
    input_scale: float = 0.5  # frames are read at this fraction of the network input
    scene_cut: float = 0.15   # photometric error threshold, 0-1 intensity
    propagate: bool = True    # False: the trained flow net is not used at run time (ablation)
    source: str = "auto"      # the flow propagated: network | motion | auto (FLOW_SOURCES)


def flow_config(values: dict | None) -> FlowConfig:
    """Typed ``model.flow`` (``ModelConfig.flow``, a mapping); unknown keys are an error."""
    cfg = config_section(FlowConfig, values, "model.flow")
    if not isinstance(cfg.enabled, bool):
        raise InputError(f"config model.flow.enabled: expected true or false, got {cfg.enabled!r}")
    if not isinstance(cfg.propagate, bool):
        raise InputError(f"config model.flow.propagate: expected true or false, got "
                         f"{cfg.propagate!r}")
    if cfg.source not in FLOW_SOURCES:
        raise InputError(f"config model.flow.source: expected one of {', '.join(FLOW_SOURCES)}, "
                         f"got {cfg.source!r}")
    check_number("model.flow.width", cfg.width, 1, low_inclusive=True, integer=True)
    check_number("model.flow.input_scale", cfg.input_scale, 0, 1, high_inclusive=True)
    check_number("model.flow.scene_cut", cfg.scene_cut, 0)
    return cfg


def resize_flow(flow: Tensor, size: tuple[int, int]) -> Tensor:
    """Flow ``(B, 2, H, W)`` in its own pixels → ``(B, 2, h, w)`` in pixels of ``size``.

    Bilinear resizing (``align_corners=False``) and value rescaling by ``w / W`` (dx) and
    ``h / H`` (dy).
    """
    h, w = int(size[0]), int(size[1])
    big_h, big_w = flow.shape[-2], flow.shape[-1]
    if (h, w) != (big_h, big_w):
        flow = F.interpolate(flow, size=(h, w), mode="bilinear", align_corners=False)
    ratio = torch.tensor([w / big_w, h / big_h], dtype=flow.dtype, device=flow.device)
    return flow * ratio.view(1, 2, 1, 1)


def warp(features: Tensor, flow: Tensor, scale: Tensor | None = None) -> Tensor:
    """Propagate previous-frame ``features`` to the current frame by ``flow`` (Eq. 1).

    Args:
        features: ``(B, C, h, w)`` float, the previous frame's feature map ``f_p``.
        flow: ``(B, 2, H, W)`` float ``F_c→p``, ``[dx, dy]`` in pixels of its own grid; it
            is resized to ``h × w`` with :func:`resize_flow`.
        scale: optional ``(B, C, H', W')`` positive ``S_c→p``, resized bilinearly to
            ``h × w``; ``None`` means 1.

    Returns:
        ``(B, C, h, w)``: ``S(x) · Σ_i B(i, x + F(x)) f_p(i)``, bilinear sampling with
        ``align_corners=False`` and border padding.
    """
    h, w = features.shape[-2], features.shape[-1]
    flow = resize_flow(flow, (h, w))
    # Normalised sampling grid: pixel centre i ↦ (2i + 1) / w - 1, a shift of d px ↦ 2d / w.
    ys = (torch.arange(h, dtype=flow.dtype, device=flow.device) * 2 + 1) / h - 1
    xs = (torch.arange(w, dtype=flow.dtype, device=flow.device) * 2 + 1) / w - 1
    gx = xs.view(1, 1, w) + flow[:, 0] * (2.0 / w)
    gy = ys.view(1, h, 1) + flow[:, 1] * (2.0 / h)
    grid = torch.stack((gx, gy), dim=-1)
    warped = F.grid_sample(features, grid, mode="bilinear", padding_mode="border",
                           align_corners=False)
    if scale is None:
        return warped
    if scale.shape[-2:] != (h, w):
        scale = F.interpolate(scale, size=(h, w), mode="bilinear", align_corners=False)
    return warped * scale


def propagate(prev_skips: Sequence[Tensor], flow: Tensor,
              scales: Sequence[Tensor] | None = None) -> list[Tensor]:
    """Eq. 1 at every level: ``[warp(f, flow, s) for f, s in zip(prev_skips, scales)]``.

    ``prev_skips``: the previous frame's feature maps ``(B, C_l, h_l, w_l)``; ``scales``:
    one ``S_c→p`` per level (``(B, C_l, ·, ·)``) or ``None`` for 1 everywhere.
    """
    if scales is None:
        scales = [None] * len(prev_skips)
    if len(scales) != len(prev_skips):
        raise ValueError(f"{len(prev_skips)} feature levels but {len(scales)} scale maps")
    return [warp(f, flow, s) for f, s in zip(prev_skips, scales, strict=True)]


def photometric_error(rgb_c: Tensor, rgb_p: Tensor, flow: Tensor) -> Tensor:
    """Mean absolute error between ``rgb_c`` and ``rgb_p`` warped by ``flow``; ``(B,)``.

    Both images are read at the flow's resolution (bilinear, ``antialias`` off so the
    same graph exports to ONNX), in the units of the tensors given (the preprocessed
    network input). A large value means the flow does not explain the change: a scene cut.
    """
    size = flow.shape[-2:]
    rgb_c = F.interpolate(rgb_c, size=size, mode="bilinear", align_corners=False)
    rgb_p = F.interpolate(rgb_p, size=size, mode="bilinear", align_corners=False)
    return (rgb_c - warp(rgb_p, flow)).abs().mean(dim=(1, 2, 3))


def _conv(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1), nn.LeakyReLU(0.1, inplace=True))


def _up(x: Tensor, like: Tensor) -> Tensor:
    return F.interpolate(x, size=like.shape[-2:], mode="bilinear", align_corners=False)


class FlowNet(nn.Module):
    """Light FlowNetS-style flow ``F_c→p`` and scale functions ``S_c→p`` (Sec. 3.1).

    Args:
        scale_channels: channels ``C_l`` of each feature level to propagate; one
            ``S_c→p`` head per level. Empty: no scale heads (``S = 1``).
        width: channels of the first stage; the stages have ``w, 2w, 3w, 4w``.
        input_scale: the frames are resized by this factor before the network.

    ``forward(rgb_c, rgb_p)`` takes ``(B, 3, H, W)`` float preprocessed RGB of the current
    and previous frames and returns ``(flow, scales)``: ``flow`` ``(B, 2, h4, w4)`` in
    pixels of that grid (1/4 of the frame: ``H / 4`` when ``H`` divides by 32, see
    :func:`warp` for the units), and ``scales``: for feature level ``l`` a positive
    ``(B, C_l, ⌈H / 2^(l+1)⌉, ⌈W / 2^(l+1)⌉)`` map, the size of the encoder's feature ``l``.
    """

    def __init__(self, scale_channels: Sequence[int] = (), width: int = 24,
                 input_scale: float = 0.5) -> None:
        super().__init__()
        w = width
        self.input_scale = float(input_scale)
        self.scale_channels = [int(c) for c in scale_channels]
        chans = [w, 2 * w, 3 * w, 4 * w]
        self.encoder = nn.ModuleList()
        cin = 6
        for c in chans:
            self.encoder.append(nn.Sequential(_conv(cin, c, stride=2), _conv(c, c)))
            cin = c
        # Coarse-to-fine: predict at the coarsest stage, then refine at each finer stage
        # from [upsampled decoder feature, encoder skip, upsampled flow].
        self.predict = nn.ModuleList([nn.Conv2d(chans[-1], 2, 3, 1, 1)])
        self.refine = nn.ModuleList()
        dec = chans[-1]
        for c in reversed(chans[:-1]):
            self.refine.append(_conv(dec + c + 2, c))
            self.predict.append(nn.Conv2d(c, 2, 3, 1, 1))
            dec = c
        self.scale_heads = nn.ModuleList(nn.Conv2d(dec, c, 1) for c in self.scale_channels)
        for m in [*self.predict, *self.scale_heads]:  # flow 0 and S = exp(0) = 1 at init
            nn.init.zeros_(m.weight)
            nn.init.zeros_(m.bias)

    def forward(self, rgb_c: Tensor, rgb_p: Tensor) -> tuple[Tensor, list[Tensor]]:
        x = torch.cat((rgb_c, rgb_p), dim=1)
        if self.input_scale != 1.0:
            x = F.interpolate(x, scale_factor=self.input_scale, mode="bilinear",
                              align_corners=False, recompute_scale_factor=False)
        skips = []
        for stage in self.encoder:
            x = stage(x)
            skips.append(x)
        flow = self.predict[0](x)
        for refine, predict, skip in zip(self.refine, self.predict[1:], reversed(skips[:-1]),
                                         strict=True):
            # Each level's flow is in its own pixels: upsampling by 2 doubles the values.
            up = resize_flow(flow, skip.shape[-2:])
            x = refine(torch.cat((_up(x, skip), skip, up), dim=1))
            flow = up + predict(x)
        # S_c→p for level l is predicted at that level's size (stride 2 ** (l + 1) of the
        # frame, as the encoder features): the 1x1 head runs on the resized decoder feature.
        h, w = rgb_c.shape[-2:]
        scales = []
        for level, head in enumerate(self.scale_heads):
            s = 2 ** (level + 1)
            size = (-(-h // s), -(-w // s))
            feat = x if tuple(x.shape[-2:]) == size else F.interpolate(
                x, size=size, mode="bilinear", align_corners=False)
            scales.append(torch.exp(head(feat)))
        return flow, scales

