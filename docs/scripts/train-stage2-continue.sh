#!/bin/bash
# Stage 2 trained further on its own from the shipped model (2026-12-22): stage 1 and the
# flow network stay as shipped (frozen), stage 2 sees the true ROI and, 30 % of the time,
# stage 1's predicted one (train.predicted_roi_p); lr 3e-4 cosine over the budget, no
# warm-up. Run from the repository root after `make test`, with the data splits of
# docs/training.md; resumes where it stopped (run it again). Writes runs/s2cont.
# Recorded run: the first 6 minutes on two threads beside evaluations, then stopped
# (SIGTERM: it checkpoints) and resumed on one thread (THREADS=1), 55 minutes in all.
set -e
source .venv/bin/activate
export MALLOC_MMAP_THRESHOLD_=4294967296 MALLOC_TRIM_THRESHOLD_=4294967296
R=""; [ -d runs/s2cont/checkpoint ] && R=--resume
smallobstacle train --config compact --cache runs/hha-cache --no-progress --json \
  --data data/sim-indoor-train data/sim-outdoor-train --val data/val-indoor data/val-outdoor \
  --stage 2 --minutes "${MIN:-55}" --threads "${THREADS:-1}" --out runs/s2cont $R \
  --init src/smallobstacle/weights/compact.safetensors \
  --set train.lr_stage2=0.0003 train.warmup_steps=0
