#!/bin/bash
# Issue 35, item 2: the flow network's flow beside the camera's motion (exact poses, and
# poses drifting as a wheel odometry: 1 % of the distance, 0.5 degrees per metre) on the
# test splits and their blurred twins (smallobstacle eval), then the table
# (docs/scripts/motion-flow-table.py). About 25 minutes on two cores; the closed loop
# with the motion flow is the last command (about 50 minutes).
set -e
source .venv/bin/activate
OUT=runs/motion-flow
mkdir -p "$OUT"
for split in sim-indoor-test sim-outdoor-test sim-indoor-test-blur sim-outdoor-test-blur; do
  [ -f "data/$split/meta.json" ] || smallobstacle generate --split "$split" --out "data/$split" --workers 2
  smallobstacle eval --data "data/$split" --flow-source network --json > "$OUT/$split-network.json"
  smallobstacle eval --data "data/$split" --flow-source motion --json > "$OUT/$split-motion.json"
  smallobstacle eval --data "data/$split" --flow-source motion --odometry-drift --json \
      > "$OUT/$split-drift.json"
done
python docs/scripts/motion-flow-table.py "$OUT"
if [ "$1" = "--closed-loop" ]; then
  smallobstacle simulate --scenario indoor,outdoor --episodes 100 --perception ours \
      --flow-source motion --backend onnxruntime --workers 2 --json --out runs/sim-motion
fi
