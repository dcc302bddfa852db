#!/bin/bash
# Issue 21's closed-loop comparison (docs/results.md "Closed-loop driving"): 100 fixed-seed
# episodes per scenario and perception mode (800 in all) with the shipped model, the
# defaults (obstacle memory with volumes, detour held until the plan is clear for 1 s
# more, spin-detour rule), onnxruntime, two worker processes (one thread each).
# Resumable: run it again and the finished episodes in runs/$NAME/episodes.jsonl are kept
# (--resume). About 3 h on two cores, so it spans sessions: a session that stops before
# the end copies runs/$NAME to docs/data/$NAME (SAVE=1 bash docs/scripts/closed-loop.sh)
# and commits it; a fresh checkout resumes from that copy. NAME=sim-v7 by default (the
# guard without its margin for a wedged robot, 2026-12-22); sim-v7 began as the 261
# episodes of sim-v6 that the new rule cannot change (docs/results.md, "sim-v7"); sim-v6
# (the detour's hold and the floor tracker's reset, 290 episodes) and sim-v5 (800, the
# run before them) are kept in docs/data. PERCEPTION=ours (a comma-separated list) runs
# those modes only: NAME=sim-blind PERCEPTION=ours EPISODES=50 is the check of the
# sensor's blind band rule (2026-12-25) against docs/data/sim-motion (the same flow,
# the rule before it); NAME=sim-look the same with the rule bounded by a stereo band's
# width and the guard's back-up to look (2026-12-25, later).
set -e
source .venv/bin/activate
NAME=${NAME:-sim-v7}
RUN=runs/$NAME
source docs/scripts/saved-run.sh && saved_run "$RUN" "docs/data/$NAME"
smallobstacle simulate --scenario indoor,outdoor --episodes "${EPISODES:-100}" \
  --perception "${PERCEPTION:-oracle,range,ours,fused}" --backend onnxruntime --workers "${WORKERS:-2}" \
  --json --out "$RUN" $R
