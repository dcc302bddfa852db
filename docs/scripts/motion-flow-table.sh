#!/bin/bash
# Issue 35, item 2: the flow network's flow beside the camera's motion (exact poses, and
# poses drifting as a wheel odometry: 1 % of the distance, 0.5 degrees per metre) on the
# test splits and their blurred twins (smallobstacle eval), then the table
# (docs/scripts/motion-flow-table.py). About 25 minutes on two cores.
# --closed-loop runs only the closed loop with the motion flow instead (100 episodes per
# scenario, about an hour), resumable like closed-loop.sh: run it again and the finished
# episodes of runs/sim-motion are kept; SAVE=1 ... --closed-loop copies them to
# docs/data/sim-motion for a later session (a fresh checkout resumes from that copy).
set -e
source .venv/bin/activate
if [ "$1" = "--closed-loop" ]; then
  RUN=runs/sim-motion
  source docs/scripts/saved-run.sh && saved_run "$RUN" docs/data/sim-motion
  smallobstacle simulate --scenario indoor,outdoor --episodes 100 --perception ours \
      --flow-source motion --backend onnxruntime --workers 2 --json --out "$RUN" $R
  exit 0
fi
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
