#!/bin/bash
# Lite0 (ImageNet) vs MobileNetV3-Large (random) as the compact stage-2 encoder: equal wall
# time (MIN minutes, default 20), both on the shipped model's stage 1 and flow net, trained
# side by side with one thread each, then evaluated on 90 frames of each test world.
# Run from the repository root after `make test` (or `make demo`); writes data/ and runs/.
# Results of 2026-12-17: docs/benchmarks.md.
set -e
source .venv/bin/activate
export MALLOC_MMAP_THRESHOLD_=4294967296 MALLOC_TRIM_THRESHOLD_=4294967296
gen() { smallobstacle generate --scenario "$1" --sequences "$2" --frames "$3" --seed "$4" \
          --world-split "$5" --out "data/$6" --workers 1; }
gen indoor 10 30 1101 train cmp-indoor-train;  gen outdoor 10 30 2101 train cmp-outdoor-train
gen indoor 4 6 3301 test val-indoor;           gen outdoor 4 6 3302 test val-outdoor
gen indoor 3 30 1201 test cmp-indoor-test;     gen outdoor 3 30 2201 test cmp-outdoor-test
mkdir -p runs
M=src/smallobstacle/weights/compact.safetensors
D="--data data/cmp-indoor-train data/cmp-outdoor-train --val data/val-indoor data/val-outdoor"
C="--config compact --stage 2 --init $M --init-parts stage1,flow --cache runs/cmp-cache
   --minutes ${MIN:-20} --threads 1 --json"
smallobstacle train $C $D --out runs/cmp-lite0 > runs/cmp-lite0.log 2>&1 &
A=$!
# the second run starts once the first has built the shared cache (it is training)
until grep -q -- "train --stage" runs/cmp-lite0.log 2>/dev/null || ! kill -0 $A 2>/dev/null; do
  sleep 5
done
smallobstacle train $C $D --out runs/cmp-mnv3 --set model.stage2.encoder=mobilenet_v3_large \
  model.stage2.backbone_weights=null train.lr_stage2=0.001 > runs/cmp-mnv3.log 2>&1 &
wait
for m in lite0 mnv3; do
  for s in indoor outdoor; do
    smallobstacle eval --data data/cmp-$s-test --model runs/cmp-$m/model.safetensors \
      --backend onnxruntime --json | tail -1 > runs/cmp-$m-eval-$s.json
  done
  smallobstacle bench model --model runs/cmp-$m/model.safetensors --backend onnxruntime \
    --json | tail -1 > runs/cmp-$m-bench.json
done
