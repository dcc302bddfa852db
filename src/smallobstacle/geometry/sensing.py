"""What a depth sensor's noise lets geometry trust: the range within which a height
above the ground plane can be told from the noise (the fused segmenter's confident
obstacles, the geometry labels, the costmap's drops, the simulated worlds' metadata)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def reliable_range_m(sigma: Callable[[np.ndarray], np.ndarray], min_height_m: float = 0.05,
                     max_range_m: float = 20.0, sigmas: float = 3.0) -> float:
    """The largest depth (metres, to 1 cm, up to ``max_range_m``) at which a sensor with
    axial noise ``sigma(z)`` (metres) keeps ``sigmas * sigma(z) <= min_height_m``
    (e.g. :meth:`smallobstacle.sim.sensor.DepthSensor.sigma`); 0 if nowhere."""
    z = np.arange(0.01, max_range_m + 1e-9, 0.01)
    ok = sigmas * np.asarray(sigma(z), np.float64) <= min_height_m
    if ok.all():
        return float(z[-1])
    first_bad = int(np.argmin(ok))
    return float(z[first_bad - 1]) if first_bad > 0 else 0.0
