"""Training augmentations: Eqs. 5-6 motion blur, colour jitter, real-sensor depth dropout,
scale-crop and flip of (previous, current) pairs with their flow, and Augment."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from smallobstacle.config import config_section
from smallobstacle.frame import InputError
from smallobstacle.training.augment import (
    Augment,
    colour_jitter,
    depth_dropout,
    depth_hole_stats,
    hflip,
    motion_blur,
    motion_blur_psf,
    random_hflip,
    random_motion_blur,
    random_scale_crop,
    scale_crop,
)

REALDATA = Path("/work/shared/realdata")
ANGLES = (0, 30, 45, 90, -60, 180)


def support_axis_deg(psf: np.ndarray) -> float:
    """Angle (deg, counter-clockwise from +x as seen, mod 180) of the principal axis of
    the kernel's nonzero support, unweighted."""
    r = psf.shape[0] // 2
    rows, cols = np.nonzero(psf)
    pts = np.stack([cols - r, -(rows - r)]).astype(float)  # (x, up)
    evals, evecs = np.linalg.eigh(np.cov(pts))
    x, y = evecs[:, np.argmax(evals)]
    return math.degrees(math.atan2(y, x)) % 180


def angle_error(a: float, b: float) -> float:
    return abs((a - b + 90) % 180 - 90)


