#!/bin/bash
# Issue 34, item 7 (c): `smallobstacle label` on the real Kinect frames of ../shared/realdata
# (TUM RGB-D; fr2 intrinsics for tum-fr2-desk), the overlays composed into
# docs/img/label-real-tum.jpg (README). Under a minute on two cores.
set -e
source .venv/bin/activate
OUT=runs/label-real
rm -rf "$OUT"; mkdir -p "$OUT"
python docs/scripts/readme-pictures.py layout "$OUT"
smallobstacle label --source "tum:$OUT/tum-office" --out "$OUT/labels-office" --json \
    > "$OUT/office.json"
smallobstacle label --source "tum:$OUT/tum-fr2-desk" --fx 520.9 --fy 521.0 --cx 325.1 \
    --cy 249.7 --out "$OUT/labels-desk" --json > "$OUT/desk.json"
python - "$OUT" <<'PY'
import sys
from pathlib import Path

import cv2
import numpy as np

out = Path(sys.argv[1])
tiles = [cv2.imread(str(next((out / f"labels-{n}" / "overlays").glob("*.png"))))
         for n in ("office", "desk")]
image = np.vstack(tiles)
image = cv2.resize(image, (image.shape[1] * 3 // 4, image.shape[0] * 3 // 4),
                   interpolation=cv2.INTER_AREA)
cv2.imwrite("docs/img/label-real-tum.jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])
PY
