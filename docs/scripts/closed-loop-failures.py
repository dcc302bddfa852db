"""Every episode of a closed-loop run that did not reach its goal, and how two runs differ.

``python docs/scripts/closed-loop-failures.py RUN [BEFORE]``: RUN and BEFORE are
``simulate --out`` folders (or their copies in docs/data) holding ``episodes.jsonl``.
Prints one line per failed episode of RUN (scenario, perception, seed, outcome, the
collision's kind and height, small-only), then, with BEFORE, the episodes of the seeds
both ran whose outcome changed. Only the seeds done by every scenario and mode of RUN
are counted, so a run still going reads as a fair partial table.
"""

from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path

from smallobstacle.commands.simulate import read_episodes


def episodes(folder: str) -> dict[tuple[str, str, int], dict]:
    return read_episodes(Path(folder) / "episodes.jsonl")


def complete_seeds(run: dict) -> set[int]:
    """The seeds every (scenario, perception) pair of ``run`` has finished."""
    by_pair = defaultdict(set)
    for scenario, perception, seed in run:
        by_pair[scenario, perception].add(seed)
    return set.intersection(*by_pair.values())


def describe(r: dict) -> str:
    hit = r.get("collision") or {}
    what = f"{r['outcome']}"
    if hit:
        what += f" ({hit.get('kind')}, {100 * float(hit.get('height_m') or 0):.1f} cm)"
    if r.get("stuck"):
        what += " stuck"
    return (f"{r['scenario']:8s}{r['perception']:8s}seed {r['seed']:3d}  {what}"
            f"{'  small-only' if r.get('small_only') else ''}")


def main(run_dir: str, before_dir: str | None = None) -> None:
    run = episodes(run_dir)
    seeds = complete_seeds(run)
    done = {k: r for k, r in run.items() if k[2] in seeds}
    print(f"{run_dir}: {len(run)} episodes, seeds done by every mode: {len(seeds)}")
    for key in sorted(done):
        if done[key]["outcome"] != "goal":
            print("  " + describe(done[key]))
    if before_dir is None:
        return
    before = episodes(before_dir)
    print(f"changed against {before_dir}:")
    for key in sorted(done):
        if key in before and before[key]["outcome"] != done[key]["outcome"]:
            print(f"  {describe(before[key])}  ->  {done[key]['outcome']}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
