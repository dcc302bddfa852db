#!/bin/bash
# Issue 34, item 7 (a) and (b): adapting where it can be judged (docs/adapt.md).
# (a) the shift world: adapt on its unlabelled recording (shift-adapt, 10 x 90 frames),
#     30 minutes, a 0.3 share of simulated train-world frames per batch, the starting
#     model kept where the labels are 255 (--keep 1, adapt's default); then eval on its
#     labelled split (shift-eval) beside the shipped model and the range baseline, and
#     the closed loop (simulate --world-split shift) with each.
# (b) the outdoor test world: adapt on unlabelled walks of sim-outdoor-test's world with
#     seeds disjoint from the split's (2301, 10 x 90 frames), 60 minutes; then eval on
#     sim-outdoor-test itself.
# About 3 h 25 min on two cores (the labelling apart: about 4-8 min per 900 frames).
set -e
source .venv/bin/activate
OUT=runs/adapt
mkdir -p "$OUT"
gen() { [ -f "$1/meta.json" ] || smallobstacle generate --out "$@" --workers 2 --json; }
gen data/shift-adapt --split shift-adapt
gen data/shift-eval --split shift-eval
gen data/mix-indoor --scenario indoor --world-split train --sequences 10 --frames 30 --seed 1101
smallobstacle adapt --source data/shift-adapt --out "$OUT/shift.safetensors" --minutes 30 \
    --mix data/mix-indoor:0.3 --threads 2 --json > "$OUT/adapt-shift.json"
for m in shipped range adapted; do
  case $m in
    shipped) args=() ;;
    range) args=(--segmenter range) ;;
    adapted) args=(--model "$OUT/shift.safetensors") ;;
  esac
  smallobstacle eval --data data/shift-eval "${args[@]}" --json > "$OUT/eval-shift-$m.json"
done
# the closed loop in the shift world, 50 fixed-seed episodes per mode (about 12 min each)
smallobstacle simulate --world-split shift --scenario indoor --episodes 50 --perception ours \
    --model "$OUT/shift.safetensors" --workers 2 --out "$OUT/sim-shift-adapted" --json \
    > "$OUT/sim-shift-adapted.json"
smallobstacle simulate --world-split shift --scenario indoor --episodes 50 \
    --perception ours,range --workers 2 --out "$OUT/sim-shift" --json > "$OUT/sim-shift.json"
gen data/sim-outdoor-test --split sim-outdoor-test
gen data/outdoor-adapt --scenario outdoor --world-split test --sequences 10 --frames 90 --seed 2301
gen data/mix-outdoor --scenario outdoor --world-split train --sequences 10 --frames 30 --seed 2101
# --keep 0: the documented run was made before --keep (adapt's default now)
smallobstacle adapt --source data/outdoor-adapt --out "$OUT/outdoor.safetensors" --minutes 60 \
    --mix data/mix-outdoor:0.3 --keep 0 --threads 2 --json > "$OUT/adapt-outdoor.json"
for m in shipped adapted; do
  args=(); [ $m = adapted ] && args=(--model "$OUT/outdoor.safetensors")
  smallobstacle eval --data data/sim-outdoor-test "${args[@]}" --json > "$OUT/eval-outdoor-$m.json"
done
# the same labels, 0.6 of every batch simulated, 30 minutes (docs/adapt.md, second run)
smallobstacle train --config "$OUT/outdoor.adapt/config.yaml" --stage joint \
    --data "$OUT/outdoor.adapt/train" --init src/smallobstacle/weights/compact.safetensors \
    --mix data/mix-outdoor:0.6 --minutes 30 --threads 2 --out "$OUT/outdoor-m06" --json
smallobstacle eval --data data/sim-outdoor-test --model "$OUT/outdoor-m06/model.safetensors" \
    --json > "$OUT/eval-outdoor-m06.json"
# the same with --keep 1: the shipped model's outputs kept where the labels are 255 and
# beyond the labelled road (losses.beyond_road). The third run of docs/adapt.md
# (outdoor-m06k1) was this command before commit 4e9d522, when --keep counted every 255;
# the fourth (outdoor-m06k1ff) is this command.
smallobstacle train --config "$OUT/outdoor.adapt/config.yaml" --stage joint \
    --data "$OUT/outdoor.adapt/train" --init src/smallobstacle/weights/compact.safetensors \
    --mix data/mix-outdoor:0.6 --keep 1 --minutes 30 --threads 2 \
    --cache "$OUT/outdoor.adapt/train-run/cache" --out "$OUT/outdoor-m06k1ff" --json
smallobstacle eval --data data/sim-outdoor-test --model "$OUT/outdoor-m06k1ff/model.safetensors" \
    --json > "$OUT/eval-outdoor-m06k1ff.json"
