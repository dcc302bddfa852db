"""Sec. 3.4.1: the progressive scan (Eqs. 9-12), the reachable variant, the literal reference."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smallobstacle.planning import apf
from smallobstacle.planning.destination import (
    local_destination,
    road_breadth,
    road_intervals,
    robot_position,
)
from smallobstacle.planning.morphology import refine_road
from smallobstacle.planning.reference import (
    local_destination_reference,
    row_intervals_reference,
)
from smallobstacle.planning.samples import KINDS, road_mask

RULES = ("paper", "reachable")


@pytest.mark.parametrize("rule", RULES)
def test_all_road_gives_the_top_row_centre(rule):
    assert local_destination(np.ones((480, 640), np.uint8), rule=rule) == (0, 319)


@pytest.mark.parametrize("rule", RULES)
def test_all_obstacle_gives_no_destination(rule):
    assert local_destination(np.zeros((480, 640), np.uint8), rule=rule) is None


@pytest.mark.parametrize("rule", RULES)
def test_breadth_counts_pixels_and_t_is_alpha_w(rule):
    # T = 640 / 24 = 26.67: a 27-pixel strip is wide enough, a 26-pixel one is not
    road = np.zeros((480, 640), np.uint8)
    road[:, 307:334] = 1  # 27 px, cols 307..333
    assert local_destination(road, rule=rule) == (0, 320)
    road[:, 333] = 0  # 26 px
    assert local_destination(road, rule=rule) is None


@pytest.mark.parametrize("rule", RULES)
def test_destination_row_is_the_first_narrow_row_from_the_bottom_plus_one(rule):
    road = np.ones((480, 640), np.uint8)
    road[200, :] = 0
    road[200, 100:120] = 1  # a 20-px gap: too narrow, so the scan stops below it
    road[100, :] = 0         # higher rows do not matter any more
    assert local_destination(road, rule=rule) == (201, 319)


def test_widest_interval_wins_and_ties_go_left():
    road = np.ones((10, 100), np.uint8)
    road[0, :] = 0
    road[0, 10:40] = 1   # 30 px
    road[0, 60:90] = 1   # 30 px too: tie, the left one
    assert local_destination(road, alpha=0.1, rule="paper") == (0, 24)
    road[0, 59] = 1      # 31 px: now the right one
    assert local_destination(road, alpha=0.1, rule="paper") == (0, 74)


def unreachable_map() -> np.ndarray:
    """A short corridor ahead of the robot, and a long wide road beyond a wall on the left."""
    road = np.zeros((480, 640), np.uint8)
    road[300:, 280:360] = 1  # the robot's corridor, 80 px wide, ends at row 300
    road[50:, 20:120] = 1    # 100 px wide, all the way to row 50, but walled off
    return road


def test_paper_rule_picks_an_unreachable_destination_and_reachable_does_not():
    road = unreachable_map()
    assert local_destination(road, rule="paper") == (50, 69)       # beyond the wall
    assert local_destination(road, rule="reachable") == (300, 319)  # end of own corridor
    assert local_destination(road) == (300, 319)                    # reachable is the default
    for rule in RULES:
        assert local_destination_reference(road, rule=rule) == local_destination(road, rule=rule)


def test_reachable_uses_the_nearest_road_in_the_robot_row_when_robot_is_off_road():
    road = unreachable_map()
    road[:, 280:360] = 0
    road[400:, 500:560] = 1  # 60 px wide on the right, up to row 400
    # robot at col 320: the right patch (col 500, distance 180) beats the left (119, 201)
    assert local_destination(road) == (400, 529)
    assert local_destination(road, robot=(479, 200)) == (50, 69)
    road[-1, :] = 0
    assert local_destination(road) is None  # no road at all in the robot's row


def test_diagonal_contact_does_not_connect():
    road = np.zeros((100, 100), np.uint8)
    road[50:, 40:60] = 1
    road[:50, 60:80] = 1  # touches the corridor only corner to corner at (49, 60)-(50, 59)
    assert local_destination(road, alpha=0.1, rule="paper") == (0, 69)
    assert local_destination(road, alpha=0.1) == (50, 49)


def test_unknown_rule_and_robot_outside_the_image_are_rejected():
    with pytest.raises(ValueError, match="rule"):
        local_destination(np.ones((10, 10), np.uint8), rule="nearest")
    with pytest.raises(ValueError, match="outside"):
        local_destination(np.ones((10, 10), np.uint8), robot=(-1, 5))


def test_intervals_and_breadth_match_the_pixel_walk():
    rng = np.random.default_rng(3)
    road = (rng.random((40, 57)) > 0.4).astype(np.uint8)
    for row in road:
        assert [tuple(iv) for iv in road_intervals(row)] == row_intervals_reference(row.tolist())
    expected = [max((b - a + 1 for a, b in row_intervals_reference(row.tolist())), default=0)
                for row in road]
    np.testing.assert_array_equal(road_breadth(road), expected)


def random_map(h: int, w: int, seed: int, style: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if style == 0:  # pixel noise
        return (rng.random((h, w)) < rng.uniform(0.3, 1.0)).astype(np.uint8)
    road = np.ones((h, w), np.uint8) if style == 1 else np.zeros((h, w), np.uint8)
    for _ in range(rng.integers(1, 8)):  # rectangles of obstacle (style 1) or road (style 2)
        r0, c0 = rng.integers(0, h), rng.integers(0, w)
        road[r0:r0 + rng.integers(1, h + 1), c0:c0 + rng.integers(1, w + 1)] = style == 2
    return road


@settings(max_examples=400, deadline=None)
@given(h=st.integers(1, 40), w=st.integers(1, 60), seed=st.integers(0, 2**31),
       style=st.integers(0, 2), alpha=st.floats(0.01, 0.6), rule=st.sampled_from(RULES),
       robot_col=st.floats(0, 1))
def test_destination_equals_the_literal_reference_on_random_maps(h, w, seed, style, alpha, rule,
                                                                 robot_col):
    road = random_map(h, w, seed, style)
    robot = (h - 1, min(w - 1, int(robot_col * w)))
    assert local_destination(road, alpha, rule, robot) == \
        local_destination_reference(road, alpha, rule, robot)


@pytest.mark.parametrize("kind", KINDS)
def test_destination_equals_the_reference_on_realistic_masks(kind):
    road = refine_road(road_mask(kind, seed=1))
    for rule in RULES:
        assert local_destination(road, rule=rule) == local_destination_reference(road, rule=rule)


def test_robot_position_is_the_bottom_centre_pixel_for_every_planning_step():
    assert robot_position((480, 640)) == (479, 320) and robot_position((5, 7)) == (4, 3)
    assert apf.robot_position is robot_position  # one definition, re-exported by apf
    road = np.zeros((40, 60), np.uint8)
    road[:, 25:35] = 1  # a corridor under the robot at column 30 ...
    road[:, 0:20] = 1   # ... and a wider one the robot cannot reach
    assert local_destination(road, 1 / 24) == (0, 29)  # from (39, 30): its own corridor
    assert local_destination(road, 1 / 24, robot=(39, 5)) == (0, 9)  # tools may move it
