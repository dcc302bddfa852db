"""Procedural surface textures for the simulated world (tileable ``(N, N, 3)`` uint8 RGB).

Every texture is drawn from a family and a random generator, so no two worlds share an
image. The splits differ twice over: the world seeds the generator with its split (so a
test texture is never a train texture), and each split has one family the other never
sees (``TEST_ONLY``), so a test score also measures generalisation to new floor looks.

The ``shift`` world (a user's world that is neither: docs/datasets.md, "The shift
world") draws every surface from families reserved for it (``SHIFT``): floors, walls,
ceilings, mats, covers, road, verge, facades and textured obstacles that train and test
never draw (``surface_families``).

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
# The other surfaces of the train and test worlds (both draw the same families there).
SURFACES = {
    "indoor": {"wall": ("plain",), "ceiling": ("plain", "tiles"), "mat": ("carpet",),
               "cover": ("grid",), "obstacle": ()},
    "outdoor": {"road": ("asphalt",), "verge": ("grass",), "facade": ("facade",),
                "cover": ("grid",), "obstacle": ()},
}
# The shift world's families, by surface: none of them is drawn by train or test.
SHIFT = {
    "indoor": {"floor": ("checker", "herringbone", "linoleum"), "wall": ("brick", "wallpaper"),
               "ceiling": ("panels",), "mat": ("rug",), "cover": ("grate",),
               "obstacle": ("dots", "print")},
    "outdoor": {"floor": ("gravel", "hexagons"), "road": ("chipseal",), "verge": ("mulch",),
                "facade": ("cladding",), "cover": ("grate",), "obstacle": ("dots", "print")},
}


def families(scenario: str, split: str) -> tuple[str, ...]:
    """Walkable-surface texture families of ``scenario`` usable in ``split``."""
    if split == "shift":
        return SHIFT[scenario]["floor"]
    allf = INDOOR_FLOORS if scenario == "indoor" else OUTDOOR_WALKWAYS
    held = TEST_ONLY[scenario]
    return tuple(f for f in allf if (f in held) == (split == "test"))


def surface_families(scenario: str, split: str, surface: str) -> tuple[str, ...]:
    """Texture families ``surface`` (``floor``, ``wall``, ``ceiling``, ``mat``, ``cover``,
    ``obstacle`` indoors; ``floor``, ``road``, ``verge``, ``facade``, ``cover``,
    ``obstacle`` outdoors) draws from in ``split``; ``()``: untextured."""
    if split == "shift":
        return SHIFT[scenario][surface]
    if surface == "floor":
        return families(scenario, split)
    return SURFACES[scenario][surface]


def pick(rng: np.random.Generator, names: tuple[str, ...]) -> str:
    """One of ``names``; a single name is taken without a draw from ``rng``."""
    return names[0] if len(names) == 1 else str(rng.choice(names))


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
    elif family in SHIFT_FAMILIES:
        return _finish(_shift_texture(family, rng, base, yy, xx, fine))
    else:
        raise ValueError(f"unknown texture family {family!r}")
    return _finish(base * shade[..., None])


SHIFT_FAMILIES = frozenset(f for table in SHIFT.values() for fams in table.values()
                           for f in fams)


def _shift_texture(family: str, rng: np.random.Generator, base: np.ndarray, yy: np.ndarray,
                   xx: np.ndarray, fine: np.ndarray) -> np.ndarray:
    """The shift world's families: ``(SIZE, SIZE, 3)`` float RGB in about [0, 1]."""
    n = SIZE
    second = np.clip(base * rng.uniform(0.3, 0.6) if rng.random() < 0.5
                     else 1 - 0.8 * base, 0, 1)  # a dark or a contrasting second colour
    if family == "checker":  # two-colour tiles, high contrast
        t = n // int(rng.choice([2, 4, 8]))
        img = np.where((((yy // t) + (xx // t)) % 2 == 0)[..., None], base, second)
        return img * (1 + 0.03 * fine)[..., None]
    if family == "herringbone":  # parquet blocks at right angles in a zig-zag
        t = n // 8
        cell = (yy // t + xx // (2 * t)) % 2 == 0
        along = np.where(cell, xx, yy)
        block = np.where(cell, yy // t, xx // t) * 7 + along // (2 * t)
        tone = 1 + rng.normal(0, 0.08, 64 * 8)[block % (64 * 8)]
        grain = 0.04 * np.sin(along * rng.uniform(0.6, 1.2) + 4 * _noise(rng, 4))
        img = base * (tone + grain + 0.02 * fine)[..., None]
        img[((yy % t) < 2) | ((along % (2 * t)) < 2)] *= 0.6
        return img
    if family == "linoleum":  # marbled vinyl: dark veins along a warped noise field
        veins = np.abs(np.sin(6 * _noise(rng, 3) + 3 * _noise(rng, 6)))
        return base * (1 - 0.35 * (veins < 0.12) + 0.04 * _noise(rng, 8))[..., None]
    if family == "brick":  # painted brick: running bond, mortar lighter than the brick
        t = n // 16
        row = yy // t
        shift = np.where(row % 2 == 0, 0, t)
        joint = ((yy % t) < 2) | (((xx + shift) % (2 * t)) < 2)
        tone = 1 + rng.normal(0, 0.05, (16, 8))[row, ((xx + shift) // (2 * t)) % 8]
        img = base * (tone + 0.04 * fine)[..., None]
        img[joint] = np.clip(base * 1.25 + 0.1, 0, 1)
        return img
    if family == "wallpaper":  # vertical stripes of two colours with a thin pinstripe
        k = int(rng.choice([4, 8, 16]))
        t = n // k
        img = np.where(((xx // t) % 2 == 0)[..., None], base, 0.5 * (base + second))
        img[(xx % t) == t // 2] *= 0.7
        return img * (1 + 0.02 * fine)[..., None]
    if family == "panels":  # suspended ceiling: perforated panels in a metal grid
        t = n // 2
        img = base * (1 + 0.03 * fine)[..., None]
        img[(cv2.GaussianBlur(fine, (0, 0), 1.0) > 0.6)] *= 0.8
        img[((yy % t) < 4) | ((xx % t) < 4)] = np.array([0.85, 0.85, 0.82])
        return img
    if family == "rug":  # woven rug: a border and bands of colour
        img = np.where(((yy // (n // 16)) % 3 == 0)[..., None], second, base)
        edge = np.minimum(np.minimum(yy, n - 1 - yy), np.minimum(xx, n - 1 - xx)) < n // 12
        img[edge] = np.clip(second * 0.6, 0, 1)
        return img * (1 + 0.1 * cv2.GaussianBlur(fine, (0, 0), 0.8))[..., None]
    if family == "grate":  # drain grate: dark parallel slots in a metal frame
        img = base * (1 + 0.08 * fine)[..., None]
        img[((xx // 10) % 2 == 0) & (yy > 12) & (yy < n - 12)] *= 0.25
        return img
    if family == "dots":  # polka dots on a plain ground (packaging, toys)
        t = n // int(rng.choice([4, 8]))
        r2 = ((yy % t) - t / 2) ** 2 + ((xx % t) - t / 2) ** 2
        return np.where((r2 < (0.3 * t) ** 2)[..., None], second, base)
    if family == "print":  # printed packaging: random colour blocks and bars
        k = 4
        cols = np.stack([random_colour(rng, sat=(0.3, 1.0), val=(0.2, 1.0))
                         for _ in range(k * k)]).reshape(k, k, 3)
        img = cols[yy * k // n, xx * k // n]
        img[((yy % (n // k)) < 6) | ((xx % (n // k)) < 3)] = base
        return img
    if family == "gravel":  # loose gravel: many small stones of varied tone
        stones = cv2.GaussianBlur(fine, (0, 0), 2.0)
        tone = rng.normal(0, 0.12, (64, 64))[yy // 4, xx // 4]
        return base * (1 + tone + 0.5 * stones - 0.25 * (stones < -0.25))[..., None]
    if family == "hexagons":  # hexagonal pavers with joints
        t = n // 8
        hx = xx / (t * np.sqrt(3.0))
        hy = yy / t - 0.5 * (np.floor(hx) % 2)
        dx, dy = hx - np.floor(hx) - 0.5, hy - np.floor(hy) - 0.5
        joint = (np.abs(dy) > 0.44) | (np.abs(dx) * 1.5 + np.abs(dy) * 0.86 > 0.7)
        img = base * (1 + 0.06 * fine)[..., None]
        img[joint] *= 0.55
        return img
    if family == "chipseal":  # chip-seal road: light aggregate in a dark binder
        chips = cv2.GaussianBlur(fine, (0, 0), 0.9) > 0.3
        img = base * (1 + 0.1 * fine)[..., None]
        img[chips] = np.clip(base * 1.8 + 0.1, 0, 1)
        return img
    if family == "mulch":  # bark mulch: elongated dark-brown chips
        chips = cv2.GaussianBlur(fine, (0, 0), sigmaX=3.0, sigmaY=0.8)
        return base * (1 + 1.5 * chips + 0.1 * _noise(rng, 8))[..., None]
    if family == "cladding":  # horizontal siding boards with a grid of windows
        img = base * (1 + 0.03 * fine)[..., None]
        img[(yy % 12) < 2] *= 0.7
        win = (((yy % (n // 2)) > n // 8) & ((yy % (n // 2)) < n * 3 // 8)
               & ((xx % (n // 4)) > n // 24) & ((xx % (n // 4)) < n * 5 // 24))
        img[win] = np.array([0.25, 0.3, 0.35]) * rng.uniform(0.6, 1.6)
        return img
    raise ValueError(f"unknown texture family {family!r}")
