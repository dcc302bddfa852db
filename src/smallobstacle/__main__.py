"""``python -m smallobstacle``, e.g. under ``torchrun --nproc_per_node N -m smallobstacle``."""

import sys

from smallobstacle.cli import main

sys.exit(main())
