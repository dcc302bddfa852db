"""``smallobstacle plan --road-mask PNG``: the back half alone on a binary road image.

Reads an 8-bit single-channel image (nonzero = road; PNG or another lossless format),
or draws one of the bundled sample masks with ``--sample KIND [--seed N]``
(:func:`smallobstacle.planning.samples.road_mask`, 640x480), runs :class:`~smallobstacle.
planning.backhalf.BackHalf` with the config's parameters and prints one JSON object as
the last stdout line::

    {"width", "height", "planned_at": [w, h], "sizes": [a1, a2, a3],
     "destination": [row, col] | null, "status", "rotate_deg",
     "path_px": [[row, col], ...], "path_m": [[x, y], ...] | null,
     "latency_ms": {"morphology", "destination", "apf", "total"}}

``planned_at`` is the size the back half planned at (``planning.plan_width_px``,
planning/backhalf.py), ``sizes`` the morphology's elements there; ``destination`` and
``path_px`` are in the mask's own pixels.

``--meta`` takes a dataset ``meta.json`` (docs/dataset-format.md) whose intrinsics,
``camera_height_m`` and ``camera_pitch_deg`` give the metric path ``path_m``
(robot frame, x forward, y left, metres). ``--out`` writes the paper-style overlay
(``viz.draw_overlay``) on the binary mask and, beside it, the resolved config (the
file's sections with every back-half parameter filled in) under the overlay's own name:
``--out DIR/overlay.png`` writes ``DIR/overlay.config.yaml``, so no file the user did not
name (a ``DIR/config.yaml`` of their own) is overwritten.

Bad input (a missing or unreadable file, a mask that is not 2-D — a 3-channel or a
palette PNG included —, empty, not 8-bit, or stored in a lossy format, JPEG or lossy
WebP, whose compression artefacts would change the road) is an
:class:`~smallobstacle.frame.InputError` naming the file: one line on stderr, exit code 2.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from smallobstacle.commands._common import add_config_argument, emit
from smallobstacle.config import load_config, planning_config, postprocess_config
from smallobstacle.frame import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from smallobstacle.planning.samples import KINDS

    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--road-mask", metavar="PNG",
                        help="binary road image, 8-bit single channel, nonzero = road, "
                             "lossless (PNG; JPEG is refused)")
    source.add_argument("--sample", choices=KINDS, metavar="KIND",
                        help=f"a bundled 640x480 sample mask instead: {', '.join(KINDS)}")
    parser.add_argument("--seed", type=int, default=0,
                        help="which sample of KIND (with --sample; default: 0)")
    parser.add_argument("--meta", metavar="JSON",
                        help="dataset meta.json with intrinsics, camera_height_m, "
                             "camera_pitch_deg, for the path in metres")
    add_config_argument(parser)
    parser.add_argument("--out", metavar="PNG",
                        help="write the overlay image here, and the resolved config beside "
                             "it as NAME.config.yaml")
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
    with open(p, "rb") as f:
        refused = _refused_format(f)
    if refused:
        raise InputError(f"{p}: {refused}")
    road = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if road is None:
        raise InputError(f"{p}: cannot be read as an image")
    return validate_road(road, what=str(p))


def _refused_format(f) -> str | None:
    """Why the image file ``f`` (open, binary) cannot be a road mask, from its header, or
    ``None``. A lossy format changes pixel values near every edge, so a mask stored in it
    plans on different road; a palette PNG holds colour indices that OpenCV expands to
    colours."""
    head = f.read(64)
    lossy = "is lossy (its compression artefacts change the road): save the mask as PNG"
    if head.startswith(b"\xff\xd8\xff"):
        return f"a JPEG image {lossy}"
    if head.startswith(b"RIFF") and head[8:12] == b"WEBP":
        f.seek(12)
        while (chunk := f.read(8)) and len(chunk) == 8:  # RIFF chunks: fourcc, size (LE)
            if chunk[:4] == b"VP8 ":
                return f"a lossy WebP image {lossy}"
            f.seek((int.from_bytes(chunk[4:], "little") + 1) & ~1, 1)
        return None
    if head.startswith(b"\x89PNG\r\n\x1a\n") and head[12:16] == b"IHDR" and head[25] == 3:
        return ("a palette (indexed-colour) PNG, not a mask: save it as an 8-bit greyscale "
                "PNG, nonzero = road")
    return None


def read_ground(path: str | Path, shape: tuple[int, int]):
    """A :class:`~smallobstacle.geometry.ground.GroundModel` from ``meta.json`` at ``path``."""
    from smallobstacle.geometry.ground import GroundModel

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


def config_path(overlay: str | Path) -> Path:
    """Where ``--out OVERLAY`` puts the resolved config: ``DIR/NAME.config.yaml`` beside
    ``DIR/NAME.png``."""
    overlay = Path(overlay)
    return overlay.with_name(f"{overlay.stem}.config.yaml")


def write_overlay(path: str | Path, raw_road: np.ndarray, road: np.ndarray, plan,
                  config: dict, config_source: str | Path | None = None) -> Path:
    """The overlay PNG at ``path`` and the resolved ``config`` beside it at
    :func:`config_path`; returns that path. Refuses (:class:`InputError`) to write the
    config over ``config_source``, the file it was read from."""
    import yaml

    from smallobstacle.viz import draw_overlay, road_mask_image, save_png

    cfg_path = config_path(path)
    if config_source is not None and cfg_path.exists() and cfg_path.samefile(config_source):
        raise InputError(f"{cfg_path}: is the --config file; --out {path} would write the "
                         f"resolved config over it: choose another --out name")
    save_png(path, draw_overlay(road_mask_image(raw_road), road, plan))  # creates the folder
    try:
        cfg_path.write_text(yaml.safe_dump(config, sort_keys=False))
    except OSError as e:
        raise InputError(f"{cfg_path}: cannot write the config: {e.strerror}") from None
    return cfg_path


def run(args: argparse.Namespace) -> int:
    from smallobstacle.planning.backhalf import BackHalf, plan_shape
    from smallobstacle.planning.morphology import element_sizes

    cfg = load_config(args.config)
    post_cfg, plan_cfg = postprocess_config(cfg), planning_config(cfg)
    if args.sample:
        from smallobstacle.planning.samples import road_mask

        if args.seed < 0:
            raise InputError(f"--seed must be >= 0, got {args.seed}")
        raw = road_mask(args.sample, seed=args.seed)
    else:
        raw = read_road_mask(args.road_mask)
    ground = read_ground(args.meta, raw.shape) if args.meta else None
    plan, road, timings = BackHalf(post_cfg, plan_cfg).run(raw, ground)
    if args.out:
        write_overlay(args.out, raw, road, plan, resolved_config(cfg, post_cfg, plan_cfg),
                      config_source=args.config if Path(args.config).is_file() else None)
    height, width = raw.shape
    planned = plan_shape(raw.shape, plan_cfg.plan_width_px)
    result = {"width": width, "height": height, "planned_at": [planned[1], planned[0]],
              "sizes": list(element_sizes(planned[1], planned[0], post_cfg)), **plan.to_json(),
              "latency_ms": {k: round(v, 4) for k, v in timings.items()}}
    emit(result, args.json)
    return 0
