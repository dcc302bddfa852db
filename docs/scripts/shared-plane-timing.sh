#!/usr/bin/env bash
# Shared plane before/after, in turns: run network/range (unmounted), eval fused (unmounted), 150 frames.
# Usage: git worktree add /tmp/old 8c81c56; git worktree add /tmp/plane_mine 8c81c56 &&
#   git -C /tmp/plane_mine apply "$PWD/docs/scripts/shared-plane-only.patch" (the shared plane alone);
#   the unmounted copy runs/spc/sim-indoor-test from docs/scripts/shared-plane-check.py.
# Prints one JSON line per command: round, code (old | new), command, segmenter, wall seconds, its --json.
cd "$(dirname "$0")/../.."
U=runs/spc/sim-indoor-test
for round in 1 2; do
 for code in /tmp/old/src /tmp/plane_mine/src; do
  tag=$([ $code = /tmp/old/src ] && echo old || echo new)
  for s in network range; do
   start=$(date +%s.%N)
   r=$(PYTHONPATH=$code .venv/bin/python -m smallobstacle run --source $U --segmenter $s --no-images --max-frames 150 --out /tmp/spt_${tag}_$s --json 2>/dev/null | tail -1)
   end=$(date +%s.%N)
   echo "{\"round\":$round,\"code\":\"$tag\",\"cmd\":\"run\",\"segmenter\":\"$s\",\"wall_s\":$(echo "$end - $start" | bc),\"result\":$r}"
   rm -rf /tmp/spt_${tag}_$s
  done
  r=$(PYTHONPATH=$code .venv/bin/python -m smallobstacle eval --data $U --segmenter fused --max-frames 150 --json 2>/dev/null | tail -1)
  echo "{\"round\":$round,\"code\":\"$tag\",\"cmd\":\"eval\",\"segmenter\":\"fused\",\"result\":$r}"
 done
done
