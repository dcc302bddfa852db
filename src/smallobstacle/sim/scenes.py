"""Scenario builders: a random indoor or outdoor scene as plain data (no pybullet here).

World frame: z up, the walk runs along +x from x = 0, the walkable surface is z = 0.
A scene is a list of :class:`Part` (shape, size, pose, colour or texture, stage-1 scene
class, and the two flags that make the stage-2 ground truth: ``walkable`` and
``obstacle``) plus its textures. :class:`smallobstacle.sim.world.World` instantiates it.

* ``indoor``: a corridor or a room — floor (tiles, wood, carpet, plain; terrazzo only in
  the test split), walls with skirting, doors, windows, a ceiling, furniture (tables,
  cabinets, shelves, sofas, chairs).
* ``outdoor``: a walkway (paving, concrete, asphalt; cobbles only in test) with a curb
  and a lower road with parked cars on one side, a grass or soil verge on the other,
  facades, poles, trees and bushes, pedestrians, and sky (rendered as background).
* Both: small obstacles on the walkway, "arbitrary objects with random color or shape
  and with the size ranging from 5cm x 5cm x 5cm to 50cm x 50cm x 50cm" (paper, Sec. 4):
  boxes, cylinders, spheres and ``pybullet_data/random_urdfs`` meshes — meshes 000-799
  in train, 800-999 in test, so test objects are never seen in training; about a
  quarter are coloured or textured like the floor. And flat distractors that are
  *not* obstacles (painted markings, colour patches, shadows, stains, manhole covers,
  floor mats): polygons 0.5-2 mm above the floor, labelled as the floor.
* The ``shift`` split (a user's world, neither train nor test; docs/datasets.md, "The
  shift world"): the same layouts, but every texture from the families reserved for it
  (:data:`smallobstacle.sim.textures.SHIFT`: floors, walls, ceiling, mats, covers, road,
  verge, facades; half the boxes that are not floor-like printed or dotted), household
  meshes instead of ``random_urdfs`` (:data:`SHIFT_MESHES`: the duck, bunny, teddy, mug,
  lego brick, torus, toys, domino, jenga block of ``pybullet_data``), and other light:
  tinted (warm or cool), low and raking, less ambient and more diffuse and specular
  light, outdoors with cast shadows (:func:`shift_lighting`).
"""

from __future__ import annotations

import dataclasses
import functools
import os
from dataclasses import dataclass, field

import numpy as np

from smallobstacle.frame import InputError
from smallobstacle.sim import textures as tx

SCENARIOS = ("indoor", "outdoor")
SPLITS = ("train", "test", "shift")
MESH_IDS = {"train": (0, 800), "test": (800, 1000)}  # pybullet_data/random_urdfs/NNN
SHIFT_MESHES = ("duck.obj", "bunny.obj", "teddy2_VHACD_CHs.obj", "objects/mug.obj",
                "lego/lego.obj", "torus/torus_textured.obj", "toys/shape_sorter.obj",
                "toys/concave_box.obj", "toys/prism.obj", "domino/domino.obj",
                "jenga/jenga.obj")  # under pybullet_data: the shift split's meshes
OBSTACLE_SIZE_M = (0.05, 0.5)  # the paper's 5 cm .. 50 cm


@dataclass
class Part:
    """One rigid visual body.

    ``shape``/``size``: ``box`` (full extents x, y, z), ``cylinder`` (radius, height, axis
    z), ``sphere`` (radius,), ``mesh`` (scale,) with ``mesh_file``, ``flat`` (a horizontal
    polygon ``polygon`` (N, 2) metres around ``position``, star-shaped about it).
    ``position`` is the body origin (centre for primitives) in metres; ``orientation`` a
    quaternion (x, y, z, w). ``texture`` names an entry of ``Scene.textures`` repeated every
    ``period_m`` metres (boxes and flats only). Parts with the same ``group`` >= 0 are one
    obstacle instance.
    """

    shape: str
    size: tuple
    position: tuple
    scene_class: str
    rgba: tuple = (0.6, 0.6, 0.6, 1.0)
    orientation: tuple = (0.0, 0.0, 0.0, 1.0)
    texture: str | None = None
    period_m: float = 1.0
    walkable: bool = False
    obstacle: bool = False
    group: int = -1
    mesh_file: str | None = None
    polygon: np.ndarray | None = None


