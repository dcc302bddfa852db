"""Deterministic road masks that look like stage 2's output, for ``bench planning`` and tests.

(The demo walks through the simulator, :mod:`smallobstacle.sim`, instead.)

``road_mask(kind, width, height, seed)`` draws a binary road image (``uint8``,
``1`` = road) as a forward-looking camera sees it: the road is a perspective
trapezoid that is widest at the bottom row and narrows towards a vanishing point
above the image centre, with wobbly edges, obstacles whose size shrinks with
distance, and a few speckles of misclassified pixels like a real segmentation.

Kinds (``KINDS``):

* ``"corridor"``: an indoor floor between two walls, almost free of obstacles.
* ``"scattered"``: a wide floor with small obstacles scattered over it.
* ``"blocked"``: a large obstacle right in front of the robot, leaving only slits
  narrower than the robot at the bottom row: no destination, the robot rotates.
* ``"sidewalk"``: an outdoor sidewalk with a grass verge along one side and a few
  obstacles on it.

The same ``(kind, width, height, seed)`` always gives the same mask.
"""

from __future__ import annotations

import cv2
import numpy as np

from smallobstacle.frame import InputError

KINDS = ("corridor", "scattered", "blocked", "sidewalk")


def _wobble(rng: np.random.Generator, n: int, amplitude: float, smooth: int) -> np.ndarray:
    """``(n,)`` float: a smooth random curve with standard deviation about ``amplitude``."""
    walk = rng.normal(size=n + smooth)
    curve = np.convolve(walk, np.ones(smooth) / smooth, mode="valid")[:n]
    return amplitude * curve / (curve.std() + 1e-9)


def _trapezoid(rng: np.random.Generator, width: int, height: int, horizon: float,
               bottom_left: float, bottom_right: float, wobble: float) -> np.ndarray:
    """Road between two edges that meet at a vanishing point on row ``horizon``."""
    rows = np.arange(height, dtype=np.float64)
    depth = np.clip((rows - horizon) / (height - 1 - horizon), 0.0, 1.0)  # 0 far, 1 near
    vanish = width / 2 + rng.uniform(-0.05, 0.05) * width
    left = vanish + (bottom_left - vanish) * depth + _wobble(rng, height, wobble, 25) * depth
    right = vanish + (bottom_right - vanish) * depth + _wobble(rng, height, wobble, 25) * depth
    cols = np.arange(width, dtype=np.float64)
    road = (cols >= left[:, None]) & (cols <= right[:, None]) & (rows > horizon)[:, None]
    return road.astype(np.uint8)


def _obstacles(rng: np.random.Generator, road: np.ndarray, horizon: float, count: int,
               near_size: float) -> None:
    """Cut ``count`` elliptic obstacles out of ``road`` (in place), smaller when far away."""
    height = road.shape[0]
    top = int(horizon) + 20
    rows, cols = np.nonzero(road[top:])
    if rows.size == 0:
        return
    for k in rng.choice(rows.size, size=min(count, rows.size), replace=False):
        r, c = int(rows[k]) + top, int(cols[k])
        scale = (r - horizon) / (height - 1 - horizon)
        ry = max(1.5, near_size * scale * rng.uniform(0.4, 1.0))
        rx = ry * rng.uniform(0.8, 2.0)
        cv2.ellipse(road, (c, r), (round(rx), round(ry)), float(rng.uniform(-20, 20)), 0, 360,
                    0, -1)


def _speckle(rng: np.random.Generator, road: np.ndarray, count: int) -> None:
    """Flip ``count`` tiny blobs (1-3 px): misdetections the closing should clean up."""
    height, width = road.shape
    for _ in range(count):
        r, c = rng.integers(0, height - 3), rng.integers(0, width - 3)
        s = rng.integers(1, 4)
        road[r:r + s, c:c + s] = 1 - road[r:r + s, c:c + s]


def road_mask(kind: str, width: int = 640, height: int = 480, seed: int = 0) -> np.ndarray:
    """A ``(height, width)`` ``uint8`` road image, ``1`` = road, of one of ``KINDS``."""
    if kind not in KINDS:
        raise InputError(f"unknown road mask kind {kind!r}; expected one of {', '.join(KINDS)}")
    if width < 32 or height < 32:
        raise InputError(f"road mask size {width}x{height} is too small (at least 32x32)")
    if seed < 0:
        raise InputError(f"road mask seed must be >= 0, got {seed}")
    rng = np.random.default_rng([KINDS.index(kind), seed])
    s = width / 640
    horizon = height * rng.uniform(0.32, 0.42)
    if kind == "corridor":
        road = _trapezoid(rng, width, height, horizon, -0.05 * width, 1.05 * width, 4 * s)
        _obstacles(rng, road, horizon, int(rng.integers(0, 3)), 18 * s)
        _speckle(rng, road, 12)
    elif kind == "scattered":
        road = _trapezoid(rng, width, height, horizon, -0.3 * width, 1.3 * width, 6 * s)
        _obstacles(rng, road, horizon, int(rng.integers(6, 12)), 22 * s)
        _speckle(rng, road, 25)
    elif kind == "blocked":
        road = _trapezoid(rng, width, height, horizon, -0.2 * width, 1.2 * width, 5 * s)
        slit = rng.uniform(4, 14) * s  # free road left on each side, below the robot's need
        top = height * rng.uniform(0.55, 0.7)
        road[int(top):, int(slit):width - int(slit)] = 0
        _speckle(rng, road, 12)
    else:  # sidewalk
        road = _trapezoid(rng, width, height, horizon, -0.25 * width, 1.1 * width, 5 * s)
        verge_side = rng.integers(0, 2)
        rows = np.arange(height, dtype=np.float64)[:, None]
        cols = np.arange(width, dtype=np.float64)[None, :]
        depth = np.clip((rows - horizon) / (height - 1 - horizon), 0, 1)
        edge = width / 2 + (rng.uniform(0.05, 0.2) * width) * depth * (1 - 2 * verge_side)
        grass = (cols < edge if verge_side else cols > edge) & (rows > horizon)
        road[grass] = 0
        _obstacles(rng, road, horizon, int(rng.integers(2, 6)), 22 * s)
        _speckle(rng, road, 30)
    return road
