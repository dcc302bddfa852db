"""Flow-guided feature propagation (Eq. 1): warping, flow rescaling, scale function, FlowNet."""

import pytest
import torch

from smallobstacle.models.flow import FlowNet, photometric_error, propagate, resize_flow, warp


def constant_flow(dx: float, dy: float, h: int, w: int) -> torch.Tensor:
    flow = torch.zeros(1, 2, h, w)
    flow[:, 0], flow[:, 1] = dx, dy
    return flow


def test_warp_by_constant_integer_flow_shifts_features_exactly():
    f = torch.randn(2, 5, 12, 16)
    out = warp(f, constant_flow(3, -2, 12, 16).expand(2, -1, -1, -1))
    # current pixel x takes the previous frame's value at x + F: out[y, x] = f[y - 2, x + 3]
    torch.testing.assert_close(out[:, :, 2:, :13], f[:, :, :10, 3:], atol=1e-5, rtol=0)
    # outside the previous map: the nearest border value
    torch.testing.assert_close(out[:, :, 0, :13], f[:, :, 0, 3:], atol=1e-5, rtol=0)
    torch.testing.assert_close(out[:, :, 5, 13:], f[:, :, 3, 15:].expand(-1, -1, 3), atol=1e-5,
                               rtol=0)


def test_flow_at_full_resolution_is_rescaled_to_a_quarter_feature_map():
    f = torch.randn(1, 4, 6, 8)              # a 1/4 feature map of a 24 x 32 frame
    out = warp(f, constant_flow(8, 4, 24, 32))  # 8 px, 4 px at full res = 2, 1 cells
    torch.testing.assert_close(out[:, :, :5, :6], f[:, :, 1:, 2:], atol=1e-5, rtol=0)
    assert resize_flow(constant_flow(8, 4, 24, 32), (6, 8))[0, :, 3, 3].tolist() == [2.0, 1.0]


def test_zero_flow_and_unit_scale_is_the_identity():
    f = torch.randn(1, 3, 7, 9)
    torch.testing.assert_close(warp(f, torch.zeros(1, 2, 14, 18), torch.ones(1, 3, 7, 9)), f,
                               atol=1e-5, rtol=0)


def test_half_pixel_flow_interpolates_bilinearly():
    f = torch.arange(8.0).view(1, 1, 1, 8)
    out = warp(f, constant_flow(0.5, 0, 1, 8))
    torch.testing.assert_close(out[0, 0, 0, :7], torch.arange(7.0) + 0.5, atol=1e-5, rtol=0)


def test_scale_function_multiplies_per_channel_after_sampling():
    f = torch.ones(1, 2, 4, 4)
    scale = torch.stack([torch.full((2, 2), 2.0), torch.full((2, 2), 0.5)])[None]
    out = warp(f, torch.zeros(1, 2, 8, 8), scale)  # scale resized 2x2 -> 4x4
    assert out[0, 0].unique().tolist() == [2.0] and out[0, 1].unique().tolist() == [0.5]


def test_propagate_warps_every_level_with_its_own_scale():
    feats = [torch.randn(1, 4, 16, 16), torch.randn(1, 8, 8, 8)]
    flow = constant_flow(4, 0, 16, 16)  # 4 px on the 16-grid = 2 cells on the 8-grid
    out = propagate(feats, flow, None)
    torch.testing.assert_close(out[0][..., :12], feats[0][..., 4:], atol=1e-5, rtol=0)
    torch.testing.assert_close(out[1][..., :6], feats[1][..., 2:], atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="2 feature levels but 1 scale"):
        propagate(feats, flow, [torch.ones(1, 4, 4, 4)])


def test_untrained_flownet_predicts_zero_flow_and_unit_scales():
    net = FlowNet(scale_channels=[64, 64, 128], width=8).eval()
    a, b = torch.randn(1, 3, 96, 128), torch.randn(1, 3, 96, 128)
    with torch.no_grad():
        flow, scales = net(a, b)
    assert flow.shape == (1, 2, 24, 32)  # 1/4 of the frame
    # one scale map per level, at that level's size (strides 2, 4, 8)
    assert [tuple(s.shape) for s in scales] == [(1, 64, 48, 64), (1, 64, 24, 32), (1, 128, 12, 16)]
    assert flow.abs().max().item() == 0.0
    assert all(s.min().item() == 1.0 and s.max().item() == 1.0 for s in scales)


