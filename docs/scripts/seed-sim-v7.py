"""How sim-v7 began (2026-12-22): the episodes of sim-v6 that the wedged-robot rule
(``Driver.guard`` without its margin once the robot has moved less than ``STUCK_M`` in
``STUCK_S``) cannot change, copied into runs/sim-v7; ``closed-loop.sh`` then runs the rest.

The rule changes nothing before it first fires, and it fires only after STUCK_S / dt
guarded steps (20 at 4 Hz) within STUCK_M of one place; an episode's trajectory (one pose
per step, the pose the guard is given) shows whether that happened. An episode is kept
when no stretch of 18 to 21 steps moved less than 0.16 m (a little wider than the rule,
for the rounding of the stored poses and a first frame without a guard) and no frame
failed to segment; every other episode is run again.

``python docs/scripts/seed-sim-v7.py [SIM_V6 [SIM_V7]]`` (default docs/data/sim-v6 and
runs/sim-v7): prints how many episodes were kept and which are to be run again.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
from pathlib import Path

SPANS, NEAR_M = (18, 19, 20, 21), 0.16


def may_fire(record: dict) -> bool:
    """Whether the rule may have fired in ``record`` (an ``episodes.jsonl`` line)."""
    t = record["trajectory"]
    if record.get("perception_failures", 0):
        return True
    return any(math.hypot(t[i][0] - t[i - n][0], t[i][1] - t[i - n][1]) < NEAR_M
               for n in SPANS for i in range(n, len(t)))


def main(before: str = "docs/data/sim-v6", after: str = "runs/sim-v7") -> None:
    src, dst = Path(before), Path(after)
    dst.mkdir(parents=True, exist_ok=True)
    for name in ("run.json", "config.yaml"):
        shutil.copy(src / name, dst / name)
    kept, again = [], []
    for line in (src / "episodes.jsonl").read_text().splitlines():
        record = json.loads(line)
        (again if may_fire(record) else kept).append((record, line))
    (dst / "episodes.jsonl").write_text("".join(line + "\n" for _, line in kept))
    print(f"kept {len(kept)}, to run again {len(again)}:")
    for r, _ in sorted(again, key=lambda x: (x[0]["scenario"], x[0]["perception"], x[0]["seed"])):
        print(f"  {r['scenario']} {r['perception']} seed {r['seed']} ({r['outcome']})")


if __name__ == "__main__":
    main(*sys.argv[1:3])
