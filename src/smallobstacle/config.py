"""YAML configs: ``configs/paper.yaml`` (the paper's numbers) and ``configs/compact.yaml``.

A config is a nested mapping with one section per part of the system:
``postprocess`` (Sec. 3.3), ``planning`` (Sec. 3.4) and ``model`` (Sec. 3.1).
``load_config`` accepts a bundled name (``"paper"``, ``"compact"``) or a path, and
``postprocess_config`` / ``planning_config`` turn sections into typed dataclasses.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import yaml

from smallobstacle.frame import InputError

CONFIG_DIR = Path(__file__).parent / "configs"
DEFAULT_CONFIG = "compact"


@dataclass(frozen=True)
class PostprocessConfig:
    """Morphology coefficients of Eq. 7: structuring element a_i = f(k_i * min(w, h))."""

    k1: float = 1 / 80  # closing: the largest obstacle we may fill in
    k2: float = 1 / 48  # erosion of road: groups obstacles closer than a2
    k3: float = 1 / 64  # dilation of road: k3 < k2, so obstacles grow by the robot's size


@dataclass(frozen=True)
class PlanningConfig:
    """Local destination (Eqs. 9-12) and APF (Eqs. 13-15) parameters."""

    alpha: float = 1 / 24          # T = alpha * w, the road breadth the robot needs (Eq. 10)
    destination: str = "reachable"  # "reachable" (default) or "paper" (Eq. 11 literally)
    # Eqs. 13-14 in pixels; only mu_a / mu_r matters (the robot steps along F / |F|):
    # an obstacle deflects it within d_g * sqrt(mu_r / mu_a), 30 px at the start of a
    # 300 px path. 100 reaches 89 % of 120 sample maps with 0.5 % of steps needing a
    # slide; 30-1000 reached 86-92 % (sweep in planning/apf.py's docstring).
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
    except (OSError, yaml.YAMLError) as e:
        raise InputError(f"{p}: cannot read config: {e}".splitlines()[0]) from None
    if not isinstance(data, dict):
        raise InputError(f"{p}: a config must be a mapping of sections")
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


def _section(cls, cfg: dict | None, key: str):
    values = (cfg or {}).get(key) or {}
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = set(values) - known
    if unknown:
        raise InputError(f"config section {key!r}: unknown keys {sorted(unknown)}")
    return cls(**values)


def postprocess_config(cfg: dict | None = None) -> PostprocessConfig:
    return _section(PostprocessConfig, cfg, "postprocess")


def planning_config(cfg: dict | None = None) -> PlanningConfig:
    return _section(PlanningConfig, cfg, "planning")
