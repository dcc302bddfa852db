"""Helpers every sub-command uses: output, output folders, ``--set``, the camera and
stream arguments of the commands that read recordings (``run``, ``label``, ``adapt``) and
the network's arguments (:mod:`smallobstacle.segmenters.from_args`, re-exported here).

Sub-commands import from here, never from :mod:`smallobstacle.cli` (the entry point).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from smallobstacle.frame import InputError

# The network's arguments live below the CLI layer (the ROS 2 node reads them too); the
# sub-commands keep importing them from here.
from smallobstacle.segmenters.from_args import (  # noqa: F401
    BACKENDS,
    add_backend_argument,
    add_config_argument,
    add_network_arguments,
    check_device,
    check_precision,
    network_config,
    network_segmenter,
    parse_size,
    with_roi_crop,
    with_runtime_options,
)


def emit(result: dict, as_json: bool) -> None:
    """Print ``result``: one JSON line when ``as_json``, else ``key: value`` lines."""
    if as_json:
        print(json.dumps(result, separators=(",", ":")))
        return
    for key, value in result.items():
        print(f"{key}: {json.dumps(value) if isinstance(value, (list, dict)) else value}")


def output_dir(path: str | Path, config: dict | None = None,
               config_source: str | Path | None = None) -> Path:
    """Create the output folder ``path`` (clear :class:`InputError` if it cannot be) and,
    given the resolved ``config``, write it beside the outputs as ``config.yaml``.

    ``config_source``: the ``--config`` the command read; when that file *is*
    ``path/config.yaml`` it is never overwritten (an :class:`InputError` instead)."""
    out = Path(path)
    target = out / "config.yaml"
    if (config is not None and config_source is not None and target.is_file()
            and Path(config_source).is_file()
            and target.resolve() == Path(config_source).resolve()):
        raise InputError(f"{target}: that is the --config being read; writing the resolved "
                         "config would overwrite it (choose another --out)")
    try:
        out.mkdir(parents=True, exist_ok=True)
        if config is not None:
            import yaml

            target.write_text(yaml.safe_dump(config, sort_keys=False))
    except OSError as e:
        raise InputError(f"{out}: cannot write the output folder: {e.strerror}") from None
    return out


def output_file(path: str | Path, flag: str) -> Path:
    """Check before any work that the file ``path`` (an output the user named with
    ``flag``) can be written: its folder is created if missing and probed with a
    temporary file; a folder at ``path`` or an unwritable place is an :class:`InputError`."""
    import tempfile

    p = Path(path)
    if p.is_dir():
        raise InputError(f"{flag} {p}: that is a folder; name a file")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=p.parent, prefix=".write-test-"):
            pass
    except OSError as e:
        raise InputError(f"{flag} {p}: cannot write there: {e.strerror}") from None
    return p


BACK_HALF_SECTIONS = ("postprocess", "planning")


def add_set_argument(parser: argparse.ArgumentParser,
                     sections: tuple[str, ...] | None = BACK_HALF_SECTIONS) -> None:
    """The one ``--set KEY=VALUE ...`` argument: config values (YAML) over the config's,
    only under ``sections`` (``None``: any key); read them back with :func:`apply_sets`."""
    if sections is None:
        text = ("override config values, e.g. train.lr_stage2=0.001 "
                "train.stage2_class_weights=[1,6,1] (YAML values; the written config.yaml "
                "and the model carry them)")
    else:
        text = (f"override the back half's config values ({', '.join(sections)} keys), e.g. "
                "postprocess.mode=ground planning.fallback=none (YAML values; the network's "
                "own keys come with the model)")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", help=text)


def set_items(items: list[str],
              sections: tuple[str, ...] | None = BACK_HALF_SECTIONS) -> list[tuple[str, object]]:
    """``--set KEY=VALUE ...`` read: ``(key, value)`` pairs in order (``VALUE`` read as
    YAML); an :class:`InputError` for a malformed item or a key outside ``sections``."""
    import yaml

    pairs = []
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise InputError(f"--set {item!r}: expected KEY=VALUE, e.g. "
                             f"{'postprocess.mode=ground' if sections else 'train.epochs=10'}")
        if sections is not None and key.split(".")[0] not in sections:
            raise InputError(f"--set {key}: only {', '.join(k + '.*' for k in sections)} keys "
                             "here (the network's keys come with the model)")
        try:
            pairs.append((key, yaml.safe_load(value)))
        except yaml.YAMLError:
            raise InputError(f"--set {item!r}: the value is not valid YAML") from None
    return pairs


def apply_sets(cfg: dict, items: list[str],
               sections: tuple[str, ...] | None = BACK_HALF_SECTIONS) -> dict:
    """A copy of ``cfg`` with each ``KEY=VALUE`` of ``items`` set (:func:`set_items`)."""
    import copy

    from smallobstacle.config import set_key

    cfg = copy.deepcopy(cfg)
    for key, value in set_items(items, sections):
        set_key(cfg, key, value)
    return cfg


def set_values(items: list[str],
               sections: tuple[str, ...] | None = BACK_HALF_SECTIONS) -> dict:
    """The overrides ``items`` apply, as ``{key: value}`` (a key given twice: its last
    value): what a run records, to tell runs of different settings apart."""
    return dict(set_items(items, sections))


def config_sha256(cfg: dict) -> str:
    """SHA-256 (hex) of the resolved config ``cfg`` (its JSON with sorted keys): equal for
    equal settings, whatever file and overrides they came from."""
    import hashlib

    return hashlib.sha256(json.dumps(cfg, sort_keys=True, default=str).encode()).hexdigest()


# ------------------------------------------------------------- camera and streams

ROBOT_FRAME_HELP = "robot frame on TF: the TF mounting hangs below it (default: base_link)"


def add_camera_stream_arguments(parser: argparse.ArgumentParser, mounting: bool = True,
                                robot_frame_help: str = ROBOT_FRAME_HELP):
    """The "camera and streams" group: intrinsics flags, with ``mounting`` the camera's
    height and pitch, bag topics, colour / depth matching, TUM depth units, odometry
    topic and frames; returns the group (a command adds its own options to it). Read
    back with :func:`camera_and_stream`."""
    group = parser.add_argument_group("camera and streams")
    for flag, what in (("--fx", "focal length x (px)"), ("--fy", "focal length y (px)"),
                       ("--cx", "principal point x (px)"), ("--cy", "principal point y (px)")):
        group.add_argument(flag, type=float, default=None,
                           help=f"{what}, where the source has no intrinsics")
    if mounting:
        group.add_argument("--camera-height-m", type=float, default=None,
                           help="camera height above the ground (default: the source's, else "
                                "estimated from the depth)")
        group.add_argument("--camera-pitch-deg", type=float, default=None,
                           help="camera pitch, positive looking down (default: as the height)")
    group.add_argument("--rgb-topic", default=None, help="bag colour topic (default: found)")
    group.add_argument("--depth-topic", default=None, help="bag depth topic (default: found)")
    group.add_argument("--info-topic", default=None,
                       help="bag CameraInfo topic (default: beside the depth topic)")
    group.add_argument("--max-time-diff", type=float, default=0.02, metavar="S",
                       help="match colour and depth at most S seconds apart")
    group.add_argument("--tum-depth-scale", type=float, default=5000.0, metavar="UNITS",
                       help="tum:DIR depth PNG units per metre (default 5000, the TUM "
                            "benchmark's; 1000 for a recording in millimetres)")
    group.add_argument("--odom-topic", default=None,
                       help="bag nav_msgs/Odometry topic (default: the only one, else TF)")
    group.add_argument("--odom-frame", default="odom",
                       help="odometry frame of the TF poses (default: odom)")
    group.add_argument("--robot-frame", default="base_link", help=robot_frame_help)
    return group


def camera_and_stream(args: argparse.Namespace):
    """``(CameraFlags, StreamOptions)`` from :func:`add_camera_stream_arguments`'s
    arguments, checked (one line for a bad ``--max-time-diff`` or ``--tum-depth-scale``)."""
    import math

    from smallobstacle.geometry.camera import CameraFlags
    from smallobstacle.sources.stream import StreamOptions

    if not args.max_time_diff > 0:
        raise InputError(f"--max-time-diff must be positive, got {args.max_time_diff}")
    scale = args.tum_depth_scale
    if not (math.isfinite(scale) and scale > 0):
        raise InputError(f"--tum-depth-scale must be a positive number, got {scale}")
    camera = CameraFlags(args.fx, args.fy, args.cx, args.cy,
                         getattr(args, "camera_height_m", None),
                         getattr(args, "camera_pitch_deg", None))
    return camera, StreamOptions(camera, args.rgb_topic, args.depth_topic, args.info_topic,
                                 args.max_time_diff, scale, args.odom_topic, args.odom_frame,
                                 args.robot_frame)