def texture(h=48, w=64, seed=0) -> np.ndarray:
    """Smooth random RGB (uint8), so bilinear resampling errors stay small."""
    g = np.random.default_rng(seed).random((h // 8 + 1, w // 8 + 1, 3)).astype(np.float32)
    return (cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC).clip(0, 1) * 255).astype(
        np.uint8)


def full_sample(h=48, w=64, seed=0) -> dict:
    rng = np.random.default_rng(seed)
    return {"rgb": texture(h, w, seed), "rgb_prev": texture(h, w, seed + 1),
            "depth": rng.uniform(0.5, 6, (h, w)).astype(np.float32),
            "depth_prev": rng.uniform(0.5, 6, (h, w)).astype(np.float32),
            "label": rng.choice(np.array([0, 1, 2, 255], np.uint8), (h, w)),
            "scene": rng.choice(np.array([0, 3, 5, 255], np.uint8), (h, w)),
            "flow": rng.uniform(-2, 2, (h, w, 2)).astype(np.float32),
            "flow_valid": rng.random((h, w)) > 0.2}


def copies(sample: dict) -> dict:
    return {k: v.copy() for k, v in sample.items()}


def assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


# --- Eq. 6: the PSF -------------------------------------------------------------------


@pytest.mark.parametrize("length", [3, 5, 7])
@pytest.mark.parametrize("angle", ANGLES + (10, 75, -135))
def test_psf_is_square_of_side_L_float32_summing_to_1(length, angle):
    psf = motion_blur_psf(length, angle)
    assert psf.shape == (length, length) and psf.dtype == np.float32
    assert abs(psf.sum(dtype=np.float64) - 1) < 1e-7
    assert (psf >= 0).all()
    np.testing.assert_allclose(psf, psf[::-1, ::-1], atol=1e-7)  # point-symmetric


@pytest.mark.parametrize("length", [3, 5, 7])
def test_psf_at_0_and_90_deg_is_eq6_exactly_L_pixels_of_1_over_L(length):
    r = length // 2
    for angle, line in ((0, lambda k: k[r]), (180, lambda k: k[r]), (90, lambda k: k[:, r])):
        psf = motion_blur_psf(length, angle)
        np.testing.assert_allclose(line(psf), np.full(length, 1 / length), atol=1e-7)
        assert np.count_nonzero(psf) == length


@pytest.mark.parametrize("length", [3, 5, 7])
@pytest.mark.parametrize("angle", ANGLES)
def test_psf_support_extends_L_over_2_along_the_line(length, angle):
    # the segment ends L/2 from the centre inside the end pixels, whose centres lie
    # within half a pixel diagonal of the end
    psf = motion_blur_psf(length, angle)
    r = length // 2
    rows, cols = np.nonzero(psf)
    t = (cols - r) * math.cos(math.radians(angle)) - (rows - r) * math.sin(math.radians(angle))
    assert abs(t.max() - length / 2) <= math.sqrt(2) / 2 + 1e-9
    assert abs(-t.min() - length / 2) <= math.sqrt(2) / 2 + 1e-9
    # every support pixel is crossed by the line: centre within half a diagonal of it
    n = (cols - r) * math.sin(math.radians(angle)) + (rows - r) * math.cos(math.radians(angle))
    assert np.abs(n).max() <= math.sqrt(2) / 2 + 1e-9


@pytest.mark.parametrize("angle", ANGLES)
def test_psf_support_principal_axis_is_at_theta(angle):
    for length, tol in ((7, 3.0), (5, 2.0)):
        axis = support_axis_deg(motion_blur_psf(length, angle))
        assert angle_error(axis, angle) <= tol, (length, angle, axis)


def test_psf_angle_convention_30_deg_rises_to_the_right():
    psf = motion_blur_psf(7, 30)
    assert psf[1, 6] > 0 and psf[5, 0] > 0  # top right and bottom left (rows grow down)
    assert psf[1, 0] == 0 and psf[5, 6] == 0


@pytest.mark.parametrize("bad", [0, 2, 4, -3, 3.0, True])
def test_psf_rejects_lengths_that_are_not_positive_odd_integers(bad):
    with pytest.raises(InputError):
        motion_blur_psf(bad, 0.0)


# --- Eq. 5: the blur -------------------------------------------------------------------


def test_blurring_a_constant_image_leaves_it_unchanged():
    img = np.full((20, 30, 3), (17, 128, 250), np.uint8)
    for length in (3, 5, 7):
        for angle in ANGLES:
            np.testing.assert_array_equal(motion_blur(img, length, angle), img)


@pytest.mark.parametrize("angle", ANGLES + (20,))
def test_blurring_an_impulse_reproduces_the_flipped_psf(angle):
    img = np.zeros((21, 21, 3), np.uint8)
    img[10, 10] = 255
    out = motion_blur(img, 7, angle).astype(np.int16)
    expected = np.rint(255 * cv2.flip(motion_blur_psf(7, angle), -1)).astype(np.int16)
    for c in range(3):
        assert np.abs(out[7:14, 7:14, c] - expected).max() <= 1
    out[7:14, 7:14] = 0
    assert not out.any()  # nothing outside the kernel's footprint


def test_motion_blur_keeps_dtype_and_shape_and_leaves_input_alone():
    img = texture()
    before = img.copy()
    out = motion_blur(img, 5, 30)
    assert out.dtype == np.uint8 and out.shape == img.shape
    np.testing.assert_array_equal(img, before)
    assert np.abs(out.astype(int) - img).max() > 0


def test_random_motion_blur_p0_is_identity_and_p1_blurs():
    img = texture()
    out = random_motion_blur(img, np.random.default_rng(0), p=0.0)
    np.testing.assert_array_equal(out, img)
    assert out is not img
    blurred = random_motion_blur(img, np.random.default_rng(0), p=1.0)
    assert np.abs(blurred.astype(int) - img).mean() > 0.5


def test_random_motion_blur_draws_length_and_angle_as_documented():
    # the same generator state gives motion_blur(L, theta) with L from lengths
    img = texture()
    rng = np.random.default_rng(5)
    out = random_motion_blur(img, rng, p=1.0, lengths=(3, 5, 7), angle_range=180.0)
    ref = np.random.default_rng(5)
    assert ref.random() < 1.0
    length = (3, 5, 7)[ref.integers(3)]
    angle = ref.uniform(-180, 180)
    np.testing.assert_array_equal(out, motion_blur(img, length, angle))


# --- colour jitter ---------------------------------------------------------------------


def test_colour_jitter_with_zero_amounts_is_identity():
    img = texture()
    out = colour_jitter(img, np.random.default_rng(0), 0, 0, 0, 0)
    np.testing.assert_array_equal(out, img)
    assert out is not img


def test_brightness_scales_every_channel_by_one_factor_in_range():
    img = np.full((4, 5, 3), (40, 80, 120), np.uint8)
    factors = []
    for seed in range(20):
        out = colour_jitter(img, np.random.default_rng(seed), 0.25, 0, 0, 0)
        assert out.dtype == np.uint8 and out.shape == img.shape
        b = out[0, 0].astype(float) / (40, 80, 120)
        assert np.ptp(b) < 0.03 and 0.75 - 0.02 <= b.mean() <= 1.25 + 0.02
        factors.append(b.mean())
    assert np.ptp(factors) > 0.2  # really random


def test_saturation_and_hue_leave_a_grey_image_grey_and_hue_keeps_luma():
    grey = np.full((4, 4, 3), 100, np.uint8)
    for seed in range(5):
        out = colour_jitter(grey, np.random.default_rng(seed), 0, 0, 1.0, 180)
        assert np.abs(out.astype(int) - 100).max() <= 1
    img = texture()
    luma = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(int)
    out = colour_jitter(img, np.random.default_rng(1), 0, 0, 0, 90)
    assert np.abs(out.astype(int) - img).max() > 10  # the hue moved
    inside = (img.min(2) > 60) & (img.max(2) < 195)  # no clipping there
    assert np.abs(cv2.cvtColor(out, cv2.COLOR_RGB2GRAY).astype(int) - luma)[inside].max() <= 2


def test_contrast_keeps_the_mean_luma():
    img = texture()
    out = colour_jitter(img, np.random.default_rng(3), 0, 0.5, 0, 0)
    assert abs(cv2.cvtColor(out, cv2.COLOR_RGB2GRAY).mean()
               - cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).mean()) < 1.5
    assert np.abs(out.astype(int) - img).max() > 5


