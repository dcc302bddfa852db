#!/bin/bash
# The paper's stage-wise recipe (Sec. 4.1) with HHA in the depth branches, on two cores:
#   A  stage 2 alone on the true ROI (its obstacles), from ImageNet, one thread;
#   B  stage 1 alone (the road), on the shipped model's flow network, one thread;
#      A and B side by side on one shared cache, MIN minutes each (default 55);
#   C  the two joined (train --init-parts stage1=B,flow=B,stage2=A) and trained jointly
#      for FINE minutes (default 15) on two threads, stage 2 also on the predicted ROI.
# Every step resumes where it stopped (run the script again). Run from the repository root
# after `make test`; the data splits as in docs/training.md. Writes runs/hha-*.
set -e
source .venv/bin/activate
export MALLOC_MMAP_THRESHOLD_=4294967296 MALLOC_TRIM_THRESHOLD_=4294967296
M=src/smallobstacle/weights/compact.safetensors
D="--data data/sim-indoor-train data/sim-outdoor-train --val data/val-indoor data/val-outdoor"
HHA="model.depth_encoding=hha"
C="--config compact --cache runs/hha-cache --no-progress --json"
resume() { [ -d "runs/$1/checkpoint" ] && echo --resume; true; }
done_() { [ -f "runs/$1/summary.json" ]; }
mkdir -p runs
if ! done_ hha-stage2; then
  smallobstacle train $C $D --stage 2 --minutes "${MIN:-55}" --threads 1 --out runs/hha-stage2 \
    $(resume hha-stage2) --set $HHA train.predicted_roi_p=0 > runs/hha-stage2.log 2>&1 &
  A=$!
  # B starts once A has built the shared caches (the validation cache comes last)
  until [ -f runs/hha-cache/val/cache.json ] || ! kill -0 $A 2>/dev/null; do sleep 10; done
fi
if ! done_ hha-stage1; then
  smallobstacle train $C $D --stage 1 --minutes "${MIN:-55}" --threads 1 --out runs/hha-stage1 \
    $(resume hha-stage1) --init $M --init-parts flow --set $HHA > runs/hha-stage1.log 2>&1 &
fi
wait
done_ hha-stage1 && done_ hha-stage2
smallobstacle train $C $D --stage joint --minutes "${FINE:-15}" --threads 2 --out runs/hha-joint \
  $(resume hha-joint) \
  --init-parts stage1=runs/hha-stage1/model.safetensors,flow=runs/hha-stage1/model.safetensors,stage2=runs/hha-stage2/model.safetensors \
  --set $HHA train.lr_stage1=0.0003 train.lr_stage2=0.0002 train.warmup_steps=0 \
  > runs/hha-joint.log 2>&1
for s in indoor outdoor; do
  smallobstacle eval --data data/sim-$s-test --model runs/hha-joint/model.safetensors --json \
    > runs/hha-joint-eval-$s.json 2> /dev/null
done
