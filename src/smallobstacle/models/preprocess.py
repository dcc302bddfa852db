"""The one Frame → tensors function, shared by training, evaluation and the pipeline.

* RGB: ``(H, W, 3)`` uint8 → resized with ``cv2.INTER_LINEAR`` → ``/ 255`` → ImageNet
  mean/std normalisation → ``(1, 3, h, w)`` float32.
* Depth: ``(H, W)`` float32 metres, NaN/0 = no reading → NaN set to 0 → resized with
  ``cv2.INTER_NEAREST`` (no invented depths at edges) → ``min(d / max_depth, 1)`` →
  ``(1, 1, h, w)`` float32 in ``[0, 1]``, 0 = no reading.
* HHA (``hha_plane`` given, ``model.depth_encoding: hha``): the depth resized as above,
  encoded at the network size against that ground plane with the intrinsics scaled to it
  (:func:`smallobstacle.geometry.hha.hha`, ``(h, w, 3)`` uint8) → ``/ 255`` → ImageNet
  mean/std normalisation, as RGB → ``(1, 3, h, w)`` float32 in place of the depth.
* Labels: ``(H, W)`` integer ids → ``cv2.INTER_NEAREST`` → ``(1, h, w)`` int64.

Inputs are validated (:func:`smallobstacle.frame.validate_rgb` / ``validate_depth``) before
any tensor work: wrong shapes or dtypes, negative or infinite depth, and RGB and depth of
different sizes raise :class:`~smallobstacle.frame.InputError`.
"""

from __future__ import annotations

from collections.abc import Iterable

import cv2
import numpy as np
import torch
from torch import Tensor

from smallobstacle.frame import Frame, InputError, validate_depth, validate_rgb
from smallobstacle.geometry.hha import hha
from smallobstacle.geometry.plane import GroundPlane

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)
DEFAULT_MAX_DEPTH = 10.0  # metres mapped to 1.0 (Orbbec Astra reaches about 8 m)

RGBDInput = Frame | tuple[np.ndarray, np.ndarray]


def _check_size(size: tuple[int, int] | None) -> tuple[int, int] | None:
    if size is None:
        return None
    if len(size) != 2 or min(int(size[0]), int(size[1])) < 1:
        raise InputError(f"size must be (height, width) with positive sides, got {size}")
    return int(size[0]), int(size[1])


def _resize(image: np.ndarray, size: tuple[int, int] | None, interpolation: int) -> np.ndarray:
    if size is None or image.shape[:2] == size:
        return image
    return cv2.resize(image, (size[1], size[0]), interpolation=interpolation)


# ``(v / 255 - mean) / std`` in float32 for every byte ``v`` and channel: (3, 256, 1)
_NORMALISED = np.ascontiguousarray(
    ((np.arange(256, dtype=np.float32)[:, None] * np.float32(1 / 255) - IMAGENET_MEAN)
     / IMAGENET_STD).T[:, :, None])


def image_tensor(image: np.ndarray) -> Tensor:
    """``(h, w, 3)`` uint8 (RGB or HHA) → ``(1, 3, h, w)`` float32, ``/ 255`` and ImageNet
    mean/std normalised.

    Each channel is looked up (``cv2.LUT``) in the table of its 256 normalised values,
    which are the very float32 numbers the arithmetic gives, and lands in its own plane:
    eight times faster than converting, normalising and transposing the whole image.
    """
    planes = [cv2.LUT(p, lut) for p, lut in zip(cv2.split(image), _NORMALISED, strict=True)]
    return torch.from_numpy(np.stack(planes))[None]


def depth_tensor(depth: np.ndarray, max_depth: float = DEFAULT_MAX_DEPTH) -> Tensor:
    """``(h, w)`` float32 metres (0 = no reading, no NaN) → ``(1, 1, h, w)`` float32,
    ``min(d / max_depth, 1)``."""
    depth = np.minimum(depth * np.float32(1 / max_depth), np.float32(1))
    return torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[None, None]


