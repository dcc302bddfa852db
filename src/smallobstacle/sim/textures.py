"""Procedural surface textures for the simulated world (tileable ``(N, N, 3)`` uint8 RGB).

Every texture is drawn from a family and a random generator, so no two worlds share an
image. The splits differ twice over: the world seeds the generator with its split (so a
test texture is never a train texture), and each split has one family the other never
sees (``TEST_ONLY``), so a test score also measures generalisation to new floor looks.

Textures tile with period ``N`` pixels: the scene builders give each surface a period in
metres (one tile / plank repeat) and the renderer wraps the UVs.
"""

from __future__ import annotations

import cv2
import numpy as np

SIZE = 256

INDOOR_FLOORS = ("tiles", "wood", "carpet", "plain", "terrazzo")
OUTDOOR_WALKWAYS = ("paving", "concrete", "asphalt", "cobbles")
TEST_ONLY = {"indoor": ("terrazzo",), "outdoor": ("cobbles",)}


def families(scenario: str, split: str) -> tuple[str, ...]:
    """Walkable-surface texture families of ``scenario`` usable in ``split``."""
    allf = INDOOR_FLOORS if scenario == "indoor" else OUTDOOR_WALKWAYS
    held = TEST_ONLY[scenario]
    return tuple(f for f in allf if (f in held) == (split == "test"))


def random_colour(rng: np.random.Generator, sat=(0.1, 0.6), val=(0.3, 0.9)) -> np.ndarray:
    """A random RGB colour, ``(3,)`` float in [0, 1], from HSV ranges."""
    hsv = np.array([[[rng.uniform(0, 180), rng.uniform(*sat) * 255, rng.uniform(*val) * 255]]],
                   np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float64) / 255.0


def _noise(rng: np.random.Generator, cells: int, size: int = SIZE) -> np.ndarray:
    """Smooth tileable noise in about [-1, 1]: random cells upsampled with wrap-around."""
    g = rng.normal(0, 1, (cells, cells)).astype(np.float32)
    g = np.pad(g, 1, mode="wrap")
    up = cv2.resize(g, ((cells + 2) * size // cells,) * 2, interpolation=cv2.INTER_CUBIC)
    o = size // cells
    return up[o:o + size, o:o + size]


def _finish(img: np.ndarray) -> np.ndarray:
    return np.clip(img * 255.0, 0, 255).astype(np.uint8)


def texture(family: str, rng: np.random.Generator, base: np.ndarray | None = None
            ) -> np.ndarray:
    """One tileable ``(SIZE, SIZE, 3)`` uint8 RGB texture of ``family``.

    ``base`` is the main colour (``(3,)`` floats in [0, 1]); random when omitted.
    """
    n = SIZE
    base = random_colour(rng) if base is None else np.asarray(base, np.float64)
    yy, xx = np.mgrid[0:n, 0:n]
    fine = rng.normal(0, 1, (n, n)).astype(np.float32)
    if family == "plain":
        shade = 1 + 0.04 * _noise(rng, 4) + 0.02 * fine
    elif family == "tiles":  # k x k tiles with grout lines and per-tile tone
        k = int(rng.choice([1, 2, 4]))
        t = n // k
        tone = 1 + rng.normal(0, 0.05, (k, k))[yy // t, xx // t]
        grout = ((yy % t) < 3) | ((xx % t) < 3)
        shade = tone + 0.02 * fine
        img = base * shade[..., None]
        gcol = np.clip(base * rng.uniform(0.4, 1.3), 0, 1)
        img[grout] = gcol
        return _finish(img)
    elif family == "wood":  # planks along x, staggered, with grain
        k = int(rng.choice([4, 6, 8]))
        t = n // k
        plank = np.minimum(yy // t, k - 1)  # n need not divide by k: the last plank is wider
        offset = rng.integers(0, n, k)[plank]
        seam = ((yy % t) < 2) | (((xx + offset) % n) < 2)
        grain = np.sin((yy + 6 * _noise(rng, 4)) * rng.uniform(0.5, 1.5)) * 0.05
        shade = 1 + rng.normal(0, 0.07, k)[plank] + grain + 0.02 * fine
        img = base * shade[..., None]
        img[seam] *= 0.55
        return _finish(img)
    elif family == "carpet":
        shade = 1 + 0.12 * cv2.GaussianBlur(fine, (0, 0), 0.8) + 0.06 * _noise(rng, 8)
    elif family == "terrazzo":  # speckled chips on a plain ground
        shade = 1 + 0.03 * _noise(rng, 4)
        img = base * shade[..., None]
        chips = cv2.GaussianBlur(fine, (0, 0), 1.5) > 0.45
        img[chips] = np.clip(base[None] * rng.uniform(0.3, 1.6, (chips.sum(), 1)), 0, 1)
        return _finish(img)
    elif family in ("paving", "cobbles"):  # running-bond bricks / small rounded stones
        rows = 8 if family == "paving" else 16
        t = n // rows
        row = yy // t
        bw = 2 * t if family == "paving" else t
        shift = np.where(row % 2 == 0, 0, bw // 2)
        col = (xx + shift) // bw
        joint = ((yy % t) < 2) | (((xx + shift) % bw) < 2)
        tone = 1 + rng.normal(0, 0.06, (rows, n // bw))[row, col % (n // bw)]
        shade = tone + 0.05 * fine
        if family == "cobbles":
            dy = (yy % t - t / 2) / (t / 2)
            dx = ((xx + shift) % bw - bw / 2) / (bw / 2)
            shade = shade * (1 - 0.25 * np.clip(dx ** 2 + dy ** 2 - 0.4, 0, 1))
        img = base * shade[..., None]
        img[joint] *= 0.5
        return _finish(img)
    elif family == "concrete":  # large slabs, seams at the border, blotches
        shade = 1 + 0.08 * _noise(rng, 6) + 0.05 * fine
        img = base * shade[..., None]
        img[(yy < 2) | (xx < 2)] *= 0.6
        return _finish(img)
    elif family == "asphalt":
        shade = 1 + 0.15 * fine + 0.05 * _noise(rng, 8)
    elif family == "grass":
        shade = 1 + 0.25 * cv2.GaussianBlur(fine, (0, 0), 0.7) + 0.15 * _noise(rng, 6)
    elif family == "facade":  # plaster with a grid of dark windows
        shade = 1 + 0.03 * _noise(rng, 4) + 0.02 * fine
        img = base * shade[..., None]
        win = (((yy % (n // 2)) > n // 8) & ((yy % (n // 2)) < n * 3 // 8)
               & ((xx % (n // 2)) > n // 8) & ((xx % (n // 2)) < n * 3 // 8))
        img[win] = np.array([0.15, 0.18, 0.22]) * rng.uniform(0.7, 1.5)
        return _finish(img)
    elif family == "grid":  # manhole cover / drain: dark metal with a raised pattern
        shade = 1 + 0.1 * fine
        img = base * shade[..., None]
        img[((yy // 16) + (xx // 16)) % 2 == 0] *= 0.7
        return _finish(img)
    else:
        raise ValueError(f"unknown texture family {family!r}")
    return _finish(base * shade[..., None])
