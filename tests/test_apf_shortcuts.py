"""The planner's "free without testing" shortcuts never pass a step the collision test
would stop (with a ground model's per-row footprint, where they matter)."""

import math

import numpy as np

from smallobstacle.config import PlanningConfig
from smallobstacle.frame import CameraIntrinsics
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.planning.apf import (
    _collision_tests,
    _footprint,
    _repulsion,
    grown_half_sides,
    inflate_obstacles,
    obstacle_boundaries,
)

CFG = PlanningConfig()
GROUND = GroundModel(CameraIntrinsics(52.5, 52.5, 31.5, 23.5), 1.2, 15.0)  # 64 x 48 px


def test_box_free_and_clearance_only_pass_steps_that_are_free():
    rng = np.random.default_rng(3)
    shape, span = (48, 64), math.ceil(CFG.step_px) + 1
    footprint = _footprint(shape, CFG, GROUND, span)
    g_rows, g_cols = grown_half_sides(footprint.k_rows), grown_half_sides(footprint.k_cols)
    assert g_cols[47] == 9 and g_rows[47] == 7 and g_cols[20] == 4  # varies per row
    t = np.linspace(0.0, 1.0, 9)
    counts = {"box": 0, "clear": 0, "collides": 0}
    for _ in range(20):
        road = np.ones(shape, np.uint8)
        for r, c in rng.integers(0, (48, 64), (3, 2)):
            road[max(r - 2, 0):r + 3, max(c - 2, 0):c + 3] = 0
        inflated = inflate_obstacles(road, g_rows, g_cols)
        collides, box_free = _collision_tests(np.equal(road, 0).view(np.uint8),
                                              footprint.layout)
        repulsive = _repulsion(*obstacle_boundaries(road), 1.0)
        starts = rng.uniform(0, 1, (50, 2)) * (63, 47)
        for (col, row), angle in zip(starts, rng.uniform(0, 6.3, 50), strict=True):
            z = complex(col, row)
            z_next = z + CFG.step_px * complex(math.cos(angle), math.sin(angle))
            if not (0 <= z_next.imag <= 47 and 0 <= z_next.real <= 63) or not road[
                    round(z.imag), round(z.real)]:
                continue
            samples = z + (z_next - z) * t
            hit = collides(samples)
            pixels = np.rint(samples)
            np.testing.assert_array_equal(
                hit, inflated[pixels.imag.astype(int), pixels.real.astype(int)])
            counts["collides"] += bool(hit.any())
            if box_free(z, z_next):
                counts["box"] += 1
                assert not hit.any()
            if repulsive(z)[1] > footprint.reach2[int(z.imag)]:
                counts["clear"] += 1
                assert not hit.any()
    # Each outcome happens often enough for the assertions above to have been tested.
    assert min(counts.values()) >= 20, counts
