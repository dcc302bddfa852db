"""Two-stage network (Sec. 3.1): ROI of Eq. 3, masking of Eq. 4, propagated skips (Fig. 4)."""

import numpy as np
import pytest
import torch

from smallobstacle.config import load_config
from smallobstacle.labels import OBSTACLE, OTHERS, ROAD
from smallobstacle.models.config import model_config
from smallobstacle.models.two_stage import (
    apply_roi,
    binary_road,
    class_map,
    roi_mask,
    stage2_classes,
)
from smallobstacle.segmenters.network import build_two_stage

FLOOR, WALL, OBJECTS = 0, 1, 5  # indoor scene classes


def scene_map() -> np.ndarray:
    """12 x 16: wall on top, a floor region with a box standing in it, a floor speck."""
    scene = np.full((12, 16), WALL, np.uint8)
    scene[5:, 2:14] = FLOOR            # the road
    scene[7:9, 6:9] = OBJECTS          # an obstacle enclosed by road
    scene[11, 2:4] = OBJECTS           # non-road touching the road's lower edge, not enclosed
    scene[1:3, 14:16] = FLOOR          # a second road component (all components are kept)
    return scene


def test_roi_fills_the_outer_contour_of_every_road_component():
    roi = roi_mask(scene_map(), [FLOOR])
    expected = np.zeros((12, 16), np.uint8)
    expected[5:, 2:14] = 1              # the enclosed obstacle is inside the ROI
    expected[11, 2:4] = 0               # the notch in the contour stays outside
    expected[1:3, 14:16] = 1
    np.testing.assert_array_equal(roi, expected)
    assert roi.dtype == np.uint8


def test_roi_is_empty_without_road():
    assert roi_mask(np.full((8, 8), WALL, np.uint8), [FLOOR]).sum() == 0


def test_masking_zeroes_exactly_the_outside_and_keeps_non_road_inside():
    scene = scene_map()
    roi = torch.from_numpy(roi_mask(scene, [FLOOR]))[None, None]
    rgb, depth = torch.randn(1, 3, 12, 16), torch.rand(1, 1, 12, 16) + 0.1
    m_rgb, m_depth = apply_roi(rgb, depth, roi)
    inside = roi.bool().expand(1, 3, 12, 16)
    assert (m_rgb[~inside] == 0).all() and (m_depth[~roi.bool()] == 0).all()
    torch.testing.assert_close(m_rgb[inside], rgb[inside], rtol=0, atol=0)
    torch.testing.assert_close(m_depth[roi.bool()], depth[roi.bool()], rtol=0, atol=0)
    # the obstacle inside the road contour is kept as it was
    torch.testing.assert_close(m_rgb[..., 7:9, 6:9], rgb[..., 7:9, 6:9], rtol=0, atol=0)


def test_stage2_is_others_outside_the_roi_and_the_road_image_is_binary():
    logits = np.zeros((3, 2, 3), np.float32)
    logits[ROAD, 0] = 1.0
    logits[OBSTACLE, 1, :2] = 1.0
    logits[OTHERS, 1, 2] = 1.0
    roi = np.array([[1, 1, 0], [1, 1, 1]], np.uint8)
    classes = stage2_classes(logits, roi)
    np.testing.assert_array_equal(classes, [[ROAD, ROAD, OTHERS], [OBSTACLE, OBSTACLE, OTHERS]])
    np.testing.assert_array_equal(binary_road(classes), [[1, 1, 0], [0, 0, 0]])


@pytest.mark.parametrize("shape", [(13, 24, 32), (3, 17, 5), (1, 4, 6), (2, 3, 8, 9)])
def test_class_map_is_numpy_s_argmax_over_the_class_axis_with_ties_to_the_first(shape):
    rng = np.random.default_rng(sum(shape))
    logits = rng.integers(-3, 4, shape).astype(np.float32)  # few values: many ties
    logits[..., 0, 0, :] = rng.standard_normal(shape[-1])
    classes = class_map(logits)
    assert classes.dtype == np.uint8 and classes.shape == shape[:-3] + shape[-2:]
    np.testing.assert_array_equal(classes, logits.argmax(-3))
    assert len(np.unique(classes)) == shape[-3]
    # equal logits everywhere: class 0, as argmax gives
    assert not class_map(np.zeros(shape, np.float32)).any()


@pytest.fixture(scope="module")
def net():
    cfg = load_config("compact")
    cfg["model"].update(width=96, height=72, depth_encoding="depth")  # (B, 1, H, W) inputs
    cfg["model"]["stage2"]["roi_crop"] = None
    torch.manual_seed(0)
    return build_two_stage(model_config(cfg))


def test_two_stage_output_shapes_at_a_size_not_divisible_by_32(net):
    rgb, depth = torch.randn(1, 3, 70, 100), torch.rand(1, 1, 70, 100)
    with torch.no_grad():
        out = net(rgb, depth)
        again = net(rgb, depth, prev_rgb=rgb, prev_features=out.features)
    assert out.stage1.shape == (1, 13, 70, 100) and out.stage2.shape == (1, 3, 70, 100)
    assert out.roi.shape == (1, 70, 100) and out.roi.dtype == np.uint8
    assert len(out.features) == 5 and out.photometric_error is None
    # the untrained flow is zero and S = 1: propagating a frame onto itself changes nothing
    assert again.photometric_error.item() == pytest.approx(0.0, abs=1e-6)
    torch.testing.assert_close(again.stage1, out.stage1, atol=1e-4, rtol=0)


def test_decoder_skips_come_from_the_previous_frame(net):
    rgb, depth = torch.randn(1, 3, 64, 96), torch.rand(1, 1, 64, 96)
    prev_rgb, prev_depth = torch.randn(1, 3, 64, 96), torch.rand(1, 1, 64, 96)
    with torch.no_grad():
        prev = net.encode1(prev_rgb, prev_depth)
        features = net.encode1(rgb, depth)
        skips, _ = net.propagate(rgb, prev_rgb, prev)
        mixed = net.decode1(features, skips, (64, 96))
        # features 0..3 of the previous frame, the deepest feature of the current one
        expected = net.stage1.decode([*prev[:4], features[4]], size=(64, 96),
                                     side_outputs=False)[0]
        own = net.decode1(features, None, (64, 96))
    torch.testing.assert_close(mixed, expected, atol=1e-4, rtol=0)
    assert (mixed - own).abs().max() > 1e-2