@dataclass
class Scene:
    """A built scenario: parts, their textures, and where the camera may walk."""

    scenario: str
    split: str
    parts: list[Part]
    textures: dict[str, np.ndarray]
    length_m: float
    walk_half_width_m: float
    light_direction: tuple = (0.4, 0.3, 1.0)
    sky: tuple | None = None  # ((r, g, b) zenith, (r, g, b) horizon) in [0, 1], outdoor
    floor_colour: tuple = (0.5, 0.5, 0.5)
    obstacle_groups: list[int] = field(default_factory=list)
    # The renderer's light (pybullet getCameraImage): colour (None = white, pybullet's
    # default), ambient / diffuse / specular coefficients, and cast shadows.
    light_colour: tuple | None = None
    ambient: float = 0.65
    diffuse: float = 0.45
    specular: float = 0.02
    shadows: bool = False


def yaw_quat(yaw_rad: float) -> tuple:
    return (0.0, 0.0, float(np.sin(yaw_rad / 2)), float(np.cos(yaw_rad / 2)))


def random_quat(rng: np.random.Generator) -> np.ndarray:
    """Uniformly random unit quaternion (x, y, z, w)."""
    q = rng.normal(0, 1, 4)
    return q / np.linalg.norm(q)


def quat_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def mesh_path(i: int) -> str:
    import pybullet_data

    return os.path.join(pybullet_data.getDataPath(), "random_urdfs", f"{i:03d}", f"{i:03d}.obj")


def shift_mesh_path(name: str) -> str:
    """The file of one of :data:`SHIFT_MESHES`."""
    import pybullet_data

    return os.path.join(pybullet_data.getDataPath(), name)


@functools.lru_cache(maxsize=1024)
def mesh_vertices(path: str) -> np.ndarray:
    """``(N, 3)`` float64 vertices of a Wavefront OBJ file (its ``v`` lines)."""
    with open(path) as f:
        rows = [ln.split()[1:4] for ln in f if ln.startswith("v ")]
    return np.array(rows, np.float64)


def _box(size, centre, cls, **kw) -> Part:
    return Part("box", tuple(float(s) for s in size), tuple(float(c) for c in centre), cls, **kw)


def _rgba(c, a: float = 1.0) -> tuple:
    return (float(c[0]), float(c[1]), float(c[2]), a)


def _blob(rng: np.random.Generator, radius: float, irregular: float, n: int = 48
          ) -> np.ndarray:
    """A star-shaped polygon ``(n, 2)``: a circle of ``radius`` with smooth random bumps."""
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = np.ones(n)
    for k in (2, 3, 5):
        r += irregular / k * rng.normal() * np.cos(k * th + rng.uniform(0, 2 * np.pi))
    r = radius * np.clip(r, 0.3, 2.0)
    return np.stack([r * np.cos(th), r * np.sin(th)], axis=1)


def _rect(sx: float, sy: float, yaw: float) -> np.ndarray:
    c = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]]) / 2
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    return c @ rot.T


