"""The markdown table of docs/scripts/motion-flow-table.sh's evaluations (issue 35, item 2).

    python docs/scripts/motion-flow-table.py runs/motion-flow
"""

import json
import sys
from pathlib import Path

SPLITS = ("sim-indoor-test", "sim-outdoor-test", "sim-indoor-test-blur", "sim-outdoor-test-blur")
FLOWS = (("network", "flow network"), ("motion", "motion, exact poses"),
         ("drift", "motion, drifting odometry"))


def last_json(path: Path) -> dict:
    return json.loads(path.read_text().strip().splitlines()[-1])


def main(folder: Path) -> None:
    print("| split | flow | ODR | NOFP | mIoU2 | temporal consistency "
          "| frames by motion / network |")
    print("|---|---|---|---|---|---|---|")
    for split in SPLITS:
        for key, name in FLOWS:
            path = folder / f"{split}-{key}.json"
            if not path.is_file() or not path.read_text().strip():
                continue                                  # not run (yet)
            r = last_json(path)
            used = r["network"]["flow_sources"]
            print(f"| {split} | {name} | {100 * r['odr']:.1f} % | {r['nofp']:.2f} | "
                  f"{r['miou2']:.3f} | {r['temporal_consistency']:.3f} | "
                  f"{used.get('motion', 0)} / {used.get('network', 0)} |")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
