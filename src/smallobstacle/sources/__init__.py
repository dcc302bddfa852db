"""Everything that yields :class:`~smallobstacle.frame.Frame` s.

``open_source(spec)`` turns a ``--source`` string into an iterator of frames:

* ``sim:indoor`` / ``sim:outdoor`` (optionally ``sim:indoor:SEED`` or
  ``sim:indoor:SEED:test``): a walk through a freshly built simulated world
  (:mod:`smallobstacle.sim`);
* a folder holding a ``smallobstacle-v1`` dataset (``meta.json``,
  docs/dataset-format.md), read by :mod:`smallobstacle.sources.smallobs`.

Ground truth, where the source has it, rides along in ``frame.extras``: ``label``
(stage 2, uint8), ``scene`` (stage 1), ``instance`` (uint16), ``flow`` and
``flow_valid`` (to the previous frame), ``path_mean`` ((N, 2) rows/cols).
"""

from __future__ import annotations

from collections.abc import Iterator
from itertools import islice
from pathlib import Path

import numpy as np

from smallobstacle.frame import Frame, InputError

DEFAULT_SIM_FRAMES = 30
SIM_FPS = 15.0


def sim_frames(scenario: str, seed: int = 0, split: str = "test",
               frames: int = DEFAULT_SIM_FRAMES) -> Iterator[Frame]:
    """A walk of ``frames`` frames through a simulated ``scenario`` world, GT in extras."""
    from smallobstacle.sim.world import World

    with World(scenario, seed, split) as world:
        rng = np.random.default_rng(seed)
        for k, (_, obs) in enumerate(world.walk(frames, rng, fps=SIM_FPS)):
            frame = obs.to_frame(timestamp=k / SIM_FPS, name=f"sim-{scenario}-{seed}/{k:06d}")
            frame.extras.update(label=obs.label, scene=obs.scene, instance=obs.instance,
                                flow=obs.flow, flow_valid=obs.flow_valid)
            yield frame


def dataset_frames(root: str | Path) -> Iterator[Frame]:
    """Every frame of a ``smallobstacle-v1`` dataset, in sequence order, GT in extras."""
    from smallobstacle.sources.smallobs import SmallObsDataset

    for sample in SmallObsDataset(root):
        frame = sample.frame  # named SEQUENCE/NNNNNN by the reader
        frame.extras.update(label=sample.label, scene=sample.scene,
                            instance=sample.obstacle_instances(), flow=sample.flow,
                            flow_valid=sample.flow_valid, path_mean=sample.path_mean,
                            sequence=sample.sequence)
        yield frame


def open_source(spec: str, limit: int | None = None) -> Iterator[Frame]:
    """Frames from a ``--source`` string (see the module docstring), at most ``limit``."""
    if spec.startswith("sim:"):
        parts = spec.split(":")[1:]
        if not 1 <= len(parts) <= 3 or not parts[0]:
            raise InputError(f"source {spec!r}: expected sim:SCENARIO[:SEED[:SPLIT]]")
        try:
            seed = int(parts[1]) if len(parts) > 1 else 0
        except ValueError:
            raise InputError(f"source {spec!r}: seed {parts[1]!r} is not an integer") from None
        split = parts[2] if len(parts) > 2 else "test"
        from smallobstacle.sim.scenes import SCENARIOS, SPLITS

        if parts[0] not in SCENARIOS or split not in SPLITS:
            raise InputError(f"source {spec!r}: expected a scenario in {', '.join(SCENARIOS)} "
                             f"and a split in {', '.join(SPLITS)}")
        frames = sim_frames(parts[0], seed, split, limit or DEFAULT_SIM_FRAMES)
    else:
        path = Path(spec)
        if not path.exists():
            raise InputError(f"source {spec!r}: no such file or folder (or use sim:indoor)")
        if not (path / "meta.json").is_file():
            raise InputError(f"source {spec!r}: not a smallobstacle-v1 dataset (no meta.json)")
        frames = dataset_frames(path)
    return islice(frames, limit)
