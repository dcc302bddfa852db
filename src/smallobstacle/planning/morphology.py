"""Morphological processing of the binary road image (Sec. 3.3, Eqs. 7-8).

The raw road image from stage 2 is refined by three operations with square
structuring elements, in the paper's order:

1. closing with ``a1 x a1`` — fills obstacles (and misdetections) smaller than ``a1``;
2. erosion of road with ``a2 x a2`` — grows obstacles so that those closer than
   ``a2`` merge into one;
3. dilation of road with ``a3 x a3`` (``a3 < a2``) — shrinks them back part of the
   way, so every obstacle ends up larger by about ``(a2 - a3) / 2`` pixels, a margin
   for the robot's size.

Border rule: **the image continues beyond its border as its edge pixels**
(OpenCV ``BORDER_REPLICATE``, scipy ``mode="nearest"``). A road touching the
border therefore stays road up to the border (a zero border would erode a frame
of obstacle along every edge), and an obstacle touching the border continues
outwards, as it may well do in the world: the closing fills it only if it is
thinner than ``a1 // 2 + 1`` pixels along its border (an obstacle inside the image
is filled when thinner than ``a1``). A road-valued border would instead let the
closing fill every obstacle cut by the frame. So the border neither creates nor
removes obstacles.

Modes (``PostprocessConfig.mode``). The paper's closing erases every obstacle smaller
than ``a1`` (7 px at 640x480), true or not: a 5 cm box 3 m ahead is about 9 px wide and
the network marks less of it. Two modes of ours keep such obstacles; the erosion and
the dilation stay the paper's in every mode.

* ``"paper"``: Eqs. 7-8 as above (``configs/paper.yaml``).
* ``"ground"``: the closing's square has a fixed side on the ground,
  ``ground_closing_m`` (3 cm), per image row: ``f(ground_closing_m / m_px(row))`` with
  Eq. 8's ``f`` and ``m_px`` the lateral metres per pixel of that row on the ground
  plane (``GroundModel.metres_per_pixel``; a standing face at that distance has the same
  scale). So what is smaller than 3 cm is filled at every distance and a 5 cm obstacle
  survives at every distance, where a1 fills 7 px, 2.3 cm at 1.5 m but 9 cm at 6 m.
  Each output row takes its row's closing (one closing per distinct size, a handful).
  Rows on and above the horizon, and frames without a camera model, get ``a1``.
* ``"keep_obstacles"``: the paper's closing, then the connected components (8-connected)
  of stage 2's obstacle class with at least ``keep_min_area_px`` pixels are put back as
  not road: the closing removes only what stage 2 did not call an obstacle (holes
  between classes, misread road borders). Without stage 2's classes it is the paper's.
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from smallobstacle.config import PostprocessConfig
from smallobstacle.geometry.ground import GroundModel

BORDER = cv2.BORDER_REPLICATE


def odd_size(x: float) -> int:
    """Eq. 8: ``f(x) = 2 * floor(x / 2 + 1) - 1``, the odd integer in ``(x - 1, x + 1]``.

    ``x`` is rounded to 6 decimals first, so that a coefficient written in decimal
    (``0.0208333333`` for 1/48) gives the same size as the exact fraction.
    """
    return 2 * math.floor(round(x, 6) / 2 + 1) - 1


def element_sizes(width: int, height: int,
                  cfg: PostprocessConfig | None = None) -> tuple[int, int, int]:
    """Eq. 7: ``a_i = f(k_i * min(w, h))`` for ``i = 1, 2, 3``; 640x480 gives ``(7, 11, 7)``."""
    cfg = cfg or PostprocessConfig()
    side = min(width, height)
    return odd_size(cfg.k1 * side), odd_size(cfg.k2 * side), odd_size(cfg.k3 * side)


@lru_cache(maxsize=16)
def _square(size: int) -> np.ndarray:
    return np.ones((size, size), np.uint8)


def ground_closing_sizes(height: int, a1: int, ground: GroundModel,
                         side_m: float) -> np.ndarray:
    """Mode ``"ground"``: the closing's odd square side per image row, ``(height,)``
    int: Eq. 8's ``f(side_m / m_px(row))``, with ``m_px`` the lateral ground metres per
    pixel of the row; ``a1`` on rows that see no ground (on and above the horizon)."""
    with np.errstate(invalid="ignore"):
        px = side_m / ground.metres_per_pixel(np.arange(height))
    sizes = 2 * np.floor(np.round(px, 6) / 2 + 1) - 1
    return np.where(np.isfinite(sizes), sizes, a1).astype(np.int64)


def binary(mask: np.ndarray) -> np.ndarray:
    """``(H, W)`` ``uint8``, 1 where ``mask`` is nonzero: a ``bool`` mask's own bytes
    (a view, no copy: comparing a bool array costs as much as the rest of the closing),
    any other a new array."""
    if mask.dtype == np.bool_:
        return mask.view(np.uint8)
    return np.not_equal(mask, 0).view(np.uint8)


def _closing(road: np.ndarray, size: int) -> np.ndarray:
    return cv2.morphologyEx(road, cv2.MORPH_CLOSE, _square(size), borderType=BORDER)


def kept_obstacles(obstacles: np.ndarray, min_area_px: int) -> np.ndarray:
    """Mode ``"keep_obstacles"``: ``(H, W)`` bool, the 8-connected components of
    ``obstacles`` (nonzero = stage 2's obstacle class) with at least ``min_area_px``
    pixels (a view of a ``bool`` ``obstacles`` when it keeps them all: read it only)."""
    mask = binary(obstacles)
    if min_area_px <= 1:
        return mask.view(bool)
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return mask.view(bool)
    box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))  # the labels' only
    part = np.ascontiguousarray(mask[box])
    # 16-bit labels (twice as fast) while there cannot be 65535 components: fewer pixels;
    # the areas counted from the labels (a third of the time OpenCV's stats take)
    ltype = cv2.CV_16U if int(part.sum()) < 65535 else cv2.CV_32S
    n, ids = cv2.connectedComponents(part, connectivity=8, ltype=ltype)
    big = np.bincount(ids.ravel(), minlength=n) >= min_area_px
    if big[1:].all():
        return mask.view(bool)  # no component to drop
    big[0] = False
    out = np.zeros(mask.shape, bool)
    out[box] = np.take(big, ids)  # a lookup per pixel; take is twice as fast as indexing
    return out


def refine_road(road: np.ndarray, cfg: PostprocessConfig | None = None,
                ground: GroundModel | None = None,
                obstacles: np.ndarray | None = None) -> np.ndarray:
    """Closing ``a1``, erosion ``a2``, dilation ``a3`` of the road (Sec. 3.3).

    ``road``: ``(H, W)`` binary road image, any nonzero value counts as road.
    ``ground``: the camera over the ground plane (mode ``"ground"``); ``obstacles``:
    ``(H, W)``, nonzero where stage 2 said obstacle (mode ``"keep_obstacles"``); each is
    ignored by the other modes, and a mode without its input is the paper's.
    Returns ``(H, W)`` ``uint8`` with ``1`` = road, ``0`` = not road. The border
    rule is the module's: edge pixels are replicated outwards.
    """
    cfg = cfg or PostprocessConfig()
    a1, a2, a3 = element_sizes(road.shape[1], road.shape[0], cfg)
    road = binary(road)  # read only below: each step writes a new image
    if cfg.mode == "ground" and ground is not None:
        sizes = ground_closing_sizes(road.shape[0], a1, ground, cfg.ground_closing_m)
        closed = np.empty_like(road)
        for size in np.unique(sizes):  # a handful of sizes, one closing each
            rows = sizes == size
            closed[rows] = _closing(road, int(size))[rows]
        road = cv2.erode(closed, _square(a2), borderType=BORDER)
    elif cfg.mode == "keep_obstacles" and obstacles is not None:
        if obstacles.shape != road.shape:
            raise ValueError(f"obstacles {obstacles.shape} and road {road.shape} differ in shape")
        closed = _closing(road, a1)
        closed[kept_obstacles(obstacles, cfg.keep_min_area_px)] = 0
        road = cv2.erode(closed, _square(a2), borderType=BORDER)
    else:
        road = cv2.dilate(road, _square(a1), borderType=BORDER)  # closing, first half
        # The closing's erosion (a1) and the erosion by a2 run as one erosion by a square
        # of a1 + a2 - 1: erosions by squares compose exactly, replicated border included.
        road = cv2.erode(road, _square(a1 + a2 - 1), borderType=BORDER)
    return cv2.dilate(road, _square(a3), borderType=BORDER)
