"""Pictures of the results, as in the paper's last figure ("Obstacle avoidance results").

The overlay (Sec. 4.4): the road area contoured by a green line, obstacles marked
by red bounding boxes, the destination a pink circle and the path several blue
circles; the thick blue circles closest to the bottom are the steps of one
calculation (five in the paper), the thin rest are for demonstration.

Everything here takes and returns ``uint8`` RGB images (``(H, W, 3)``); the
conversion to OpenCV's BGR happens only in :func:`save_png`. Video goes through
imageio-ffmpeg as H.264 MP4 (yuv420p).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from smallobstacle.frame import InputError, validate_rgb
from smallobstacle.roi import road_roi

GREEN = (0, 255, 0)
RED = (255, 0, 0)
PINK = (255, 105, 180)
BLUE = (0, 0, 255)
WHITE = (255, 255, 255)
BLACK = (0, 0, 0)

# Stage 2's classes (labels.STAGE2_CLASSES: road, obstacle, others); 255 (ignore) black.
STAGE2_PALETTE = np.array([[128, 64, 128], [220, 20, 60], [70, 70, 70]], np.uint8)


def _road(road: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    road = np.asarray(road)
    if road.shape != shape:
        raise InputError(f"road mask {road.shape} does not match the image {shape}")
    return (road != 0).astype(np.uint8)


def road_contours(road: np.ndarray) -> list[np.ndarray]:
    """Outer contours of the road area (``cv2.findContours``, external only)."""
    contours, _ = cv2.findContours((np.asarray(road) != 0).astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_SIMPLE)
    return list(contours)


def obstacle_boxes(road: np.ndarray, obstacles: np.ndarray | None = None,
                   min_area: int = 1) -> np.ndarray:
    """``(K, 4)`` int boxes ``(x, y, w, h)`` in pixels, one per obstacle.

    Without ``obstacles``: the 8-connected components of non-road pixels that lie
    inside the road's outer contour (holes in the road), of at least ``min_area``
    pixels. With ``obstacles`` (``(H, W)`` int instance map, 0 = none): one box per
    nonzero id.
    """
    road = (np.asarray(road) != 0).astype(np.uint8)
    if obstacles is None:
        inside = road_roi(road)
        _, _, stats, _ = cv2.connectedComponentsWithStats(inside & (1 - road), connectivity=8)
        stats = stats[1:]
        return stats[stats[:, cv2.CC_STAT_AREA] >= min_area, :4].astype(np.int64)
    ids = np.asarray(obstacles)
    if ids.shape != road.shape:
        raise InputError(f"obstacle map {ids.shape} does not match the road mask {road.shape}")
    rows, cols = np.nonzero(ids)
    if rows.size == 0:
        return np.zeros((0, 4), np.int64)
    uniq, inv = np.unique(ids[rows, cols], return_inverse=True)
    points = np.stack([cols, rows], axis=1)              # (x, y)
    lo = np.full((len(uniq), 2), max(ids.shape), np.int64)
    hi = np.full((len(uniq), 2), -1, np.int64)
    np.minimum.at(lo, inv, points)
    np.maximum.at(hi, inv, points)
    return np.concatenate([lo, hi - lo + 1], axis=1)


def status_text(plan) -> str:
    """One line for the overlay, e.g. ``"reached"`` or ``"blocked: rotate +15 deg"``."""
    status = str(getattr(plan, "status", ""))
    rotate = float(getattr(plan, "rotate_deg", 0.0) or 0.0)
    return f"{status}: rotate {rotate:+.0f} deg" if rotate else status


def draw_overlay(rgb: np.ndarray, road: np.ndarray, plan=None, obstacles: np.ndarray | None = None,
                 thick_steps: int = 5) -> np.ndarray:
    """The paper's result picture on a copy of ``rgb``; returns ``uint8`` ``(H, W, 3)`` RGB.

    Args:
        rgb: ``(H, W, 3)`` uint8 RGB image.
        road: ``(H, W)`` road mask, nonzero = road (the refined mask the plan used).
        plan: anything with ``destination`` (``(row, col)`` or None), ``path_px``
            (``(N, 2)`` float rows, cols; ``path_px[0]`` is the robot's position, not
            drawn, the rest are the steps), ``status`` and ``rotate_deg``
            (planning.apf.Plan); None draws road and obstacles only.
        obstacles: optional ``(H, W)`` int instance map; default: the non-road holes
            inside the road contour (:func:`obstacle_boxes`).
        thick_steps: how many steps from the robot are drawn thick (the paper's five).
    """
    out = validate_rgb(rgb).copy()
    h, w = out.shape[:2]
    road = _road(road, (h, w))
    line = max(1, round(min(h, w) / 240))                # 2 px at 640x480
    radius = max(3, round(min(h, w) / 96))               # 5 px at 640x480
    cv2.drawContours(out, road_contours(road), -1, GREEN, line, cv2.LINE_8)
    for x, y, bw, bh in obstacle_boxes(road, obstacles):
        cv2.rectangle(out, (int(x), int(y)), (int(x + bw - 1), int(y + bh - 1)), RED, line,
                      cv2.LINE_8)
    if plan is None:
        return out
    path = getattr(plan, "path_px", None)
    if path is not None and len(path) > 1:
        steps = np.asarray(path, np.float64)[1:]          # path_px[0] is the robot itself
        centres = np.rint(steps[:, ::-1]).astype(int)     # (col, row)
        for i in range(len(centres) - 1, -1, -1):         # thick first steps drawn on top
            thickness = 2 * line if i < thick_steps else 1
            cv2.circle(out, (int(centres[i, 0]), int(centres[i, 1])), radius, BLUE, thickness,
                       cv2.LINE_8)
    destination = getattr(plan, "destination", None)
    if destination is not None:
        row, col = (int(round(float(v))) for v in destination)
        cv2.circle(out, (col, row), radius + line, PINK, cv2.FILLED, cv2.LINE_8)
    text = status_text(plan)
    if text:
        scale = max(0.4, min(h, w) / 960)
        origin = (line * 4, line * 4 + round(22 * scale))
        cv2.putText(out, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, BLACK, line + 2,
                    cv2.LINE_AA)
        cv2.putText(out, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, WHITE, line,
                    cv2.LINE_AA)
    return out


def road_mask_image(road: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8: road white, the rest black (the paper's binary images)."""
    road = np.asarray(road)
    if road.ndim != 2:
        raise InputError(f"road mask must be 2-D, got shape {road.shape}")
    return np.repeat(np.where(road != 0, 255, 0).astype(np.uint8)[..., None], 3, axis=2)


def colorize(classes: np.ndarray, palette: np.ndarray = STAGE2_PALETTE) -> np.ndarray:
    """``(H, W)`` class ids → ``(H, W, 3)`` uint8 RGB with ``palette[id]``; 255 (ignore) black."""
    classes = np.asarray(classes)
    palette = np.asarray(palette, np.uint8)
    if classes.ndim != 2:
        raise InputError(f"class map must be 2-D, got shape {classes.shape}")
    valid = classes != 255
    if valid.any() and (classes[valid].min() < 0 or classes[valid].max() >= len(palette)):
        raise InputError(f"class ids outside the palette's {len(palette)} colours")
    lut = np.zeros((256, 3), np.uint8)
    lut[:len(palette)] = palette[:256]
    return lut[np.where(valid, classes, 255).astype(np.intp)]


def panel(images: list[np.ndarray], labels: list[str] | None = None, gap: int = 4) -> np.ndarray:
    """Images side by side (like the figure's columns), each scaled to the first's height.

    2-D images are shown as grey; ``labels`` are written in each column's top-left corner.
    """
    if not images:
        raise InputError("panel needs at least one image")
    if labels is not None and len(labels) != len(images):
        raise InputError(f"{len(labels)} labels for {len(images)} images")
    height = np.asarray(images[0]).shape[0]
    columns = []
    for k, image in enumerate(images):
        image = np.asarray(image, np.uint8)
        if image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=2)
        image = validate_rgb(image, f"panel image {k}")
        if image.shape[0] != height:
            width = max(1, round(image.shape[1] * height / image.shape[0]))
            image = cv2.resize(image, (width, height), interpolation=cv2.INTER_NEAREST)
        else:
            image = image.copy()
        if labels is not None and labels[k]:
            scale = max(0.4, height / 960)
            origin = (6, height - 8)
            cv2.putText(image, labels[k], origin, cv2.FONT_HERSHEY_SIMPLEX, scale, BLACK, 4,
                        cv2.LINE_AA)
            cv2.putText(image, labels[k], origin, cv2.FONT_HERSHEY_SIMPLEX, scale, WHITE, 1,
                        cv2.LINE_AA)
        columns.append(image)
        if k < len(images) - 1 and gap:
            columns.append(np.full((height, gap, 3), 255, np.uint8))
    return np.concatenate(columns, axis=1)


