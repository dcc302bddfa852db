#!/bin/bash
# Scores the ablation's rows (docs/results.md) with `smallobstacle eval --json` on the four
# simulated test splits, 300 frames each, torch on THREADS threads (default 1);
# writes runs/ablation/ROW-SPLIT.json and skips those already written. Rows:
#   shipped        the shipped model and config
#   whole-frame    --roi-crop none (stage 2 on the whole frame at 320x240, as the paper)
#   no-propagation --no-propagation (no Eq. 1 feature propagation at run time)
#   one-stage      --one-stage (stage 1's road alone; enclosed non-road = obstacle)
#   min-height     --obstacle-min-height-m 0.02 (obstacle pixels within 2 cm of the
#                  ground plane become road; beyond the paper)
#   abl-ref, abl-noblur, abl-depth, abl-s1flow, abl-s1noflow   the equal-budget training runs of
#                  docs/scripts/ablation-and-recipes.sh (runs/NAME/model.safetensors)
# ROWS="..." picks rows; SPLITS="..." picks splits.
set -e
source .venv/bin/activate
mkdir -p runs/ablation
for row in ${ROWS:-shipped whole-frame no-propagation one-stage min-height abl-ref abl-noblur abl-depth abl-s1flow abl-s1noflow}; do
  case $row in
    shipped)        args=() ;;
    whole-frame)    args=(--roi-crop none) ;;
    no-propagation) args=(--no-propagation) ;;
    one-stage)      args=(--one-stage) ;;
    min-height)     args=(--obstacle-min-height-m 0.02) ;;
    *)              args=(--model runs/$row/model.safetensors) ;;
  esac
  for split in ${SPLITS:-sim-indoor-test sim-outdoor-test sim-indoor-test-blur sim-outdoor-test-blur}; do
    out=runs/ablation/$row-$split.json
    [ -s $out ] && continue
    OMP_NUM_THREADS=${THREADS:-1} smallobstacle eval --data data/$split \
      --max-frames 300 --json "${args[@]}" 2>/dev/null | tail -1 > $out.$$.tmp
    [ -s $out ] || mv $out.$$.tmp $out; rm -f $out.$$.tmp
    echo "$row $split: $(python -c "import json,sys; r=json.load(open('$out')); print(r['odr'], r['nofp'], r['miou2'])")"
  done
done
