"""YAML configs: ``configs/paper.yaml`` (the paper's numbers) and ``configs/compact.yaml``.

A config is a nested mapping with one section per part of the system:
``postprocess`` (Sec. 3.3), ``planning`` (Sec. 3.4), ``model`` (Sec. 3.1), ``augment``
and ``train`` (Sec. 4.1), plus its ``name``; any other top-level key (a misspelled
``planing:``) is an :class:`InputError` naming it.
``load_config`` accepts a bundled name (``"paper"``, ``"compact"``) or a path, and
``postprocess_config`` / ``planning_config`` turn sections into typed dataclasses.

Every section is read by :func:`config_section` (a mapping whose keys are the
dataclass's fields; anything else is an :class:`InputError`), and every dataclass checks
its values' types and ranges on construction (:func:`check_number`), so a bad value is
a one-line error naming its key, not a traceback or a silently useless plan.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import yaml

from smallobstacle.frame import InputError

CONFIG_DIR = Path(__file__).parent / "configs"
DEFAULT_CONFIG = "compact"
# The local destination rules of planning/destination.py (Sec. 3.4.1), named here so that
# a config can be checked without importing the planner.
DESTINATION_RULES = ("reachable", "paper")
# What the planner does when the APF does not reach the destination (planning/route.py):
# search a minimum-cost route on the inflated map, or nothing (the paper).
FALLBACKS = ("route", "none")
# How the closing of Sec. 3.3 treats small obstacles (planning/morphology.py): the paper's
# a1 square everywhere, a square of a fixed size on the ground per image row, or the
# paper's square but stage 2's obstacle components kept.
MORPHOLOGY_MODES = ("paper", "ground", "keep_obstacles")
# The top-level keys a config may have: one section per part of the system (``augment`` is
# read by training.augment, ``train`` by the training loop) and the config's ``name``.
SECTIONS = ("postprocess", "planning", "model", "augment", "train")
TOP_LEVEL_KEYS = (*SECTIONS, "name")


def check_number(where: str, value, low: float | None = None, high: float | None = None, *,
                 low_inclusive: bool = False, high_inclusive: bool = False,
                 integer: bool = False) -> None:
    """Raise :class:`InputError` ``"config WHERE: expected ..., got VALUE"`` unless ``value``
    is a finite real number (an integer when ``integer``; never a bool) inside the
    interval from ``low`` to ``high`` (open ends unless ``*_inclusive``; ``None``: unbounded).
    """
    kind = "an integer" if integer else "a number"
    if high is None and low == 0 and not low_inclusive:
        kind, interval = f"a positive {'integer' if integer else 'number'}", ""
    elif high is None:
        interval = "" if low is None else f" {'>=' if low_inclusive else '>'} {low:g}"
    else:
        interval = (f" in {'[' if low_inclusive else '('}{low:g}, {high:g}"
                    f"{']' if high_inclusive else ')'}")
    ok = (isinstance(value, numbers.Integral if integer else numbers.Real)
          and not isinstance(value, bool) and math.isfinite(value)
          and (low is None or (value >= low if low_inclusive else value > low))
          and (high is None or (value <= high if high_inclusive else value < high)))
    if not ok:
        raise InputError(f"config {where}: expected {kind}{interval}, got {value!r}")


def config_section(cls, mapping, where: str):
    """The dataclass ``cls`` from one config section: ``cls(**mapping)``.

    ``mapping``: the section's key/value mapping, or ``None`` for all defaults. A section
    that is not a mapping, or has keys that are not fields of ``cls``, is an
    :class:`InputError` naming ``where`` (e.g. ``"planning"``, ``"model.stage1"``); the
    values are checked by ``cls`` itself.
    """
    if mapping is None:
        mapping = {}
    if not isinstance(mapping, Mapping):
        raise InputError(f"config section {where!r}: expected a mapping of keys to values, "
                         f"got {type(mapping).__name__} {mapping!r}")
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(str(k) for k in mapping if k not in known)
    if unknown:
        raise InputError(f"config section {where!r}: unknown keys {unknown}")
    return cls(**mapping)


@dataclass(frozen=True)
class PostprocessConfig:
    """Morphology coefficients of Eq. 7: structuring element a_i = f(k_i * min(w, h))."""

    k1: float = 1 / 80  # closing: the largest obstacle we may fill in
    k2: float = 1 / 48  # erosion of road: groups obstacles closer than a2
    k3: float = 1 / 64  # dilation of road: k3 < k2, so obstacles grow by the robot's size
    mode: str = "paper"  # the closing: one of MORPHOLOGY_MODES (planning/morphology.py)
    ground_closing_m: float = 0.03  # mode "ground": the closing's side on the ground, metres
    keep_min_area_px: int = 0  # mode "keep_obstacles": smallest kept component, pixels

    def __post_init__(self) -> None:
        for key in ("k1", "k2", "k3"):
            check_number(f"postprocess.{key}", getattr(self, key), 0, 1)
        if self.mode not in MORPHOLOGY_MODES:
            raise InputError(f"config postprocess.mode: unknown mode {self.mode!r}, "
                             f"expected one of {', '.join(MORPHOLOGY_MODES)}")
        check_number("postprocess.ground_closing_m", self.ground_closing_m, 0)
        check_number("postprocess.keep_min_area_px", self.keep_min_area_px, 0,
                     low_inclusive=True, integer=True)


@dataclass(frozen=True)
class PlanningConfig:
    """Local destination (Eqs. 9-12) and APF (Eqs. 13-15) parameters."""

    alpha: float = 1 / 24          # T = alpha * w, the road breadth the robot needs (Eq. 10)
    destination: str = "reachable"  # "reachable" (default) or "paper" (Eqs. 9-12 literally)
    # Eqs. 13-14 in pixels; only mu_a / mu_r matters (the robot steps along F / |F|):
    # an obstacle deflects it within d_g * sqrt(mu_r / mu_a), 30 px at the start of a
    # 300 px path. 100 was chosen by the sweep in docs/benchmarks.md.
    mu_r: float = 1.0              # repulsive scaling factor of Eq. 13
    mu_a: float = 100.0            # attractive scaling factor of Eq. 14
    step_px: float = 8.0           # APF step length on the image plane, pixels
    max_iters: int = 400           # APF iteration bound
    robot_width_m: float = 0.5     # robot width, for inflation on the ground plane
    # Robot width on the image plane (no camera model) as a fraction of the image width w,
    # like T = alpha * w: 1/32 is 20 px at 640 wide, 10 px at 320. Below alpha = 1/24, so a
    # row just wide enough for Eq. 10 still fits the footprint plus a 1 px margin each side.
    robot_width_fraction: float = 1 / 32
    rotate_deg: float = 15.0       # recovery rotation when blocked (Sec. 3.4.2)
    fallback: str = "route"        # APF failed: "route" (planning/route.py) or "none" (paper)
    route_cell_px: int = 4         # the route's search grid: cells of this many pixels a side
    # The back half plans on the road image shrunk to at most this many columns (the
    # compact network's 320; planning/backhalf.py): step_px and
    # postprocess.keep_min_area_px stay in the input image's pixels (scaled with it),
    # route_cell_px counts pixels of the smaller image. None: plan at the image's own
    # resolution (the paper's).
    plan_width_px: int | None = 320

    def __post_init__(self) -> None:
        check_number("planning.alpha", self.alpha, 0, 1, high_inclusive=True)
        if self.destination not in DESTINATION_RULES:
            raise InputError(f"config planning.destination: unknown rule {self.destination!r}, "
                             f"expected one of {', '.join(DESTINATION_RULES)}")
        if self.fallback not in FALLBACKS:
            raise InputError(f"config planning.fallback: unknown fallback {self.fallback!r}, "
                             f"expected one of {', '.join(FALLBACKS)}")
        for key in ("mu_r", "mu_a", "step_px", "robot_width_m"):
            check_number(f"planning.{key}", getattr(self, key), 0)
        check_number("planning.max_iters", self.max_iters, 1, low_inclusive=True, integer=True)
        check_number("planning.robot_width_fraction", self.robot_width_fraction, 0, 1)
        check_number("planning.rotate_deg", self.rotate_deg, 0, 180, high_inclusive=True)
        check_number("planning.route_cell_px", self.route_cell_px, 1, 32, low_inclusive=True,
                     high_inclusive=True, integer=True)
        if self.plan_width_px is not None:
            check_number("planning.plan_width_px", self.plan_width_px, 16, low_inclusive=True,
                         integer=True)


def load_config(name_or_path: str | Path = DEFAULT_CONFIG) -> dict:
    """Load a config by bundled name or file path; raise :class:`InputError` if unreadable."""
    p = Path(name_or_path)
    if not p.suffix and not p.exists():
        p = CONFIG_DIR / f"{name_or_path}.yaml"
    try:
        data = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        names = sorted(q.stem for q in CONFIG_DIR.glob("*.yaml"))
        raise InputError(f"{p}: no such config (bundled: {', '.join(names)})") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise InputError(f"{p}: cannot read config: {e}".splitlines()[0]) from None
    if not isinstance(data, dict):
        raise InputError(f"{p}: a config must be a mapping of sections")
    unknown = sorted(str(k) for k in data if k not in TOP_LEVEL_KEYS)
    if unknown:
        close = difflib.get_close_matches(unknown[0], TOP_LEVEL_KEYS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise InputError(f"{p}: unknown top-level key {unknown[0]!r}{hint}; a config has "
                         f"{', '.join(TOP_LEVEL_KEYS)}")
    data.setdefault("name", p.stem)
    return data


def set_key(cfg: dict, dotted: str, value) -> dict:
    """Set ``cfg["a"]["b"] = value`` for ``dotted = "a.b"`` (creating sections); returns
    ``cfg``. Command-line overrides go through here so the written config shows them."""
    *path, last = dotted.split(".")
    node = cfg
    for key in path:
        node = node.setdefault(key, {})
    node[last] = value
    return cfg


def postprocess_config(cfg: dict | None = None) -> PostprocessConfig:
    """The typed ``postprocess`` section of a loaded config (defaults where absent)."""
    return config_section(PostprocessConfig, (cfg or {}).get("postprocess"), "postprocess")


def planning_config(cfg: dict | None = None) -> PlanningConfig:
    """The typed ``planning`` section of a loaded config (defaults where absent)."""
    return config_section(PlanningConfig, (cfg or {}).get("planning"), "planning")