# --------------------------------------------------------------------------------------
# Small obstacles and flat distractors, shared by both scenarios.
# --------------------------------------------------------------------------------------
def small_obstacles(rng: np.random.Generator, split: str, x_range, y_range, cls: str,
                    floor_colour, floor_texture: str, floor_period: float,
                    density_per_m: float, first_group: int,
                    obstacle_textures: tuple[str, ...] = ()) -> list[Part]:
    """Obstacles standing on z = 0 inside ``x_range`` x ``y_range`` (metres).

    ``obstacle_textures``: keys of the scene's textures that half the boxes which are not
    floor-like wear (the shift split's printed and dotted boxes; none in train and test).
    """
    lo, hi = OBSTACLE_SIZE_M
    n = rng.poisson(density_per_m * (x_range[1] - x_range[0]))
    parts: list[Part] = []
    placed: list[tuple[float, float, float]] = []
    for _ in range(n):
        s = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))  # largest side, log-uniform
        for _try in range(10):
            x, y = rng.uniform(*x_range), rng.uniform(*y_range)
            if all(np.hypot(x - a, y - b) > 0.5 * (s + r) + 0.05 for a, b, r in placed):
                break
        else:
            continue
        placed.append((x, y, s))
        group = first_group + len(parts)
        like_floor = rng.random() < 0.25
        colour = (np.clip(np.asarray(floor_colour) * rng.uniform(0.85, 1.15), 0, 1)
                  if like_floor else tx.random_colour(rng, sat=(0.0, 1.0), val=(0.1, 1.0)))
        kind = rng.choice(["box", "cylinder", "sphere", "mesh", "mesh"])
        common = dict(scene_class=cls, obstacle=True, group=group, rgba=_rgba(colour))
        if kind == "box":
            e = np.clip(s * rng.uniform(0.3, 1.0, 3), lo, hi)
            e[int(rng.integers(3))] = s
            tex = dict(texture=floor_texture, period_m=floor_period,
                       rgba=(1.0, 1.0, 1.0, 1.0)) if like_floor and rng.random() < 0.5 else {}
            if obstacle_textures and not like_floor and rng.random() < 0.5:
                tex = dict(texture=tx.pick(rng, obstacle_textures), period_m=float(e.max()),
                           rgba=(1.0, 1.0, 1.0, 1.0))
            parts.append(Part("box", tuple(e), (x, y, e[2] / 2), orientation=yaw_quat(
                rng.uniform(0, np.pi)), **{**common, **tex}))
        elif kind == "cylinder":
            r, h = max(lo / 2, s * rng.uniform(0.3, 1.0) / 2), s
            if rng.random() < 0.5:
                r, h = s / 2, max(lo, s * rng.uniform(0.2, 1.0))
            parts.append(Part("cylinder", (r, h), (x, y, h / 2), **common))
        elif kind == "sphere":
            parts.append(Part("sphere", (s / 2,), (x, y, s / 2), **common))
        else:
            path = (shift_mesh_path(tx.pick(rng, SHIFT_MESHES)) if split == "shift"
                    else mesh_path(int(rng.integers(*MESH_IDS[split]))))
            q = random_quat(rng)
            v = mesh_vertices(path) @ quat_matrix(q).T
            ext = np.ptp(v, axis=0)
            scale = float(np.clip(s / ext.max(), lo / max(ext.min(), 1e-9), hi / ext.max()))
            z = -scale * v[:, 2].min()
            parts.append(Part("mesh", (scale,), (x, y, z), orientation=tuple(q),
                              mesh_file=path, **common))
    return parts


def flat_distractors(rng: np.random.Generator, scenario: str, x_range, y_range, cls: str,
                     floor_colour, textures: dict, density_per_m: float,
                     split: str = "train") -> list[Part]:
    """Flat, walkable appearance changes 0.5-2 mm above z = 0 (labelled as the floor);
    mats and covers textured with ``split``'s families."""
    n = rng.poisson(density_per_m * (x_range[1] - x_range[0]))
    kinds = (["marking", "patch", "shadow", "stain", "mat", "manhole"] if scenario == "indoor"
             else ["marking", "marking", "patch", "shadow", "stain", "manhole"])
    parts = []
    floor_colour = np.asarray(floor_colour)
    for _ in range(n):
        kind = rng.choice(kinds)
        x, y = rng.uniform(*x_range), rng.uniform(*y_range)
        yaw = rng.uniform(0, np.pi)
        h = rng.uniform(0.0005, 0.002)
        extra = {}
        if kind == "marking":
            poly = _rect(rng.uniform(0.4, 2.0), rng.uniform(0.08, 0.2),
                         yaw if rng.random() < 0.5 else 0.0)
            colour = [(0.95, 0.95, 0.95), (0.95, 0.8, 0.1), (0.9, 0.2, 0.1)][rng.integers(3)]
        elif kind == "patch":
            poly = (_rect(rng.uniform(0.2, 1.0), rng.uniform(0.2, 1.0), yaw)
                    if rng.random() < 0.5 else _blob(rng, rng.uniform(0.1, 0.5), 0.2))
            colour = tx.random_colour(rng, sat=(0.2, 1.0), val=(0.2, 1.0))
        elif kind == "shadow":
            poly = _blob(rng, rng.uniform(0.15, 0.6), 0.35)
            colour = floor_colour * rng.uniform(0.3, 0.6)
        elif kind == "stain":
            poly = _blob(rng, rng.uniform(0.05, 0.3), 0.8)
            colour = np.clip(floor_colour * rng.uniform(0.5, 1.3, 3), 0, 1)
        elif kind == "mat":
            poly = _rect(rng.uniform(0.5, 1.2), rng.uniform(0.6, 2.0), yaw)
            key = f"mat{len(textures)}"
            textures[key] = tx.texture(tx.pick(rng, tx.surface_families(scenario, split,
                                                                        "mat")), rng)
            colour, extra = (1.0, 1.0, 1.0), dict(texture=key, period_m=0.5)
        else:  # manhole cover / floor drain
            r = rng.uniform(0.15, 0.4) if scenario == "outdoor" else rng.uniform(0.1, 0.25)
            poly = _blob(rng, r, 0.0, 32) if scenario == "outdoor" else _rect(2 * r, 2 * r, 0)
            key = f"grid{len(textures)}"
            textures[key] = tx.texture(tx.pick(rng, tx.surface_families(scenario, split,
                                                                        "cover")),
                                       rng, base=np.full(3, rng.uniform(0.2, 0.45)))
            colour, extra = (1.0, 1.0, 1.0), dict(texture=key, period_m=2 * r)
        parts.append(Part("flat", (), (x, y, h), cls, rgba=_rgba(colour), walkable=True,
                          polygon=poly, **extra))
    return parts


