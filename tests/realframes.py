"""The three real TUM frames of ../shared/realdata, and a TUM folder made of them
(helpers for the stream and end-to-end tests; not a test module)."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from smallobstacle.frame import CameraIntrinsics

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
TUM_DEFAULT = CameraIntrinsics(525.0, 525.0, 319.5, 239.5)
FR2 = CameraIntrinsics(520.9, 521.0, 325.1, 249.7)
# (colour file, depth file) of the three frames, in stream order.
FRAMES = (("tum-office/rgb.png", "tum-office/depth.png"),
          ("tum-fr2-desk/rgb_1.png", "tum-fr2-desk/depth_1.png"),
          ("tum-fr2-desk/rgb_2.png", "tum-fr2-desk/depth_2.png"))
T0 = 1305031102.175304  # a TUM-like timestamp


def real_files() -> list[tuple[Path, Path]]:
    files = [(REALDATA / c, REALDATA / d) for c, d in FRAMES]
    if not all(c.is_file() and d.is_file() for c, d in files):
        pytest.skip(f"{REALDATA} not available")
    return files


def real_frame(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Frame ``k``: ``(rgb (480, 640, 3) uint8, depth (480, 640) uint16 in 1/5000 m)``."""
    colour, depth = real_files()[k]
    rgb = cv2.cvtColor(cv2.imread(str(colour), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return rgb, cv2.imread(str(depth), cv2.IMREAD_UNCHANGED)


def tum_folder(root: Path, depth_offsets_s=(0.004, -0.011, 0.015), period_s: float = 1 / 30,
               frames=(0, 1, 2)) -> Path:
    """Lay out real frames as a TUM RGB-D folder (rgb.txt, depth.txt with '#' headers,
    rgb/ and depth/ named by timestamp, depth a little off the colour times)."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rgb_lines = ["# color images", "# file: 'rgbd_dataset_smallobstacle.bag'",
                 "# timestamp filename"]
    depth_lines = ["# depth maps", "# file: 'rgbd_dataset_smallobstacle.bag'",
                   "# timestamp filename"]
    for n, k in enumerate(frames):
        colour, depth = real_files()[k]
        tc = T0 + n * period_s
        td = tc + depth_offsets_s[n % len(depth_offsets_s)]
        shutil.copyfile(colour, root / "rgb" / f"{tc:.6f}.png")
        shutil.copyfile(depth, root / "depth" / f"{td:.6f}.png")
        rgb_lines.append(f"{tc:.6f} rgb/{tc:.6f}.png")
        depth_lines.append(f"{td:.6f} depth/{td:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    return root
