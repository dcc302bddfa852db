#!/bin/bash
# Issue 21's closed-loop comparison (docs/results.md "Closed-loop driving"): 100 fixed-seed
# episodes per scenario and perception mode (800 in all) with the shipped model, the
# defaults (obstacle memory with volumes, detour, spin-detour rule), onnxruntime, two
# worker processes (one thread each). Resumable: run it again and the finished episodes
# in runs/sim-v5/episodes.jsonl are kept (--resume). About 2 h 47 min on two cores.
set -e
source .venv/bin/activate
R=""; [ -f runs/sim-v5/run.json ] && R=--resume
smallobstacle simulate --scenario indoor,outdoor --episodes "${EPISODES:-100}" \
  --perception oracle,range,ours,fused --backend onnxruntime --workers "${WORKERS:-2}" \
  --json --out runs/sim-v5 $R