# --------------------------------------------------------------------------------------
# Indoor
# --------------------------------------------------------------------------------------
def _furniture(rng, kind: str, x: float, y: float, yaw: float, group: int) -> list[Part]:
    """A piece of furniture standing on z = 0 at ``(x, y)``, facing ``yaw``."""
    col = tx.random_colour(rng, sat=(0.1, 0.7), val=(0.15, 0.85))
    rgba = _rgba(col)
    c, s = np.cos(yaw), np.sin(yaw)

    def at(dx, dy, z):  # local offset -> world position
        return (x + c * dx - s * dy, y + s * dx + c * dy, z)

    q = yaw_quat(yaw)
    kw = dict(cls="furniture", obstacle=True, group=group, orientation=q)
    if kind in ("cabinet", "shelf"):
        d, w, h = (rng.uniform(0.35, 0.6), rng.uniform(0.6, 1.6),
                   rng.uniform(0.7, 1.1) if kind == "cabinet" else rng.uniform(1.6, 2.2))
        return [_box((d, w, h), at(0, 0, h / 2), rgba=rgba, **kw)]
    if kind == "table":
        d, w, h = rng.uniform(0.6, 1.0), rng.uniform(0.8, 1.8), rng.uniform(0.7, 0.78)
        parts = [_box((d, w, 0.04), at(0, 0, h - 0.02), rgba=rgba, **kw)]
        for sx in (-1, 1):
            for sy in (-1, 1):
                parts.append(_box((0.05, 0.05, h - 0.04),
                                  at(sx * (d / 2 - 0.05), sy * (w / 2 - 0.05), (h - 0.04) / 2),
                                  rgba=rgba, **kw))
        return parts
    if kind == "chair":
        d, hs = rng.uniform(0.4, 0.5), rng.uniform(0.42, 0.48)
        parts = [_box((d, d, 0.04), at(0, 0, hs), rgba=rgba, **kw),
                 _box((0.04, d, 0.45), at(-d / 2 + 0.02, 0, hs + 0.25), rgba=rgba, **kw)]
        for sx in (-1, 1):
            for sy in (-1, 1):
                parts.append(_box((0.04, 0.04, hs - 0.02),
                                  at(sx * (d / 2 - 0.03), sy * (d / 2 - 0.03), hs / 2 - 0.01),
                                  rgba=rgba, **kw))
        return parts
    # sofa: seat, back, two arms
    d, w = rng.uniform(0.8, 1.0), rng.uniform(1.4, 2.2)
    return [_box((d, w, 0.42), at(0, 0, 0.21), rgba=rgba, **kw),
            _box((0.2, w, 0.45), at(-d / 2 + 0.1, 0, 0.42 + 0.22), rgba=rgba, **kw),
            _box((d, 0.18, 0.22), at(0, w / 2 - 0.09, 0.53), rgba=rgba, **kw),
            _box((d, 0.18, 0.22), at(0, -w / 2 + 0.09, 0.53), rgba=rgba, **kw)]


