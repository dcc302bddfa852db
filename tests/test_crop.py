"""Stage 2 on the ROI's box cut from the full frame (crop.py) and pasted back."""

import cv2
import numpy as np
import pytest
import torch
from tinyconfig import tiny_config

from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.models.config import model_config
from smallobstacle.models.crop import OTHERS, crop_box, crop_intrinsics, cut, paste
from smallobstacle.models.preprocess import IMAGENET_MEAN, IMAGENET_STD
from smallobstacle.segmenters.network import NetworkSegmenter, build_two_stage


def test_the_box_is_the_rois_widened_to_the_crops_aspect_inside_the_frame():
    roi = np.zeros((480, 640), np.uint8)
    roi[300:400, 200:300] = 1                     # 100 x 100, crop aspect 2:1
    assert crop_box(roi, (64, 128)) == (300, 150, 100, 200)
    roi[:] = 0
    roi[200:480, 0:640] = 1                       # wider than 2:1: taller box, kept inside
    assert crop_box(roi, (64, 128)) == (160, 0, 320, 640)
    roi[:] = 0
    roi[0:480, 600:640] = 1                       # at the right edge: shifted inside
    assert crop_box(roi, (64, 128)) == (0, 0, 480, 640)
    assert crop_box(np.zeros((10, 10), np.uint8), (4, 4)) is None


def test_cut_and_paste_back_is_exact_at_one_to_one_and_at_integer_zoom():
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 3, (480, 640)).astype(np.uint8)
    box = (200, 100, 120, 240)
    for size in ((120, 240), (240, 480)):         # 1:1 and 2x magnified
        back = paste(cut(labels, box, size), box, labels.shape)
        top, left, bh, bw = box
        np.testing.assert_array_equal(back[top:top + bh, left:left + bw],
                                      labels[top:top + bh, left:left + bw])
        outside = np.ones(labels.shape, bool)
        outside[top:top + bh, left:left + bw] = False
        assert (back[outside] == OTHERS).all()


def test_the_cut_outs_intrinsics_project_the_same_rays():
    k = CameraIntrinsics(525.0, 525.0, 319.5, 239.5)
    box, size = (200, 100, 120, 240), (240, 480)
    kc = crop_intrinsics(k, box, size)
    # a pixel centre of the frame and its place in the cut-out see the same ray
    u, v = 160.0, 250.0
    uc, vc = (u - 100 + 0.5) * 2 - 0.5, (v - 200 + 0.5) * 2 - 0.5
    assert (u - k.cx) / k.fx == pytest.approx((uc - kc.cx) / kc.fx)
    assert (v - k.cy) / k.fy == pytest.approx((vc - kc.cy) / kc.fy)


def _crop_config(crop):
    cfg = tiny_config()
    cfg["model"]["stage2"]["roi_crop"] = crop
    return cfg


def test_the_segmenter_pastes_back_what_an_identity_stage_2_returns(monkeypatch):
    """A stage 2 that returns its input's labels (encoded in the red channel) gives the
    frame's labels back exactly inside the box."""
    torch.manual_seed(0)
    cfg = _crop_config([64, 128])
    seg = NetworkSegmenter(cfg, net=build_two_stage(model_config(cfg)))
    h, w = 128, 256
    rng = np.random.default_rng(1)
    labels = rng.integers(0, 2, (h, w)).astype(np.uint8)  # road / obstacle
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[..., 0] = labels * 200
    roi = np.zeros((h, w), np.uint8)
    roi[64:128, 64:192] = 1                       # a 64 x 128 box: 1:1 with the crop

    def identity(rgb_t, depth_t, roi_c):
        red = (rgb_t[0, 0] * IMAGENET_STD[0] + IMAGENET_MEAN[0]) * 255
        cls = (red.numpy() > 100).astype(np.int64)
        logits = np.zeros((1, 3, *cls.shape), np.float32)
        np.put_along_axis(logits[0], cls[None], 1.0, axis=0)
        return logits

    monkeypatch.setattr(seg.backend, "segment2", identity)
    frame = Frame(rgb, np.full((h, w), 2.0, np.float32), CameraIntrinsics.default(w, h))
    out = seg._segment2_crop(frame, roi, None)
    np.testing.assert_array_equal(out[64:128, 64:192], labels[64:128, 64:192])
    assert (out[:64] == OTHERS).all() and (out[:, :64] == OTHERS).all()


def test_a_crop_config_runs_on_torch_and_onnxruntime_alike():
    torch.manual_seed(0)
    cfg = _crop_config([64, 96])
    net = build_two_stage(model_config(cfg))
    h, w = 120, 160
    rgb = np.random.default_rng(2).integers(0, 256, (h, w, 3), dtype=np.uint8)
    frame = Frame(rgb, np.full((h, w), 2.0, np.float32), CameraIntrinsics.default(w, h))
    a = NetworkSegmenter(cfg, net=net).step(frame)
    b = NetworkSegmenter(cfg, net=net, backend="onnxruntime").step(frame)
    assert a.stage2.shape == (h, w)
    assert (a.stage2 == b.stage2).mean() > 0.99


@pytest.mark.parametrize("crop, message", [
    ([64], "expected null or [height, width] pixels"),
    ([16, 64], "model.stage2.roi_crop: expected an integer >= 32"),
])
def test_roi_crop_is_checked(crop, message):
    with pytest.raises(InputError, match=message.replace("[", r"\[").replace("]", r"\]")):
        model_config(_crop_config(crop))
    cfg = tiny_config()
    cfg["model"]["stage1"]["roi_crop"] = [64, 64]
    with pytest.raises(InputError, match="model.stage1.roi_crop: only stage 2 runs on the ROI"):
        model_config(cfg)


def test_cut_uses_nearest_for_masks_and_linear_for_colour():
    image = np.zeros((4, 4), np.uint8)
    image[:, 2:] = 1
    assert set(np.unique(cut(image, (0, 0, 4, 4), (8, 8)))) == {0, 1}
    colour = cut(np.repeat(image[..., None] * 200, 3, 2), (0, 0, 4, 4), (8, 8),
                 cv2.INTER_LINEAR)
    assert len(np.unique(colour)) > 2


def test_roi_crop_flag_sets_the_budget_or_the_whole_frame_and_refuses_other_text():
    from smallobstacle.commands._common import parse_size, with_roi_crop
    from smallobstacle.config import load_config
    from smallobstacle.frame import InputError

    cfg = load_config("compact")
    assert parse_size("480x240") == (240, 480) and parse_size("480") is None
    assert with_roi_crop(cfg, "640X320")["model"]["stage2"]["roi_crop"] == [320, 640]
    assert with_roi_crop(cfg, "none")["model"]["stage2"]["roi_crop"] is None
    assert cfg["model"]["stage2"]["roi_crop"] == [240, 480]  # the config itself untouched
    assert with_roi_crop(cfg, None) is cfg
    with pytest.raises(InputError, match=r"--roi-crop 480: expected WIDTHxHEIGHT"):
        with_roi_crop(cfg, "480")