# --- depth dropout ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def sim_frame():
    """A simulated indoor train frame at 320x240 (the compact network's input)."""
    from smallobstacle.sim.camera import CameraModel
    from smallobstacle.sim.world import World

    world = World("indoor", 0, "train", camera=CameraModel(width=320, height=240))
    try:
        obs = next(iter(world.walk(1, np.random.default_rng(0))))[1]
    finally:
        world.close()
    return obs


def depth_edges(depth_true: np.ndarray, rel: float = 0.1) -> np.ndarray:
    k = np.ones((3, 3), np.uint8)
    lo = cv2.erode(depth_true, k)
    return cv2.dilate(depth_true, k) - lo > rel * lo


def test_depth_dropout_on_a_sim_frame_loses_a_real_sensor_fraction(sim_frame):
    depth, rgb = sim_frame.depth, sim_frame.rgb
    before = depth.copy()
    fractions = [float((depth_dropout(depth, rgb, np.random.default_rng(s)) == 0).mean())
                 for s in range(5)]
    # real Kinect frames: 19 % (tum-office), 33-35 % (tum-fr2-desk)
    assert all(0.15 <= f <= 0.40 for f in fractions), fractions
    assert (depth == 0).mean() < min(fractions) - 0.05  # it adds a lot to the sim's own
    np.testing.assert_array_equal(depth, before)


def test_depth_dropout_removes_more_near_depth_edges_than_elsewhere(sim_frame):
    depth, rgb = sim_frame.depth, sim_frame.rgb
    h, w = depth.shape
    near = cv2.dilate(depth_edges(sim_frame.depth_true).astype(np.uint8),
                      np.ones((9, 9), np.uint8)) > 0  # within w/80 = 4 px
    inner = np.zeros((h, w), bool)
    inner[16:-16, 16:-16] = True  # away from the border band
    had = depth > 0

    def rates(**kw):
        removed = had & (depth_dropout(depth, rgb, np.random.default_rng(0), **kw) == 0)
        return (removed[near & inner].sum() / had[near & inner].sum(),
                removed[~near & inner].sum() / had[~near & inner].sum())

    near_rate, far_rate = rates()
    assert near_rate > 0.2 and near_rate > 10 * far_rate, (near_rate, far_rate)
    near_rate, far_rate = rates(shadow_frac=0.0)  # it is the shadows that do it
    assert near_rate < 2 * far_rate + 0.01, (near_rate, far_rate)


