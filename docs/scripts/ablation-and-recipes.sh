#!/bin/bash
# The equal-budget training runs of docs/results.md (the ablation) and docs/benchmarks.md
# (the training recipes compared), 2026-12-22. Every run trains stage 2 alone for the same
# budget (MIN minutes, default 15, on THREADS threads, default 1) from the ImageNet
# EfficientNet-Lite0 of the PyPI package, on the shipped stage 1 and flow network (frozen),
# both simulated training splits, validated on the 48 validation frames; one setting
# differs per run. The training recipes (docs/benchmarks.md), each against the compact
# config as it is:
#   rec-ref       the compact config as it is (HHA, all augmentations from the start,
#                 30 % predicted ROI, lr 5e-4)
#   rec-ramp      augment.ramp=0.5 (augmentations grow over the first half of the budget)
#   rec-obstcrop  augment.obstacle_crop_p=0.5 (half the crops keep an obstacle in view)
#   rec-lr        train.lr_stage2=0.001 (twice the compact config's)
#   rec-trueroi   train.predicted_roi_p=0 (the true ROI only: stage 1 does not run)
# The ablation (docs/results.md), ABL_MIN minutes each (default 30: at 15 no recipe has
# learnt obstacles yet), all with one recipe ($RECIPE: twice the learning rate, the fastest above):
#   abl-ref       the chosen recipe
#   abl-noblur    augment.blur_p=0 (no Eqs. 5-6 motion blur)
#   abl-depth     model.depth_encoding=depth (raw depth, the paper's input); stage 1 and
#                 flow from the depth model shipped until 2026-12-21 (commit d94f7d6),
#                 since stage 1's depth branch reads the same encoding
# and the flow half of the ablation, stage 1 trained (from scratch, as the shipped stage 1
# was) on the shipped flow network and stage 2 (frozen), ABL_MIN minutes each:
#   abl-s1flow    stage 1 with the previous frame's features propagated by Eq. 1 (as shipped)
#   abl-s1noflow  model.flow.propagate=false: stage 1 on its own frame's features only
# Run from the repository root after `make test`, with the data splits of
# docs/training.md. Resumable: run it again and each unfinished run continues from its
# checkpoint; finished runs (summary.json) are skipped. Writes runs/<name>.
set -e
source .venv/bin/activate
export MALLOC_MMAP_THRESHOLD_=4294967296 MALLOC_TRIM_THRESHOLD_=4294967296
SHIPPED=src/smallobstacle/weights/compact.safetensors
DEPTH_MODEL=runs/depth-model.safetensors
[ -f $DEPTH_MODEL ] || git show d94f7d6:$SHIPPED > $DEPTH_MODEL
run() {  # name init-model [--set values...]; abl-* runs train ABL_MIN minutes (30);
  # STAGE (default 2) and PARTS (the parts taken from init-model, default stage1,flow)
  local name=$1 init=$2; shift 2
  local minutes=${MIN:-15}; [[ $name == abl-* ]] && minutes=${ABL_MIN:-30}
  [ -f runs/$name/summary.json ] && return 0
  local R=""; [ -d runs/$name/checkpoint ] && R=--resume
  smallobstacle train --config compact --cache runs/hha-cache --no-progress --json \
    --data data/sim-indoor-train data/sim-outdoor-train --val data/val-indoor data/val-outdoor \
    --stage "${STAGE:-2}" --minutes "$minutes" --threads "${THREADS:-1}" --out runs/$name $R \
    --init $init --init-parts "${PARTS:-stage1,flow}" --set train.checkpoint_minutes=3 "$@"
}
# the ablation's recipe: the fastest of the recipes above at 15 min (lr 1e-3)
RECIPE=${RECIPE:-"train.lr_stage2=0.001"}
for name in ${RUNS:-rec-ref rec-ramp rec-obstcrop rec-lr rec-trueroi abl-ref abl-noblur abl-depth abl-s1flow abl-s1noflow}; do
  case $name in
    rec-ref)      run $name $SHIPPED ;;
    rec-ramp)     run $name $SHIPPED augment.ramp=0.5 ;;
    rec-obstcrop) run $name $SHIPPED augment.obstacle_crop_p=0.5 ;;
    rec-lr)       run $name $SHIPPED train.lr_stage2=0.001 ;;
    rec-trueroi)  run $name $SHIPPED train.predicted_roi_p=0 ;;
    abl-ref)      run $name $SHIPPED $RECIPE ;;
    abl-noblur)   run $name $SHIPPED $RECIPE augment.blur_p=0 ;;
    abl-depth)    run $name $DEPTH_MODEL $RECIPE model.depth_encoding=depth ;;
    abl-s1flow)   STAGE=1 PARTS=flow,stage2 run $name $SHIPPED ;;
    abl-s1noflow) STAGE=1 PARTS=flow,stage2 run $name $SHIPPED model.flow.propagate=false ;;
  esac
done
