"""``smallobstacle plan --road-mask PNG``: the back half alone on a binary road image.

Reads an 8-bit single-channel PNG (nonzero = road), runs :class:`~smallobstacle.
backhalf.BackHalf` with the config's parameters and prints one JSON object as the
last stdout line::

    {"width", "height", "sizes": [a1, a2, a3], "destination": [row, col] | null,
     "status", "rotate_deg", "path_px": [[row, col], ...], "path_m": [[x, y], ...] | null,
     "latency_ms": {"morphology", "destination", "apf", "total"}}

``--meta`` takes a dataset ``meta.json`` (docs/dataset-format.md) whose intrinsics,
``camera_height_m`` and ``camera_pitch_deg`` give the metric path ``path_m``
(robot frame, x forward, y left, metres). ``--out`` writes the paper-style overlay
(``viz.draw_overlay``) on the binary mask and, beside it, ``config.yaml``: the
resolved config (the file's sections with every back-half parameter filled in).

Bad input (a missing or unreadable file, a mask that is not 2-D — a 3-channel PNG
included —, empty, or not 8-bit) is an :class:`~smallobstacle.frame.InputError`
naming the file: one line on stderr, exit code 2.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from smallobstacle.commands._common import add_config_argument, emit, output_dir
from smallobstacle.config import load_config, planning_config, postprocess_config
from smallobstacle.frame import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--road-mask", required=True, metavar="PNG",
                        help="binary road image, 8-bit single channel, nonzero = road")
    parser.add_argument("--meta", metavar="JSON",
                        help="dataset meta.json with intrinsics, camera_height_m, "
                             "camera_pitch_deg, for the path in metres")
    add_config_argument(parser)
    parser.add_argument("--out", metavar="PNG", help="write the overlay image here")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


def read_road_mask(path: str | Path) -> np.ndarray:
    """The road image at ``path``: ``(H, W)`` ``uint8``; :class:`InputError` naming the file."""
    import cv2

    from smallobstacle.planning.backhalf import validate_road

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file" if not p.exists() else f"{p}: not a file")
    if p.stat().st_size == 0:
        raise InputError(f"{p}: the file is empty")
    road = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if road is None:
        raise InputError(f"{p}: cannot be read as an image")
    return validate_road(road, what=str(p))


def read_ground(path: str | Path, shape: tuple[int, int]):
    """A :class:`~smallobstacle.planning.ground.GroundModel` from ``meta.json`` at ``path``."""
    from smallobstacle.planning.ground import GroundModel

    p = Path(path)
    try:
        meta = json.loads(p.read_text())
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{p}: cannot read meta.json: {e}".splitlines()[0]) from None
    if isinstance(meta, dict) and "width" in meta and "height" in meta:
        if (meta["height"], meta["width"]) != shape:
            raise InputError(f"{p}: meta is for {meta['width']}x{meta['height']} images, "
                             f"the road mask is {shape[1]}x{shape[0]}")
    try:
        return GroundModel.from_meta(meta)
    except InputError as e:
        raise InputError(f"{p}: {e}") from None


def resolved_config(cfg: dict, post_cfg, plan_cfg) -> dict:
    """``cfg`` with its ``postprocess`` and ``planning`` sections as the typed configs
    resolved them (defaults filled in)."""
    from dataclasses import asdict

    return {**cfg, "postprocess": asdict(post_cfg), "planning": asdict(plan_cfg)}


def write_overlay(path: str | Path, raw_road: np.ndarray, road: np.ndarray, plan,
                  config: dict) -> None:
    """The overlay PNG at ``path`` and the resolved ``config`` as ``config.yaml`` beside it
    (:func:`smallobstacle.commands._common.output_dir`, as every command that writes a folder)."""
    from smallobstacle.viz import draw_overlay, road_mask_image, save_png

    save_png(path, draw_overlay(road_mask_image(raw_road), road, plan))  # creates the folder
    output_dir(Path(path).parent, config)


def run(args: argparse.Namespace) -> int:
    from smallobstacle.planning.backhalf import BackHalf
    from smallobstacle.planning.morphology import element_sizes

    cfg = load_config(args.config)
    post_cfg, plan_cfg = postprocess_config(cfg), planning_config(cfg)
    raw = read_road_mask(args.road_mask)
    ground = read_ground(args.meta, raw.shape) if args.meta else None
    plan, road, timings = BackHalf(post_cfg, plan_cfg).run(raw, ground)
    if args.out:
        write_overlay(args.out, raw, road, plan, resolved_config(cfg, post_cfg, plan_cfg))
    height, width = raw.shape
    result = {"width": width, "height": height,
              "sizes": list(element_sizes(width, height, post_cfg)), **plan.to_json(),
              "latency_ms": {k: round(v, 4) for k, v in timings.items()}}
    emit(result, args.json)
    return 0
