"""Sec. 3.3: Eqs. 7-8 and the closing / erosion / dilation chain, border rule included."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smallobstacle.config import PostprocessConfig, load_config, postprocess_config
from smallobstacle.planning.morphology import element_sizes, odd_size, refine_road
from smallobstacle.planning.reference import (
    refine_road_reference,
    refine_road_scipy,
    square_filter_reference,
)


@pytest.mark.parametrize("x, expected", [(0, 1), (1, 1), (2, 3), (6, 7), (7.5, 7), (10, 11),
                                         (10.99, 11), (9.99999998, 11), (3.75, 3)])
def test_odd_size_is_eq8(x, expected):
    assert odd_size(x) == expected


def test_element_sizes_at_640x480_are_7_11_7():
    assert element_sizes(640, 480) == (7, 11, 7)
    assert element_sizes(480, 640) == (7, 11, 7)  # min(w, h)


def test_element_sizes_from_the_decimal_yaml_coefficients_match_the_fractions():
    for name in ("paper", "compact"):
        assert element_sizes(640, 480, postprocess_config(load_config(name))) == (7, 11, 7)
    assert element_sizes(320, 240) == (3, 5, 3)


def test_refine_road_returns_uint8_zero_one_and_accepts_255_masks():
    rng = np.random.default_rng(1)
    road = (rng.random((48, 64)) > 0.1).astype(np.uint8)
    out = refine_road(road * 255)
    assert out.dtype == np.uint8 and out.shape == (48, 64)
    assert set(np.unique(out)) <= {0, 1}
    np.testing.assert_array_equal(out, refine_road(road.astype(bool)))


@settings(max_examples=150, deadline=None)
@given(h=st.integers(8, 70), w=st.integers(8, 90), density=st.floats(0.0, 0.6),
       seed=st.integers(0, 2**31), k=st.sampled_from([(1 / 80, 1 / 48, 1 / 64), (0.1, 0.2, 0.1),
                                                      (0.05, 0.1, 0.02)]))
def test_refine_road_equals_the_row_by_row_and_scipy_references(h, w, density, seed, k):
    road = (np.random.default_rng(seed).random((h, w)) >= density).astype(np.uint8)
    cfg = PostprocessConfig(*k)
    fast = refine_road(road, cfg)
    np.testing.assert_array_equal(fast, refine_road_reference(road, cfg))
    np.testing.assert_array_equal(fast, refine_road_scipy(road, cfg))


def test_refine_road_equals_the_references_at_full_resolution():
    rng = np.random.default_rng(7)
    road = (rng.random((480, 640)) > 0.05).astype(np.uint8)
    road[200:260, 100:180] = 0
    fast = refine_road(road)
    assert 0 < fast.mean() < 1
    np.testing.assert_array_equal(fast, refine_road_reference(road))
    np.testing.assert_array_equal(fast, refine_road_scipy(road))


def test_square_filter_reference_on_a_hand_built_image():
    image = np.zeros((5, 6), np.uint8)
    image[2, 3] = 1
    grown = square_filter_reference(image, 3, np.maximum)
    expected = np.zeros((5, 6), np.uint8)
    expected[1:4, 2:5] = 1
    np.testing.assert_array_equal(grown, expected)
    np.testing.assert_array_equal(square_filter_reference(grown, 3, np.minimum), image)
    edge = np.ones((4, 4), np.uint8)
    edge[0, 0] = 0  # replicated outwards: the corner's zero spreads only inwards
    expected = np.ones((4, 4), np.uint8)
    expected[:2, :2] = 0
    np.testing.assert_array_equal(square_filter_reference(edge, 3, np.minimum), expected)


def test_interior_obstacle_grows_by_half_the_difference_of_a2_and_a3():
    road = np.ones((480, 640), np.uint8)
    road[200:220, 300:320] = 0  # 20 x 20, larger than a1 = 7: kept
    out = refine_road(road)
    rows, cols = np.nonzero(out == 0)
    # erosion by 11 grows it by 5 per side, dilation by 7 shrinks it by 3: net +2
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (198, 221, 298, 321)
    assert (out == 0).sum() == 24 * 24


def test_closing_fills_an_interior_obstacle_smaller_than_a1():
    road = np.ones((480, 640), np.uint8)
    road[240:245, 320:325] = 0  # 5 x 5 < a1 = 7
    assert refine_road(road).all()


def test_border_creates_no_obstacle_road_touching_the_border_stays_road():
    assert refine_road(np.ones((480, 640), np.uint8)).all()
    road = np.zeros((480, 640), np.uint8)
    road[:, :100] = 1  # road along the left border
    out = refine_road(road)
    assert out[:, :98].all() and not out[:, 98:].any()  # only the inner edge moves, by 2
    assert out[:, 0].all() and out[0, :98].all() and out[-1, :98].all()


def test_border_removes_no_obstacle_touching_the_border():
    road = np.ones((480, 640), np.uint8)
    road[0:5, 0:5] = 0      # 5 x 5 in the corner: smaller than a1, yet cut by the border
    road[300:308, 636:] = 0  # 8 x 4 against the right border: continues outwards
    road[100:108, 300:304] = 0  # the same 8 x 4 inside: thinner than a1 = 7, closed
    out = refine_road(road)
    assert not out[0:7, 0:7].any() and out[7, 7:].all() and out[7:, 7].all()
    assert not out[298:310, 634:].any()
    assert out[297, 634:].all() and out[310, 634:].all() and out[298:310, 633].all()
    assert out[90:120, 290:320].all()
    assert (out == 0).sum() == 7 * 7 + 12 * 6
    assert not refine_road(np.zeros((480, 640), np.uint8)).any()
