"""``smallobstacle`` with the obstacle memory's blind-band rule switched off (no pixel is the
sensor's blind band), for checking what the rule changed: ``python
docs/scripts/without-blind-band.py simulate --scenario outdoor --episodes 1 --seed 37
--perception ours --backend onnxruntime --out runs/norule-37``."""

import sys

import numpy as np

from smallobstacle.cli import main
from smallobstacle.planning import memory

if __name__ == "__main__":
    memory.unread_edges = lambda depth, obstacle, *_, **__: np.zeros(np.shape(obstacle), bool)
    sys.exit(main(sys.argv[1:]))
