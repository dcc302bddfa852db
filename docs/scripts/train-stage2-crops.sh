#!/bin/bash
# Stage 2 trained further on the ROI cut-outs it runs on (train.stage2_crops, 2026-12-22):
# from the shipped model (--init), stage 1 and the flow network frozen, stage 2 on the
# true ROI's box cut from the full 640x480 frame at model.stage2.roi_crop (480x240), lr
# 6e-4 cosine (twice stage 2 continued's, as the recipe comparison in docs/benchmarks.md
# found twice the rate learns faster), no warm-up, half the crops keeping an obstacle in
# view (the other recipe that helped) and no motion blur (the ablation: without it stage 2
# learnt faster and lost nothing on the blurred test splits) ($RECIPE). Run
# from the repository root after `make test`, with the data splits of docs/training.md;
# the first run builds the crop caches (runs/hha-cache/crops, runs/hha-cache/val/crops,
# about 2.5 GB); resumes where it stopped (run it again). Writes runs/s2crops.
set -e
source .venv/bin/activate
export MALLOC_MMAP_THRESHOLD_=4294967296 MALLOC_TRIM_THRESHOLD_=4294967296
R=""; [ -d runs/s2crops/checkpoint ] && R=--resume
RECIPE=${RECIPE:-"augment.obstacle_crop_p=0.5 augment.blur_p=0"}
smallobstacle train --config compact --cache runs/hha-cache --no-progress --json \
  --data data/sim-indoor-train data/sim-outdoor-train --val data/val-indoor data/val-outdoor \
  --stage 2 --minutes "${MIN:-60}" --threads "${THREADS:-2}" --out runs/s2crops $R \
  --init src/smallobstacle/weights/compact.safetensors \
  --set train.stage2_crops=true train.lr_stage2=0.0006 train.warmup_steps=0 $RECIPE