def indoor(rng: np.random.Generator, split: str, length_m: float) -> Scene:
    """A corridor (1.8-3.2 m wide) or a room (4-8 m wide) along +x, ``length_m`` long."""
    textures: dict[str, np.ndarray] = {}
    fam = families("indoor", split)
    floor_colour = tx.random_colour(rng, sat=(0.05, 0.6), val=(0.3, 0.9))
    textures["floor"] = tx.texture(str(rng.choice(fam)), rng, base=floor_colour)
    floor_period = float(rng.uniform(0.6, 2.0))
    corridor = rng.random() < 0.5
    width = rng.uniform(1.8, 3.2) if corridor else rng.uniform(4.0, 8.0)
    height = rng.uniform(2.4, 3.2)
    y_off = rng.uniform(-0.2, 0.2) * (width - 1.6)  # the walk need not be centred
    y_l, y_r = y_off + width / 2, y_off - width / 2
    x0, x1 = -3.0, length_m
    xs, xc = x1 - x0, (x0 + x1) / 2
    wall_colour = tx.random_colour(rng, sat=(0.0, 0.3), val=(0.6, 0.95))
    textures["wall"] = tx.texture(tx.pick(rng, tx.surface_families("indoor", split, "wall")),
                                  rng, base=wall_colour)
    textures["ceiling"] = tx.texture(tx.pick(rng, tx.surface_families("indoor", split,
                                                                      "ceiling")), rng,
                                     base=tx.random_colour(rng, sat=(0, 0.1), val=(0.8, 1.0)))
    parts = [
        _box((xs, width + 0.4, 0.05), (xc, y_off, -0.025), "floor", texture="floor",
             period_m=floor_period, walkable=True),
        _box((xs, width + 0.4, 0.05), (xc, y_off, height + 0.025), "ceiling",
             texture="ceiling", period_m=rng.uniform(0.6, 1.2)),
    ]
    for yw, sign in ((y_l, 1), (y_r, -1)):
        parts.append(_box((xs, 0.1, height), (xc, yw + sign * 0.05, height / 2), "wall",
                          texture="wall", period_m=2.0))
        parts.append(_box((xs, 0.02, 0.08), (xc, yw - sign * 0.01, 0.04), "wall",
                          rgba=_rgba(wall_colour * 0.5)))  # skirting board
    for xw in (x0, x1):
        parts.append(_box((0.1, width + 0.4, height), (xw, y_off, height / 2), "wall",
                          texture="wall", period_m=2.0))
    # Doors and windows on the side walls.
    for yw, sign in ((y_l, 1), (y_r, -1)):
        x = x0 + rng.uniform(0.5, 3.0)
        while x < x1 - 1.5:
            if rng.random() < 0.5:
                w = rng.uniform(0.8, 1.0)
                parts.append(_box((w, 0.04, 2.05), (x + w / 2, yw - sign * 0.02, 1.025),
                                  "wall", rgba=_rgba(tx.random_colour(rng, val=(0.2, 0.8)))))
            else:
                w, z0 = rng.uniform(0.8, 2.0), rng.uniform(0.8, 1.1)
                hw = min(height - z0 - 0.3, rng.uniform(0.8, 1.5))
                parts.append(_box((w, 0.03, hw), (x + w / 2, yw - sign * 0.015, z0 + hw / 2),
                                  "window", rgba=_rgba(np.array([0.6, 0.75, 0.9])
                                                       * rng.uniform(0.8, 1.1))))
            x += w + rng.uniform(1.0, 5.0)
    # Furniture against the walls, and (rooms only) some free-standing away from the walk.
    group = 1000
    for yw, sign in ((y_l, 1), (y_r, -1)):
        x = x0 + rng.uniform(0.5, 3.0)
        while x < x1 - 2.0:
            kind = str(rng.choice(["cabinet", "shelf", "table", "sofa", "chair"]))
            yaw = -sign * np.pi / 2 if kind in ("sofa", "chair") else np.pi / 2
            depth = 1.0 if kind in ("sofa", "table") else 0.6
            if corridor and kind in ("sofa", "table"):
                kind, depth = "cabinet", 0.5
            parts += _furniture(rng, kind, x, yw - sign * depth / 2, yaw, group)
            group += 1
            x += rng.uniform(2.0, 6.0)
    if not corridor:
        for _ in range(int(rng.integers(0, 4))):
            side = int(rng.choice([-1, 1]))
            room = (y_l if side > 0 else -y_r) - 0.7  # free space on that side of the walk
            if room < 1.6:
                continue
            y = side * rng.uniform(1.5, room)
            parts += _furniture(rng, str(rng.choice(["table", "chair", "sofa"])),
                                rng.uniform(2.0, x1 - 3.0), y, rng.uniform(0, np.pi), group)
            group += 1
    band = (max(y_r + 0.15, -1.3), min(y_l - 0.15, 1.3))
    xr = (1.5, x1 - 1.0)
    # About 0-8 obstacles in view: the floor is seen from 1.5 m to ~10-15 m ahead.
    density = 0.0 if rng.random() < 0.1 else rng.uniform(0.05, 0.4)
    parts += small_obstacles(rng, split, xr, band, "objects", floor_colour, "floor",
                             floor_period, density, first_group=1,
                             obstacle_textures=add_obstacle_textures(rng, "indoor", split,
                                                                     textures))
    parts += flat_distractors(rng, "indoor", (0.5, x1 - 1.0), band, "floor", floor_colour,
                              textures, rng.uniform(0.2, 0.8), split)
    light = (rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), 1.0)
    scene = Scene("indoor", split, parts, textures, length_m, min(0.5, width / 2 - 0.5),
                  light, None, tuple(floor_colour))
    return shift_lighting(scene, rng) if split == "shift" else scene


