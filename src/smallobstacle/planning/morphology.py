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
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from smallobstacle.config import PostprocessConfig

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


def refine_road(road: np.ndarray, cfg: PostprocessConfig | None = None) -> np.ndarray:
    """Closing ``a1``, erosion ``a2``, dilation ``a3`` of the road (Sec. 3.3).

    ``road``: ``(H, W)`` binary road image, any nonzero value counts as road.
    Returns ``(H, W)`` ``uint8`` with ``1`` = road, ``0`` = not road. The border
    rule is the module's: edge pixels are replicated outwards.
    """
    a1, a2, a3 = element_sizes(road.shape[1], road.shape[0], cfg)
    road = np.not_equal(road, 0).view(np.uint8)
    road = cv2.dilate(road, _square(a1), borderType=BORDER)  # closing, first half
    # The closing's erosion (a1) and the erosion by a2 run as one erosion by a square
    # of a1 + a2 - 1: erosions by squares compose exactly, replicated border included.
    road = cv2.erode(road, _square(a1 + a2 - 1), borderType=BORDER)
    return cv2.dilate(road, _square(a3), borderType=BORDER)
