"""The ablation's run-time switches (--one-stage, --no-propagation) and the training
recipe's choices (augment.obstacle_crop_p, augment.ramp)."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
from test_segmenter import frame, tiny_config

from smallobstacle import labels
from smallobstacle.commands._common import with_runtime_options
from smallobstacle.config import load_config
from smallobstacle.frame import InputError
from smallobstacle.models.config import model_config
from smallobstacle.models.flow import flow_config
from smallobstacle.roi import stage2_label
from smallobstacle.segmenters.network import NetworkSegmenter
from smallobstacle.training.augment import Augment


def _args(**kw) -> argparse.Namespace:
    return argparse.Namespace(**{"roi_crop": None, "one_stage": False, "no_propagation": False,
                                 "obstacle_min_height_m": None, **kw})


def test_runtime_options_set_their_keys_on_a_copy_and_bad_values_are_refused():
    cfg = load_config("compact")
    assert with_runtime_options(cfg, _args()) is cfg
    out = with_runtime_options(cfg, _args(one_stage=True, no_propagation=True,
                                          roi_crop="640x320"))
    assert out["model"]["stages"] == 1 and out["model"]["flow"]["propagate"] is False
    assert out["model"]["stage2"]["roi_crop"] == [320, 640]
    assert "stages" not in cfg["model"] and "propagate" not in cfg["model"]["flow"]
    assert model_config(out).stages == 1 and flow_config(model_config(out).flow).propagate is False
    bad = load_config("compact")
    bad["model"]["stages"] = 3
    with pytest.raises(InputError, match=r"model.stages 3: expected 1"):
        model_config(bad)
    with pytest.raises(InputError, match=r"model.flow.propagate: expected true or false"):
        flow_config({"propagate": "yes"})


def test_one_stage_is_stage_1s_road_with_enclosed_non_road_as_obstacle_and_no_stage_2():
    cfg = tiny_config()
    cfg["model"]["stages"] = 1
    seg = NetworkSegmenter(cfg)
    road_id = int(seg.net.road_class_ids[0])
    h, w = seg.size
    logits = np.zeros((1, seg.net.stage1.num_classes, h, w), np.float32)
    logits[0, 1] = 1.0  # wall everywhere...
    logits[0, road_id, h // 2:] = 2.0  # ...but road on the lower half
    logits[0, road_id, h // 2 + 8:h // 2 + 16, w // 2 - 4:w // 2 + 4] = 0.0  # a hole in it
    seg.backend.decode = lambda features, skips: logits

    def no_stage2(*a):
        raise AssertionError("stage 2 ran")

    seg.backend.segment2 = no_stage2
    r = seg.step(frame())  # 90 x 120 frame, network 72 x 96
    expected = stage2_label(np.isin(r.scene, seg.net.road_class_ids))
    np.testing.assert_array_equal(r.stage2, expected)
    assert (r.stage2 == labels.OBSTACLE).sum() == 100  # the 8x8 hole at 90/72 = 1.25 scale
    assert r.stage2[0, 0] == labels.OTHERS and r.stage2[-1, 0] == labels.ROAD
    np.testing.assert_array_equal(r.road, (r.stage2 == labels.ROAD).astype(np.uint8))


@pytest.mark.parametrize("propagate, expected", [(True, True), (False, False)])
def test_no_propagation_never_propagates(propagate, expected):
    cfg = tiny_config()
    cfg["model"]["flow"]["propagate"] = propagate
    seg = NetworkSegmenter(cfg)
    assert seg.step(frame(shift=0)).propagated is False
    r = seg.step(frame(shift=1))
    assert r.propagated is expected and (r.timings_ms["flow"] > 0) is expected


def _sample(size=(60, 80)) -> dict:
    rng = np.random.default_rng(1)
    label = np.full(size, labels.ROAD, np.uint8)
    label[50, 5] = labels.OBSTACLE  # one obstacle pixel near a corner
    return {"rgb": rng.integers(0, 255, (*size, 3), dtype=np.uint8), "label": label}


def test_obstacle_crops_keep_the_obstacle_in_view_and_uniform_crops_often_lose_it():
    kept = Augment(out_size=(30, 40), scale=(2.0, 2.0), flip_p=0, depth_dropout_p=0,
                   blur_p=0, brightness=0, contrast=0, saturation=0, obstacle_crop_p=1.0)
    uniform = Augment(**{**kept.__dict__, "obstacle_crop_p": 0.0})
    rng = np.random.default_rng(0)
    hits = [(kept(_sample(), rng)["label"] == labels.OBSTACLE).any() for _ in range(40)]
    assert all(hits)  # a 1-px obstacle at x2 covers 2x2 px, one of them always kept
    rng = np.random.default_rng(0)
    hits = [(uniform(_sample(), rng)["label"] == labels.OBSTACLE).any() for _ in range(40)]
    assert sum(hits) < 20  # a 40 x 30 crop of 160 x 120 rarely holds the corner
    with pytest.raises(InputError, match="augment.obstacle_crop_p"):
        Augment(obstacle_crop_p=1.5)


def test_ramp_grows_the_augmentations_linearly_over_its_fraction_of_the_budget():
    a = Augment(out_size=(30, 40), scale=(1.0, 1.4), blur_p=0.5, depth_dropout_p=0.5,
                brightness=0.2, ramp=0.5, obstacle_crop_p=0.3)
    start, middle = a.at(0.0), a.at(0.25)
    assert (start.blur_p, start.depth_dropout_p, start.brightness, start.flip_p) == (0, 0, 0, 0)
    assert start.scale == (1.0, 1.0)
    assert middle.blur_p == pytest.approx(0.25) and middle.scale == pytest.approx((1.0, 1.2))
    assert middle.obstacle_crop_p == 0.3 and middle.ramp == 0.0
    assert a.at(0.5) is a and a.at(1.0) is a and Augment().at(0.0) == Augment()
    rgb = _sample()["rgb"]
    out = start({"rgb": rgb[:30, :40]}, np.random.default_rng(0))["rgb"]
    np.testing.assert_array_equal(out, rgb[:30, :40])  # nothing changes at the start


def test_obstacle_pixels_on_the_flat_ground_become_road_and_the_box_stays():
    """One-stage (stage 1's road patched) on a rendered floor with a 25 cm box: stage 1
    leaves a hole at the box and another on the bare floor; with
    ``obstacle_min_height_m`` 0.02 the floor's hole is road, the box's stays obstacle."""
    from test_hha import HEIGHT_M, PITCH_DEG, K, render_floor_and_box

    from smallobstacle.frame import Frame

    depth, surface, _ = render_floor_and_box()
    frame = Frame(np.full((*depth.shape, 3), 128, np.uint8), depth, K,
                  camera_height_m=HEIGHT_M, camera_pitch_deg=PITCH_DEG)
    cfg = tiny_config()
    cfg["model"].update(stages=1, depth_encoding="hha")
    results = {}
    for height in (None, 0.02):
        cfg["model"]["obstacle_min_height_m"] = height
        seg = NetworkSegmenter(cfg)
        road_id = int(seg.net.road_class_ids[0])
        h, w = seg.size
        box = _resize(surface > 0, (h, w))
        floor_hole = np.zeros((h, w), bool)
        floor_hole[h - 12:h - 6, 8:20] = True
        logits = np.zeros((1, seg.net.stage1.num_classes, h, w), np.float32)
        logits[0, road_id] = np.where(box | floor_hole, -1.0, 1.0)
        logits[0, road_id, :h // 3] = -1.0  # wall above
        seg.backend.decode = lambda features, skips, lg=logits: lg
        results[height] = seg.step(frame).stage2
    on_box, on_floor = surface > 0, _resize(floor_hole, depth.shape)
    plain, checked = results[None], results[0.02]
    assert (plain[on_floor] == labels.OBSTACLE).mean() > 0.9  # the network's false obstacle
    assert (checked[on_floor] == labels.ROAD).all()  # flat: road
    assert (checked[on_box & (plain == labels.OBSTACLE)] == labels.OBSTACLE).mean() > 0.9
    args = _args(obstacle_min_height_m="0.03")
    assert with_runtime_options(load_config("compact"), args)["model"][
        "obstacle_min_height_m"] == 0.03
    with pytest.raises(InputError, match="--obstacle-min-height-m nan: expected metres"):
        with_runtime_options(load_config("compact"), _args(obstacle_min_height_m="nan"))


def _resize(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    import cv2

    return cv2.resize(mask.astype(np.uint8), (size[1], size[0]),
                      interpolation=cv2.INTER_NEAREST).astype(bool)