# --------------------------------------------------------------------------------------
# Outdoor
# --------------------------------------------------------------------------------------
def outdoor(rng: np.random.Generator, split: str, length_m: float) -> Scene:
    """A walkway along +x: curb and road on the right, verge and facades on the left."""
    textures: dict[str, np.ndarray] = {}
    fam = families("outdoor", split)
    walk_colour = tx.random_colour(rng, sat=(0.0, 0.35), val=(0.35, 0.8))
    textures["walk"] = tx.texture(str(rng.choice(fam)), rng, base=walk_colour)
    textures["asphalt"] = tx.texture(tx.pick(rng, tx.surface_families("outdoor", split,
                                                                      "road")),
                                     rng, base=np.full(3, rng.uniform(0.2, 0.35)))
    grass = rng.random() < 0.7
    verge_base = (np.array([0.25, 0.45, 0.15]) if grass else np.array([0.4, 0.3, 0.2]))
    textures["verge"] = tx.texture(tx.pick(rng, tx.surface_families("outdoor", split,
                                                                    "verge")),
                                   rng, base=verge_base * rng.uniform(0.7, 1.2))
    walk_period = float(rng.uniform(0.8, 2.0))
    ww = rng.uniform(2.5, 5.0)
    curb_h = rng.uniform(0.08, 0.15)
    road_w = rng.uniform(5.0, 9.0)
    verge_w = rng.uniform(0.5, 3.0)
    x0, x1 = -3.0, length_m + 40.0
    xs, xc = x1 - x0 + 120.0, (x0 + x1 + 120.0) / 2  # the ground runs on to the far plane
    yl, yr = ww / 2, -ww / 2
    parts = [
        _box((xs, ww, 0.1), (xc, 0, -0.05), "flat", texture="walk", period_m=walk_period,
             walkable=True),
        _box((xs, 0.15, 0.1 + curb_h), (xc, yr - 0.075, -(curb_h + 0.1) / 2),
             "flat", rgba=_rgba(np.full(3, rng.uniform(0.55, 0.75))), walkable=True),
        _box((xs, road_w, 0.1), (xc, yr - 0.15 - road_w / 2, -curb_h - 0.05), "flat",
             texture="asphalt", period_m=2.0, walkable=True),
        # The verge runs on under the facades, so gaps between them show ground, not void.
        _box((xs, verge_w + 40.0, 0.12), (xc, yl + (verge_w + 40.0) / 2, -0.02), "nature",
             texture="verge", period_m=1.0),
    ]
    # Far side of the road: another sidewalk and a row of facades.
    y_far = yr - 0.15 - road_w
    parts.append(_box((xs, 40.0, 0.1 + curb_h), (xc, y_far - 20.0, -(curb_h + 0.1) / 2),
                      "flat", texture="walk", period_m=walk_period, walkable=True))
    for side_y, sign in ((yl + verge_w, 1), (y_far - 3.0, -1)):
        x = x0
        while x < x1:
            w, h = rng.uniform(6, 20), rng.uniform(5, 20)
            key = f"facade{len(textures)}"
            textures[key] = tx.texture(tx.pick(rng, tx.surface_families(
                "outdoor", split, "facade")), rng, base=tx.random_colour(
                rng, sat=(0.0, 0.4), val=(0.4, 0.9)))
            d = rng.uniform(0, 2.0)
            parts.append(_box((w, 1.0, h), (x + w / 2, side_y + sign * (0.5 + d), h / 2),
                              "construction", texture=key, period_m=rng.uniform(2.5, 4.0)))
            x += w + (rng.uniform(0.5, 4) if rng.random() < 0.3 else 0.0)
    # Parked cars on our side of the road.
    group = 1000
    x = x0 + rng.uniform(0, 8)
    while x < x1:
        if rng.random() < 0.6:
            col = _rgba(tx.random_colour(rng, sat=(0, 1), val=(0.1, 0.9)))
            lc, wc = rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.9)
            yc = yr - 0.15 - 0.3 - wc / 2
            kw = dict(rgba=col, obstacle=True, group=group)
            parts += [_box((lc, wc, 0.7), (x + lc / 2, yc, -curb_h + 0.25 + 0.35), "vehicle",
                           **kw),
                      _box((lc * 0.55, wc * 0.9, 0.55), (x + lc / 2, yc, -curb_h + 0.95 + 0.27),
                           "vehicle", rgba=(0.15, 0.18, 0.22, 1.0), obstacle=True,
                           group=group)]
            for dx in (0.7, lc - 0.7):
                for dy in (-wc / 2 + 0.15, wc / 2 - 0.15):
                    parts.append(Part("cylinder", (0.3, 0.2), (x + dx, yc + dy, -curb_h + 0.3),
                                      "vehicle", rgba=(0.05, 0.05, 0.05, 1.0), obstacle=True,
                                      group=group, orientation=(0.7071068, 0, 0, 0.7071068)))
            group += 1
        x += rng.uniform(5.5, 12.0)
    # Poles on the curb side, trees and bushes on the verge, a few pedestrians.
    x = x0 + rng.uniform(0, 10)
    while x < x1:
        h = rng.uniform(2.5, 6.0)
        parts.append(Part("cylinder", (rng.uniform(0.04, 0.1), h), (x, yr + 0.3, h / 2),
                          "object", rgba=_rgba(np.full(3, rng.uniform(0.2, 0.6))),
                          obstacle=True, group=group))
        if rng.random() < 0.4:
            parts.append(_box((0.05, 0.6, 0.6), (x, yr + 0.3, h - 0.3), "object",
                              rgba=_rgba(tx.random_colour(rng, sat=(0.6, 1), val=(0.5, 1))),
                              obstacle=True, group=group))
        group += 1
        x += rng.uniform(8, 25)
    x = x0 + rng.uniform(0, 6)
    while x < x1:
        y = yl + rng.uniform(0.3, max(0.35, verge_w - 0.3))
        green = _rgba(np.array([0.15, 0.4, 0.12]) * rng.uniform(0.6, 1.4))
        if rng.random() < 0.5:
            h = rng.uniform(2.0, 4.0)
            parts += [Part("cylinder", (0.12, h), (x, y, h / 2), "nature",
                           rgba=(0.3, 0.2, 0.12, 1.0), group=group),
                      Part("sphere", (rng.uniform(1.0, 2.0),), (x, y, h + 0.8), "nature",
                           rgba=green, group=group)]
        else:
            r = rng.uniform(0.3, 0.8)
            parts.append(Part("sphere", (r,), (x, y, r * 0.7), "nature", rgba=green,
                              group=group))
        group += 1
        x += rng.uniform(3, 12)
    for _ in range(int(rng.integers(0, 4))):
        xp, yp = rng.uniform(5, x1 - 10), y_far - rng.uniform(0.5, 2.5)
        hp = rng.uniform(1.55, 1.9)
        col = _rgba(tx.random_colour(rng, sat=(0, 1), val=(0.1, 0.9)))
        parts += [Part("cylinder", (0.2, hp - 0.25), (xp, yp, (hp - 0.25) / 2), "human",
                       rgba=col, group=group),
                  Part("sphere", (0.11,), (xp, yp, hp - 0.12), "human",
                       rgba=(0.8, 0.65, 0.5, 1.0), group=group)]
        group += 1
    band = (yr + 0.15, yl - 0.15)
    xr = (1.5, length_m + 6.0)
    # About 0-8 obstacles in view: the walkway is seen from 1.5 m to ~30 m ahead.
    density = 0.0 if rng.random() < 0.1 else rng.uniform(0.05, 0.3)
    parts += small_obstacles(rng, split, xr, band, "object", walk_colour, "walk",
                             walk_period, density, first_group=1,
                             obstacle_textures=add_obstacle_textures(rng, "outdoor", split,
                                                                     textures))
    parts += flat_distractors(rng, "outdoor", (0.5, length_m + 6.0), band, "flat",
                              walk_colour, textures, rng.uniform(0.2, 0.8), split)
    sky = (tuple(np.array([0.35, 0.55, 0.85]) * rng.uniform(0.8, 1.1)),
           tuple(np.array([0.8, 0.85, 0.9]) * rng.uniform(0.85, 1.1)))
    light = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.8, 1.5))
    scene = Scene("outdoor", split, parts, textures, length_m, min(0.4, ww / 2 - 0.5), light,
                  sky, tuple(walk_colour))
    return shift_lighting(scene, rng) if split == "shift" else scene