def save_png(path: str | Path, rgb: np.ndarray) -> Path:
    """Write an RGB (or 2-D grey) ``uint8`` image as PNG; creates parent folders."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise InputError(f"{path}: an image path must end in .png")
    image = np.asarray(rgb)
    if image.ndim == 3:
        image = cv2.cvtColor(validate_rgb(image), cv2.COLOR_RGB2BGR)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        written = cv2.imwrite(str(path), image)
    except (OSError, cv2.error) as e:
        raise InputError(f"{path}: could not write PNG: {e}".splitlines()[0]) from None
    if not written:
        raise InputError(f"{path}: could not write PNG")
    return path


class VideoWriter:
    """H.264 MP4 (yuv420p) from RGB frames, through ``imageio_ffmpeg.write_frames``.

    The first frame fixes the size; odd sizes are padded by one edge row/column so
    both sides are even, as yuv420p needs. Use as a context manager::

        with VideoWriter("out.mp4", fps=10) as video:
            video.write(rgb)
    """

    def __init__(self, path: str | Path, fps: float = 10.0) -> None:
        self.path = Path(path)
        self.fps = float(fps)
        self.frames = 0
        self._size: tuple[int, int] | None = None   # (height, width) of the input frames
        self._writer = None

    def write(self, rgb: np.ndarray) -> None:
        rgb = validate_rgb(np.asarray(rgb))
        if self._writer is None:
            import imageio_ffmpeg  # imported only when a video is written

            self._size = rgb.shape[:2]
            h, w = self._size
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = imageio_ffmpeg.write_frames(
                str(self.path), (w + w % 2, h + h % 2), fps=self.fps, codec="libx264",
                pix_fmt_in="rgb24", pix_fmt_out="yuv420p", macro_block_size=1,
                ffmpeg_log_level="error")
            self._writer.send(None)
        if rgb.shape[:2] != self._size:
            raise InputError(f"video frame {rgb.shape[:2]} differs from the first {self._size}")
        h, w = self._size
        if h % 2 or w % 2:
            rgb = np.pad(rgb, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
        self._writer.send(np.ascontiguousarray(rgb))
        self.frames += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