def test_depth_dropout_band_dark_and_kept_readings(sim_frame):
    depth, rgb = sim_frame.depth, sim_frame.rgb
    out = depth_dropout(depth, rgb, np.random.default_rng(1))
    kept = out > 0
    np.testing.assert_array_equal(out[kept], depth[kept])  # never adds or changes a reading
    assert out.dtype == np.float32 and out.shape == depth.shape
    stats = depth_hole_stats(out, rgb)
    assert stats["band"] > 0.8  # real frames: 0.87-0.89
    assert 0.3 <= stats["bottom"] <= 0.8  # real frames: 0.43-0.55


def test_depth_dropout_dark_pixels_lose_dark_p_and_bright_ones_none():
    h, w = 240, 320
    depth = np.full((h, w), 2.0, np.float32)  # a flat wall: no edges
    rgb = np.full((h, w, 3), 200, np.uint8)
    rgb[:, : w // 2] = 10
    out = depth_dropout(depth, rgb, np.random.default_rng(0), band_frac=(0.0, 0.0),
                        dark_p=0.5, bottom_p=0.0, hole_p=0.0)
    inner = (slice(10, -10), slice(10, w // 2 - 10)), (slice(10, -10), slice(w // 2 + 10, -10))
    dark_loss = (out[inner[0]] == 0).mean()
    bright_loss = (out[inner[1]] == 0).mean()
    assert 0.35 <= dark_loss <= 0.65 and bright_loss == 0.0


def test_depth_dropout_p0_is_identity_and_nan_survives():
    depth = np.random.default_rng(0).uniform(1, 3, (30, 40)).astype(np.float32)
    depth[3, 4] = np.nan
    out = depth_dropout(depth, None, np.random.default_rng(0), p=0.0)
    np.testing.assert_array_equal(out, depth)
    assert out is not depth
    out = depth_dropout(depth, None, np.random.default_rng(0), band_frac=(0.0, 0.0),
                        hole_p=0.0, bottom_p=0.0)
    assert np.isnan(out[3, 4])


@pytest.mark.skipif(not REALDATA.is_dir(), reason="no real TUM frames here")
def test_real_kinect_frame_statistics_match_the_docstring():
    rgb = cv2.cvtColor(cv2.imread(str(REALDATA / "tum-office/rgb.png")), cv2.COLOR_BGR2RGB)
    raw = cv2.imread(str(REALDATA / "tum-office/depth.png"), cv2.IMREAD_UNCHANGED)
    stats = depth_hole_stats(raw.astype(np.float32) / 5000, rgb)
    expected = {"missing": 0.192, "band": 0.868, "bottom": 0.547, "near_edge": 0.212,
                "off_edge": 0.071, "dark": 0.221, "not_dark": 0.095}
    assert {k: round(v, 3) for k, v in stats.items()} == expected


# --- geometry --------------------------------------------------------------------------


def test_scale_crop_labels_hold_only_values_present_before_and_shapes_are_out_size():
    sample = full_sample()
    sample["instance"] = np.random.default_rng(2).choice(
        np.array([0, 7, 300], np.uint16), sample["label"].shape)
    before = copies(sample)
    for seed in range(5):
        out = random_scale_crop(sample, np.random.default_rng(seed), (30, 40), (1.0, 1.5),
                                kinds={"instance": "label"})
        for k in ("label", "scene", "instance"):
            assert out[k].shape == (30, 40) and out[k].dtype == sample[k].dtype
            assert set(np.unique(out[k])) <= set(np.unique(sample[k]))
        assert set(np.unique(out["depth"])) <= set(np.unique(sample["depth"]))
        assert out["rgb"].shape == (30, 40, 3) and out["flow"].shape == (30, 40, 2)
        assert out["flow_valid"].dtype == bool
    assert_same(sample, before)


def test_flow_after_a_scale_by_2_doubles_and_leaving_the_crop_is_invalid():
    h, w = 40, 60
    sample = {"rgb": texture(h, w), "flow": np.broadcast_to(
        np.array([1.5, -0.75], np.float32), (h, w, 2)).copy(),
        "flow_valid": np.ones((h, w), bool)}
    out = scale_crop(sample, 2.0, 10, 20, (h, w))
    rows, cols = np.mgrid[0:h, 0:w]
    inside = (cols + 3.0 < w - 0.5) & (rows - 1.5 > -0.5)
    np.testing.assert_array_equal(out["flow_valid"], inside)
    np.testing.assert_allclose(out["flow"][inside], np.tile([3.0, -1.5], (inside.sum(), 1)))
    assert not out["flow"][~inside].any()


def test_invalid_flow_stays_invalid_where_it_contributes():
    h, w = 40, 60
    valid = np.ones((h, w), bool)
    valid[10:20, 10:20] = False
    flow = np.zeros((h, w, 2), np.float32)
    flow[~valid] = np.nan  # as read_flo returns unknown flow
    out = scale_crop({"flow": flow, "flow_valid": valid}, 1.5, 0, 0, (h, w))
    assert np.isfinite(out["flow"]).all() and not out["flow"].any()
    # source pixels 10..19 cover output pixels (x + 0.5) / 1.5 - 0.5 in [9.5, 19.5) ...
    assert not out["flow_valid"][15:29, 15:29].any()
    assert out["flow_valid"][:13, :].all() and out["flow_valid"][31:, :].all()


def test_pair_stays_consistent_with_its_flow_after_scale_crop_and_flip():
    # the paper's translated-image pairs: prev is the current image shifted by (dx, dy)
    h, w, dx, dy = 60, 80, 3, -2
    big = texture(h + 20, w + 20, 4)
    cur = big[10:10 + h, 10:10 + w]
    prev = big[10 + dy:10 + dy + h, 10 + dx:10 + dx + w]  # cur(x) == prev(x - d)
    rows, cols = np.mgrid[0:h, 0:w]
    sample = {"rgb": cur.copy(), "rgb_prev": prev.copy(),
              "flow": np.broadcast_to(np.array([-dx, -dy], np.float32), (h, w, 2)).copy(),
              "flow_valid": (cols - dx >= 0) & (rows - dy < h)}  # target inside prev
    for seed in range(4):
        rng = np.random.default_rng(seed)
        out = random_hflip(random_scale_crop(sample, rng, (48, 64), (1.2, 1.6)), rng, p=0.5)
        f, v = out["flow"], out["flow_valid"]
        ys, xs = np.mgrid[0:48, 0:64].astype(np.float32)
        warped = cv2.remap(out["rgb_prev"], xs + f[..., 0], ys + f[..., 1], cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)
        err = np.abs(warped.astype(int) - out["rgb"])[v]
        assert v.mean() > 0.8 and err.mean() < 1.0 and np.percentile(err, 99) <= 6, seed
        # and a wrong flow sign would not match
        wrong = cv2.remap(out["rgb_prev"], xs - f[..., 0], ys - f[..., 1], cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)
        assert np.abs(wrong.astype(int) - out["rgb"])[v].mean() > 4 * max(err.mean(), 0.5)


def test_hflip_negates_dx_and_twice_is_identity():
    sample = full_sample()
    before = copies(sample)
    once = hflip(sample)
    np.testing.assert_array_equal(once["flow"][:, ::-1, 0], -sample["flow"][..., 0])
    np.testing.assert_array_equal(once["flow"][:, ::-1, 1], sample["flow"][..., 1])
    np.testing.assert_array_equal(once["rgb"], sample["rgb"][:, ::-1])
    assert_same(hflip(once), sample)
    assert_same(sample, before)


def test_p0_and_unit_scale_are_identity():
    sample = full_sample()
    assert_same(random_hflip(sample, np.random.default_rng(0), p=0.0), sample)
    out = random_scale_crop(sample, np.random.default_rng(0), (48, 64), (1.0, 1.0))
    keep = {**sample, "flow": sample["flow"].copy(), "flow_valid": sample["flow_valid"].copy()}
    # the only change: flow leaving the image is marked invalid
    tx = np.arange(64)[None, :] + sample["flow"][..., 0]
    ty = np.arange(48)[:, None] + sample["flow"][..., 1]
    keep["flow_valid"] &= (tx > -0.5) & (tx < 63.5) & (ty > -0.5) & (ty < 47.5)
    keep["flow"][~keep["flow_valid"]] = 0
    assert_same(out, keep)


def test_geometry_rejects_unknown_keys_mismatched_shapes_and_flow_without_validity():
    sample = full_sample()
    with pytest.raises(InputError, match="unknown sample key"):
        hflip({**sample, "mystery": np.zeros((48, 64))})
    with pytest.raises(InputError, match="'label'"):
        hflip({**sample, "label": np.zeros((10, 10), np.uint8)})
    with pytest.raises(InputError, match="flow_valid"):
        hflip({"flow": sample["flow"]})
    with pytest.raises(InputError, match="does not fit"):
        scale_crop(sample, 1.0, 10, 0, (48, 64))
    assert hflip({**sample, "name": "seq0/000001"})["name"] == "seq0/000001"


# --- Augment ---------------------------------------------------------------------------


def test_augment_keeps_shapes_and_dtypes_and_leaves_the_input_alone():
    sample = full_sample(120, 160)
    before = copies(sample)
    out = Augment(out_size=(96, 128), depth_dropout_p=1.0, hue_deg=10)(
        sample, np.random.default_rng(0))
    assert out.keys() == sample.keys()
    for k, v in out.items():
        assert v.dtype == sample[k].dtype, k
        assert v.shape == (96, 128) + sample[k].shape[2:], k
    assert_same(sample, before)


def test_augment_with_everything_off_is_identity():
    sample = full_sample()
    aug = Augment(out_size=None, flip_p=0, depth_dropout_p=0, blur_p=0, brightness=0,
                  contrast=0, saturation=0, hue_deg=0)
    assert_same(aug(sample, np.random.default_rng(0)), sample)


def test_augment_blurs_the_pair_independently_jitters_it_identically_drops_depth_once():
    sample = full_sample()
    sample["rgb_prev"], sample["depth_prev"] = sample["rgb"].copy(), sample["depth"].copy()
    blur_only = Augment(flip_p=0, depth_dropout_p=0, blur_p=1, brightness=0, contrast=0,
                        saturation=0)(sample, np.random.default_rng(0))
    assert np.abs(blur_only["rgb"].astype(int) - blur_only["rgb_prev"]).max() > 0
    jitter_drop = Augment(flip_p=0, depth_dropout_p=1, blur_p=0, hue_deg=20)(
        sample, np.random.default_rng(0))
    np.testing.assert_array_equal(jitter_drop["rgb"], jitter_drop["rgb_prev"])
    np.testing.assert_array_equal(jitter_drop["depth"], jitter_drop["depth_prev"])
    assert (jitter_drop["depth"] == 0).any() and np.abs(
        jitter_drop["rgb"].astype(int) - sample["rgb"]).max() > 0
    # depth is never blurred or jittered
    np.testing.assert_array_equal(blur_only["depth"], sample["depth"])


def test_augment_is_reproducible_from_the_generator():
    sample = full_sample()
    aug = Augment(out_size=(32, 48), depth_dropout_p=1.0)
    assert_same(aug(sample, np.random.default_rng(7)), aug(sample, np.random.default_rng(7)))


def test_augment_from_a_config_section_and_its_checks():
    aug = config_section(Augment, {"out_size": [240, 320], "blur_lengths": [3, 5],
                                   "scale": [1.0, 1.25]}, "augment")
    assert aug.out_size == (240, 320) and aug.blur_lengths == (3, 5)
    assert aug.scale == (1.0, 1.25)
    for bad in ({"blur_lengths": [4]}, {"blur_p": 1.5}, {"scale": [0.5, 1.0]},
                {"out_size": [240]}, {"brightness": -0.1}, {"hue_deg": 200},
                {"blur_lengths": []}, {"scale": 1.2}, {"scale": [1.5, 1.2]},
                {"out_size": "240x320"}, {"blur_lengths": 5}):
        with pytest.raises(InputError):
            config_section(Augment, bad, "augment")
    with pytest.raises(InputError, match="unknown keys"):
        config_section(Augment, {"blur": 1}, "augment")