def add_obstacle_textures(rng: np.random.Generator, scenario: str, split: str,
                          textures: dict) -> tuple[str, ...]:
    """Adds ``split``'s obstacle textures (one per family, random colours; none in train
    and test, which draw nothing here) to ``textures``; returns their keys."""
    keys = []
    for family in tx.surface_families(scenario, split, "obstacle"):
        key = f"obstacle-{family}"
        textures[key] = tx.texture(family, rng,
                                   base=tx.random_colour(rng, sat=(0.3, 1.0), val=(0.3, 1.0)))
        keys.append(key)
    return tuple(keys)


def shift_lighting(scene: Scene, rng: np.random.Generator) -> Scene:
    """The shift world's light on ``scene``: a warm (tungsten) or cool (daylight, LED)
    tint, a low raking direction (20-35 deg above the horizon), less ambient and more
    diffuse and specular light than train and test (0.65 / 0.45 / 0.02); outdoors the
    sun casts shadows (indoors the renderer's one directional light would only put the
    whole corridor in the ceiling's shadow, at three times the render time)."""
    warm = rng.random() < 0.5
    colour = ((1.0, rng.uniform(0.78, 0.88), rng.uniform(0.55, 0.7)) if warm
              else (rng.uniform(0.8, 0.9), rng.uniform(0.9, 0.97), 1.0))
    azimuth = rng.uniform(0, 2 * np.pi)
    elevation = np.radians(rng.uniform(20, 35))
    direction = (float(np.cos(azimuth) * np.cos(elevation)),
                 float(np.sin(azimuth) * np.cos(elevation)), float(np.sin(elevation)))
    return dataclasses.replace(scene, light_direction=direction,
                               light_colour=tuple(float(c) for c in colour),
                               ambient=float(rng.uniform(0.35, 0.5)),
                               diffuse=float(rng.uniform(0.6, 0.8)),
                               specular=float(rng.uniform(0.15, 0.35)),
                               shadows=scene.scenario == "outdoor")


def families(scenario: str, split: str) -> tuple[str, ...]:
    return tx.families(scenario, split)


def build_scene(scenario: str, rng: np.random.Generator, split: str = "train",
                length_m: float = 30.0) -> Scene:
    """Dispatch to :func:`indoor` or :func:`outdoor`; raises InputError on bad arguments."""
    if scenario not in SCENARIOS:
        raise InputError(f"unknown scenario {scenario!r} (expected one of {', '.join(SCENARIOS)})")
    if split not in SPLITS:
        raise InputError(f"unknown split {split!r} (expected one of {', '.join(SPLITS)})")
    if not 5.0 <= length_m <= 1000.0:
        raise InputError(f"scene length {length_m} m is outside 5..1000 m")
    return (indoor if scenario == "indoor" else outdoor)(rng, split, float(length_m))