def test_flownet_handles_sizes_not_divisible_by_32():
    net = FlowNet(width=8)
    torch.nn.init.normal_(net.predict[-1].weight)  # non-zero output
    with torch.no_grad():
        flow, scales = net(torch.randn(1, 3, 100, 70), torch.randn(1, 3, 100, 70))
    assert flow.shape == (1, 2, 25, 18) and scales == [] and flow.abs().max() > 0


def test_photometric_error_is_zero_for_a_flow_that_explains_the_motion():
    img = torch.rand(1, 3, 32, 32)
    moved = torch.roll(img, shifts=4, dims=3)       # current = previous shifted right by 4
    flow = constant_flow(-4, 0, 32, 32)              # current x comes from previous x - 4
    # the flow explains every column but the 4 revealed at the left border
    assert (moved - warp(img, flow))[..., 4:].abs().max().item() < 1e-5
    err = photometric_error(moved, img, flow).item()
    assert err < 0.125 * 0.5  # at most 4/32 of the pixels, |difference| < 1 but mostly < 0.5
    assert err < photometric_error(moved, img, torch.zeros(1, 2, 32, 32)).item() / 3


def test_sim_ground_truth_flow_warps_the_previous_frame_like_warp_labels_and_remap():
    """sim.flow, metrics.warp_labels / cv2.remap and models.flow.warp share one convention:
    flow current -> previous, [dx, dy] pixels, current x shows previous x + F(x)."""
    import cv2
    import numpy as np

    from smallobstacle.evaluation.metrics import warp_labels
    from smallobstacle.sim.camera import CameraModel
    from smallobstacle.sim.world import World

    with World("indoor", seed=3, camera=CameraModel(width=160, height=120)) as world:
        # 3 frames/s: 27 cm between frames, flows of up to ~23 px (median ~5 px)
        (_, prev), (_, cur) = list(world.walk(2, np.random.default_rng(0), fps=3.0))
    flow, valid = cur.flow, cur.flow_valid
    assert valid.mean() > 0.9 and np.abs(flow[valid]).max() > 10
    h, w = flow.shape[:2]
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    x, y = u + flow[..., 0], v + flow[..., 1]
    inside = valid & (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)

    def warped(image: np.ndarray) -> np.ndarray:  # (H, W, C) -> models.flow.warp, (H, W, C)
        f = torch.from_numpy(np.ascontiguousarray(image, np.float32)).permute(2, 0, 1)[None]
        return warp(f, torch.from_numpy(flow).permute(2, 0, 1)[None])[0].permute(1, 2, 0).numpy()

    # RGB: the same bilinear sample as cv2.remap (within its interpolation precision) ...
    rgb = warped(prev.rgb)
    remapped = cv2.remap(prev.rgb.astype(np.float32), x, y, cv2.INTER_LINEAR)
    assert np.abs(rgb - remapped)[inside].max() < 0.05
    # ... and it reproduces the current frame, which a wrong convention does not.
    assert np.abs(rgb - cur.rgb)[inside].mean() < 3.0
    negated = cv2.remap(prev.rgb.astype(np.float32), u - flow[..., 0], v - flow[..., 1],
                        cv2.INTER_LINEAR)
    assert np.abs(negated - cur.rgb)[inside].mean() > 3 * np.abs(rgb - cur.rgb)[inside].mean()

    # Labels: where the 2x2 bilinear neighbourhood holds one class, the bilinear warp is
    # that class exactly, and warp_labels (nearest) gives the same.
    labels = warped(prev.label[..., None])[..., 0]
    nearest, mapped = warp_labels(prev.label, flow)
    x0 = np.clip(np.floor(x).astype(int), 0, w - 2)
    y0 = np.clip(np.floor(y).astype(int), 0, h - 2)
    p = prev.label
    uniform = ((p[y0, x0] == p[y0, x0 + 1]) & (p[y0, x0] == p[y0 + 1, x0])
               & (p[y0, x0] == p[y0 + 1, x0 + 1]))
    keep = valid & mapped & uniform
    assert keep.sum() > 0.9 * valid.sum()
    np.testing.assert_allclose(labels[keep], nearest[keep], rtol=0, atol=1e-4)
    assert (nearest[keep] == cur.label[keep]).mean() > 0.999
