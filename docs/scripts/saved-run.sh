# Sourced by closed-loop.sh and motion-flow-table.sh: a simulate run kept across sessions.
# saved_run RUN SAVED: with SAVE set, copy RUN's episodes to SAVED and exit; otherwise
# restore RUN from SAVED where RUN is missing, and set R to --resume where RUN holds a run.
saved_run() {
  local run=$1 saved=$2
  if [ -n "$SAVE" ]; then
    mkdir -p "$saved" && cp "$run"/{run.json,config.yaml,episodes.jsonl} "$saved"/
    echo "saved $(wc -l < "$saved/episodes.jsonl") episodes to $saved"; exit 0
  fi
  if [ ! -f "$run/run.json" ] && [ -f "$saved/run.json" ]; then
    mkdir -p "$run" && cp "$saved"/{run.json,config.yaml,episodes.jsonl} "$run"/
  fi
  R=""
  if [ -f "$run/run.json" ]; then R=--resume; fi
}
