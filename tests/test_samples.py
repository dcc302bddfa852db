"""samples.road_mask: deterministic, perspective-looking road masks of each kind."""

import numpy as np
import pytest

from smallobstacle.frame import InputError
from smallobstacle.planning.destination import local_destination, road_breadth
from smallobstacle.planning.morphology import refine_road
from smallobstacle.planning.samples import KINDS, road_mask


def test_kinds():
    assert KINDS == ("corridor", "scattered", "blocked", "sidewalk")


@pytest.mark.parametrize("kind", KINDS)
def test_masks_are_binary_uint8_and_deterministic(kind):
    a = road_mask(kind, seed=3)
    assert a.shape == (480, 640) and a.dtype == np.uint8
    assert set(np.unique(a)) == {0, 1}
    np.testing.assert_array_equal(a, road_mask(kind, seed=3))
    assert (a != road_mask(kind, seed=4)).mean() > 0.01
    assert road_mask(kind, 320, 240, seed=3).shape == (240, 320)


@pytest.mark.parametrize("kind", ["corridor", "scattered", "sidewalk"])
def test_road_narrows_towards_the_horizon_and_has_a_destination(kind):
    for seed in range(4):
        road = road_mask(kind, seed=seed)
        per_row = road.sum(axis=1)
        assert per_row[-1] > 1.5 * per_row[250] > 0  # perspective: wider near the robot
        assert road_breadth(road)[250] > 0
        assert road[:120].mean() < 0.01            # above the horizon: speckles only
        destination = local_destination(refine_road(road))
        assert destination is not None and 120 < destination[0] < 260


def test_scattered_has_more_obstacles_than_corridor():
    def holes(road):
        import cv2
        inside = np.zeros_like(road)
        inside[300:, 100:540] = 1
        n, _ = cv2.connectedComponents(((refine_road(road) == 0) & (inside == 1)).view(np.uint8))
        return n - 1

    assert sum(holes(road_mask("scattered", seed=s)) for s in range(4)) > \
        sum(holes(road_mask("corridor", seed=s)) for s in range(4)) + 8


def test_blocked_leaves_no_destination():
    for seed in range(6):
        road = refine_road(road_mask("blocked", seed=seed))
        assert local_destination(road) is None
        assert local_destination(road, rule="paper") is None
        assert road[:300].any()  # the road continues beyond the obstacle


def test_unknown_kind_and_tiny_size_are_input_errors():
    with pytest.raises(InputError, match="kind"):
        road_mask("motorway")
    with pytest.raises(InputError, match="small"):
        road_mask("corridor", 16, 16)
