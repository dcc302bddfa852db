"""The README's pictures from the outputs of docs/scripts/readme-pictures.sh.

``layout OUT``: the three real TUM frames of ../shared/realdata as two TUM folders
(``OUT/tum-office``, ``OUT/tum-fr2-desk``) for ``smallobstacle run --source tum:DIR``.
``compose OUT IMG``: ``IMG/demo-{indoor,outdoor}.jpg`` (a demo panel at half size),
``IMG/real-tum.jpg`` (the three run overlays side by side, 320 px high) and
``IMG/episode-{indoor,outdoor}-ours.jpg`` (four frames of each episode video, evenly
spaced, side by side at 320x240; OpenCV reads the H.264).
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import cv2
import numpy as np

REALDATA = Path(__file__).resolve().parents[3] / "shared" / "realdata"
DEMO_FRAME = 0  # the panel shown of each demo
T0 = 1305031102.175304  # a TUM-like timestamp


def layout(out: Path) -> None:
    folders = {"tum-office": [("rgb.png", "depth.png")],
               "tum-fr2-desk": [("rgb_1.png", "depth_1.png"), ("rgb_2.png", "depth_2.png")]}
    for name, frames in folders.items():
        root = out / name
        shutil.rmtree(root, ignore_errors=True)
        (root / "rgb").mkdir(parents=True)
        (root / "depth").mkdir()
        rgb_list, depth_list = ["# timestamp filename"], ["# timestamp filename"]
        for n, (colour, depth) in enumerate(frames):
            t = f"{T0 + n / 30:.6f}"
            shutil.copyfile(REALDATA / name / colour, root / "rgb" / f"{t}.png")
            shutil.copyfile(REALDATA / name / depth, root / "depth" / f"{t}.png")
            rgb_list.append(f"{t} rgb/{t}.png")
            depth_list.append(f"{t} depth/{t}.png")
        (root / "rgb.txt").write_text("\n".join(rgb_list) + "\n")
        (root / "depth.txt").write_text("\n".join(depth_list) + "\n")


def _height(image: np.ndarray, rows: int) -> np.ndarray:
    scale = rows / image.shape[0]
    return cv2.resize(image, (round(image.shape[1] * scale), rows), interpolation=cv2.INTER_AREA)


def _save(path: Path, bgr: np.ndarray) -> None:
    cv2.imwrite(str(path), bgr, [cv2.IMWRITE_JPEG_QUALITY, 85])
    print(path, bgr.shape[1], "x", bgr.shape[0])


def compose(out: Path, img: Path) -> None:
    for scenario in ("indoor", "outdoor"):
        panel = cv2.imread(str(out / f"demo-{scenario}" / f"frame_{DEMO_FRAME:06d}.png"))
        _save(img / f"demo-{scenario}.jpg", _height(panel, panel.shape[0] // 2))
    overlays = [cv2.imread(str(p)) for name in ("tum-office", "tum-fr2-desk")
                for p in sorted((out / f"run-{name}").glob("overlay_*.png"))]
    _save(img / "real-tum.jpg", np.hstack([_height(o, 320) for o in overlays]))
    for scenario in ("indoor", "outdoor"):
        frames = _video_frames(out / f"episode-{scenario}-ours.mp4")
        picks = np.linspace(0, len(frames) - 1, 4).round().astype(int)
        strip = np.hstack([cv2.resize(frames[k], (320, 240), interpolation=cv2.INTER_AREA)
                           for k in picks])
        _save(img / f"episode-{scenario}-ours.jpg", strip)


def _video_frames(path: Path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame)
    if not frames:
        raise SystemExit(f"{path}: no frames read")
    return frames


if __name__ == "__main__":
    if sys.argv[1] == "layout":
        layout(Path(sys.argv[2]))
    else:
        compose(Path(sys.argv[2]), Path(sys.argv[3]))
