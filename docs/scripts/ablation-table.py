"""Prints docs/results.md's ablation table from runs/ablation/ROW-SPLIT.json, the
`smallobstacle eval --json` reports of docs/scripts/ablation-eval.sh (usage: python
docs/scripts/ablation-table.py ROW [ROW ...])."""

import json
import sys
from pathlib import Path

SPLITS = ("sim-indoor-test", "sim-outdoor-test", "sim-indoor-test-blur", "sim-outdoor-test-blur")


def cell(r: dict | None, key: str) -> str:
    if r is None:
        return "–"
    if key == "small":
        b = r["odr_headline_by_size"]["5-10cm"]
        return "–" if b["odr"] is None else f"{100 * b['odr']:.1f}"
    x = r[key]
    return "–" if x is None else (f"{x:.2f}" if key.startswith("nofp") else f"{100 * x:.1f}")


def main(rows: list[str]) -> None:
    print("| row | ODR in / out (%) | NOFP in / out | mIoU2 in / out (%) | 5–10 cm in / out (%) "
          "| ODR refined in / out (%) | blurred ODR in / out (%) |")
    print("|---|---|---|---|---|---|---|")
    for row in rows:
        rep = {}
        for split in SPLITS:
            path = Path("runs/ablation") / f"{row}-{split}.json"
            rep[split] = json.loads(path.read_text()) if path.is_file() else None
        i, o, bi, bo = (rep[s] for s in SPLITS)
        print(f"| {row} | {cell(i, 'odr')} / {cell(o, 'odr')} | {cell(i, 'nofp')} / "
              f"{cell(o, 'nofp')} | {cell(i, 'miou2')} / {cell(o, 'miou2')} | "
              f"{cell(i, 'small')} / {cell(o, 'small')} | {cell(i, 'odr_refined')} / "
              f"{cell(o, 'odr_refined')} | {cell(bi, 'odr')} / {cell(bo, 'odr')} |")


if __name__ == "__main__":
    main(sys.argv[1:])