def to_tensors(frame_or_rgb_depth: RGBDInput, size: tuple[int, int] | None = None,
               max_depth: float = DEFAULT_MAX_DEPTH, hha_plane: GroundPlane | None = None
               ) -> tuple[Tensor, Tensor]:
    """One RGB-D frame → network inputs.

    Args:
        frame_or_rgb_depth: a :class:`~smallobstacle.frame.Frame`, or ``(rgb, depth)`` with
            rgb ``(H, W, 3)`` uint8 RGB and depth ``(H, W)`` float32 metres (0/NaN = none).
        size: ``(height, width)`` to resize to; None keeps ``(H, W)``.
        max_depth: metres that map to 1.0; farther readings are clipped to 1.0.
        hha_plane: the ground plane (camera frame) to encode the depth as HHA against;
            needs a Frame (its intrinsics). None: plain depth.

    Returns:
        ``rgb`` ``(1, 3, h, w)`` float32 ImageNet-normalised and ``depth`` ``(1, 1, h, w)``
        float32 in ``[0, 1]`` (metres / max_depth, 0 = no reading), or with ``hha_plane``
        the HHA image ``(1, 3, h, w)`` float32 ImageNet-normalised.

    Raises:
        InputError: bad shapes/dtypes, negative or infinite depth, rgb and depth sizes differ.
    """
    if isinstance(frame_or_rgb_depth, Frame):
        rgb, depth = frame_or_rgb_depth.rgb, frame_or_rgb_depth.depth  # validated already
    else:
        try:
            rgb, depth = frame_or_rgb_depth
        except (TypeError, ValueError):
            raise InputError("to_tensors: expected a Frame or an (rgb, depth) pair") from None
        rgb, depth = validate_rgb(rgb), validate_depth(depth)
        if rgb.shape[:2] != depth.shape:
            raise InputError(f"rgb {rgb.shape[:2]} and depth {depth.shape} differ in size")
    if not max_depth > 0:
        raise InputError(f"max_depth must be positive, got {max_depth}")
    size = _check_size(size)

    rgb_t = image_tensor(_resize(rgb, size, cv2.INTER_LINEAR))
    depth = _resize(np.nan_to_num(depth, nan=0.0), size, cv2.INTER_NEAREST)
    if hha_plane is not None:
        if not isinstance(frame_or_rgb_depth, Frame):
            raise InputError("to_tensors: HHA needs a Frame (its intrinsics)")
        h, w = depth.shape
        k = frame_or_rgb_depth.intrinsics.scaled(w / frame_or_rgb_depth.width,
                                                 h / frame_or_rgb_depth.height)
        return rgb_t, image_tensor(hha(depth, k, hha_plane))
    return rgb_t, depth_tensor(depth, max_depth)


def to_tensors_batch(frames: Iterable[RGBDInput], size: tuple[int, int] | None = None,
                     max_depth: float = DEFAULT_MAX_DEPTH) -> tuple[Tensor, Tensor]:
    """:func:`to_tensors` over several frames → ``(B, 3, h, w)`` and ``(B, 1, h, w)``.

    Without ``size`` every frame must have the same size.
    """
    pairs = [to_tensors(f, size, max_depth) for f in frames]
    if not pairs:
        raise InputError("to_tensors_batch: no frames")
    if len({p[0].shape for p in pairs}) != 1:
        raise InputError("to_tensors_batch: frames differ in size; pass size=(h, w)")
    return torch.cat([p[0] for p in pairs]), torch.cat([p[1] for p in pairs])


def labels_to_tensor(label: np.ndarray, size: tuple[int, int] | None = None) -> Tensor:
    """``(H, W)`` integer class ids (255 = ignore) → ``(1, h, w)`` int64, nearest resize."""
    if not isinstance(label, np.ndarray) or label.ndim != 2 or 0 in label.shape:
        shape = getattr(label, "shape", type(label).__name__)
        raise InputError(f"label: expected a non-empty (H, W) array, got {shape}")
    if not np.issubdtype(label.dtype, np.integer):
        raise InputError(f"label: expected integer class ids, got dtype {label.dtype}")
    if label.dtype not in (np.uint8, np.uint16, np.int16, np.int32):
        label = label.astype(np.int32)  # the dtypes cv2.resize accepts
    label = _resize(label, _check_size(size), cv2.INTER_NEAREST)
    return torch.from_numpy(label.astype(np.int64))[None]


def labels_to_tensor_batch(labels: Iterable[np.ndarray],
                           size: tuple[int, int] | None = None) -> Tensor:
    """:func:`labels_to_tensor` over several label maps → ``(B, h, w)`` int64."""
    tensors = [labels_to_tensor(lab, size) for lab in labels]
    if not tensors:
        raise InputError("labels_to_tensor_batch: no labels")
    if len({t.shape for t in tensors}) != 1:
        raise InputError("labels_to_tensor_batch: labels differ in size; pass size=(h, w)")
    return torch.cat(tensors)
