#!/bin/bash
# The README's and docs' pictures with the shipped model (docs/img): the demo's first
# panel indoors and outdoors (`smallobstacle demo`), the three real TUM frames
# (`smallobstacle run --source tum:DIR`, the mounting estimated from the depth; fr2
# intrinsics for tum-fr2-desk), and one closed-loop episode per scenario with the network
# (`smallobstacle simulate --video`: indoor seed 1, outdoor seed 0), four of its frames
# beside each MP4. About 10 minutes on two cores. Outputs first go to runs/pictures.
set -e
source .venv/bin/activate
OUT=runs/pictures IMG=docs/img
mkdir -p "$OUT"
for s in indoor outdoor; do
  smallobstacle demo --scenario "$s" --out "$OUT/demo-$s" --json > "$OUT/demo-$s.json"
done
python docs/scripts/readme-pictures.py layout "$OUT"
rm -rf "$OUT"/run-tum-*
smallobstacle run --source "tum:$OUT/tum-office" --out "$OUT/run-tum-office" --json > "$OUT/run-tum-office.json"
smallobstacle run --source "tum:$OUT/tum-fr2-desk" --fx 520.9 --fy 521.0 --cx 325.1 --cy 249.7 \
  --out "$OUT/run-tum-fr2-desk" --json > "$OUT/run-tum-fr2-desk.json"
smallobstacle simulate --scenario indoor --seed 1 --episodes 1 --perception ours --backend onnxruntime \
  --video "$OUT/episode-indoor-ours.mp4" --json > "$OUT/episode-indoor.json"
smallobstacle simulate --scenario outdoor --seed 0 --episodes 1 --perception ours --backend onnxruntime \
  --video "$OUT/episode-outdoor-ours.mp4" --json > "$OUT/episode-outdoor.json"
cp "$OUT"/episode-{indoor,outdoor}-ours.mp4 "$IMG"/
python docs/scripts/readme-pictures.py compose "$OUT" "$IMG"
