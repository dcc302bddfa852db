"""HHA (geometry/hha.py): a rendered floor with a box of known height, the plane's
fallbacks, and the network, training, ONNX and model files with HHA inputs."""

import json
import math

import cv2
import numpy as np
import pytest
import torch
import yaml
from tinyconfig import SIZE, tiny_config

from smallobstacle.cli import main
from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.geometry.hha import (
    DEFAULT_MOUNTING,
    decode_angle_deg,
    decode_depth_m,
    decode_height_m,
    hha,
    hha_ground,
    surface_normals,
)
from smallobstacle.geometry.plane import GroundPlane, GroundPlaneTracker
from smallobstacle.models.config import model_config
from smallobstacle.segmenters.network import (
    NetworkSegmenter,
    build_two_stage,
    save_model,
    save_weights,
)

H, W = 240, 320
K = CameraIntrinsics.default(640, 480).scaled(0.5, 0.5)
HEIGHT_M, PITCH_DEG = 1.2, 15.0
BOX = {"forward": (2.0, 2.4), "lateral": (-0.3, 0.3), "up": (0.0, 0.25)}


def render_floor_and_box(height_m: float = HEIGHT_M, pitch_deg: float = PITCH_DEG,
                         box: dict = BOX):
    """Exact depth of a flat floor and one axis-aligned box on it (``box``: metres
    forward, lateral (left) and up from the camera's foot), by ray casting: ``(depth
    (H, W) float32, surface (H, W) uint8: 0 floor, 1 box top, 2 box front face, 3 other box
    faces)`` and the true plane."""
    plane = GroundPlane.from_mounting(height_m, pitch_deg)
    n = plane.normal
    forward = np.array([0.0, 0.0, 1.0]) - n[2] * n
    forward /= np.linalg.norm(forward)
    left = np.cross(n, forward)
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones((H, W))], axis=2)
    # ray z = t (rays have z = 1); the box's axes: forward, left, up from the camera's foot
    d = np.stack([rays @ forward, rays @ left, rays @ n], axis=2)
    origin = np.array([0.0, 0.0, height_m])
    lows = np.array([box["forward"][0], box["lateral"][0], box["up"][0]])
    highs = np.array([box["forward"][1], box["lateral"][1], box["up"][1]])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lows - origin) / d, (highs - origin) / d
    near, far = np.minimum(t1, t2), np.maximum(t1, t2)
    t_in, t_out = near.max(axis=2), far.min(axis=2)
    face = near.argmax(axis=2)
    hit_box = (t_in <= t_out) & (t_in > 0)
    with np.errstate(divide="ignore"):
        t_floor = np.where(d[..., 2] < 0, -height_m / d[..., 2], np.inf)
    depth = np.where(hit_box, t_in, t_floor)
    depth = np.where(depth <= 10.0, depth, 0).astype(np.float32)  # a sensor's 10 m range
    surface = np.where(~hit_box, 0, np.where(face == 2, 1, np.where(face == 0, 2, 3)))
    return depth, surface.astype(np.uint8), plane


def _inner(mask: np.ndarray, px: int = 4) -> np.ndarray:
    return cv2.erode(mask.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0


def test_hha_of_a_rendered_floor_and_box():
    depth, surface, plane = render_floor_and_box()
    image = hha(depth, K, plane)
    assert image.shape == (H, W, 3) and image.dtype == np.uint8
    height = decode_height_m(image[..., 1])
    angle = decode_angle_deg(image[..., 2])
    floor, top, front = (_inner((surface == s) & (depth > 0)) for s in (0, 1, 2))
    assert floor.sum() > 20000 and top.sum() > 100 and front.sum() > 500
    # the height channel: within 1 cm on the box top, 0 on the floor
    assert np.abs(height[top] - 0.25).max() <= 0.01
    assert np.abs(height[floor]).max() <= 0.01
    # the angle channel: 0 on the floor and the top, 90 degrees on the box's side
    assert np.abs(angle[floor]).max() <= 1.5
    assert np.abs(angle[top]).max() <= 1.5
    assert np.abs(angle[front] - 90).max() <= 2.0
    # the disparity channel: 0.4 m / z, to 8 bits
    near = floor & (depth < 3)
    assert np.abs(decode_depth_m(image[..., 0])[near] - depth[near]).max() / 3 < 0.03


def test_normals_point_towards_the_camera_and_holes_stay_holes():
    depth, surface, plane = render_floor_and_box()
    depth[100:110, 50:60] = 0  # a hole in the floor
    normals = surface_normals(depth, K)
    floor = _inner(surface == 0) & (depth > 0)
    np.testing.assert_allclose(normals[floor] @ plane.normal, 1.0, atol=1e-3)
    assert np.isnan(normals[100:110, 50:60]).all()
    image = hha(depth, K, plane)
    assert (image[100:110, 50:60] == 0).all()  # no reading: (0, 0, 0)


def test_an_isolated_reading_keeps_the_trained_encoding_where_its_normal_is_undefined():
    """A reading with no neighbour within the normal window has no surface to take a
    normal of (NaN): its angle channel reads 90 degrees, the encoding the shipped model was
    trained on (reading it as 0 cost that model a third of the small obstacles outdoors:
    geometry/hha.py); its disparity and height channels are read as usual and every pixel
    without a reading stays (0, 0, 0)."""
    depth, _, plane = render_floor_and_box()
    lone = np.zeros_like(depth)
    lone[60, 40], lone[200, 250] = 5.0, depth[200, 250]
    assert np.isnan(surface_normals(lone, K)[[60, 200], [40, 250]]).all()
    image = hha(lone, K, plane)
    assert decode_angle_deg(image[[60, 200], [40, 250], 2]) == pytest.approx([90, 90], abs=0.5)
    assert (image[[60, 200], [40, 250], 0] > 0).all()  # the reading itself is kept
    assert image[200, 250, 1] == hha(depth, K, plane)[200, 250, 1]
    assert (np.delete(image.reshape(-1, 3), [60 * W + 40, 200 * W + 250], axis=0) == 0).all()


def test_the_plane_comes_from_the_tracker_else_the_mounting_else_the_default():
    depth, _, plane = render_floor_and_box()
    tracker = GroundPlaneTracker()
    found, source = hha_ground(depth, K, tracker)
    assert source == "tracked"
    assert math.degrees(math.acos(min(1.0, found.normal @ plane.normal))) < 1.0
    assert found.camera_height_m == pytest.approx(HEIGHT_M, abs=0.01)
    empty = np.zeros((H, W), np.float32)
    lone = GroundPlaneTracker()
    mounted, source = hha_ground(empty, K, lone, (1.0, 20.0))
    assert source == "mounting" and mounted.camera_height_m == pytest.approx(1.0)
    assert mounted.camera_pitch_deg == pytest.approx(20.0)
    fallback, source = hha_ground(empty, K, lone)
    assert source == "default"
    assert (fallback.camera_height_m, fallback.camera_pitch_deg) == pytest.approx(
        DEFAULT_MOUNTING)


def _hha_config() -> dict:
    cfg = tiny_config()
    cfg["model"]["depth_encoding"] = "hha"
    return cfg


def _frame(depth: np.ndarray, **mounting) -> Frame:
    rng = np.random.default_rng(0)
    return Frame(rng.integers(0, 256, (*depth.shape, 3), dtype=np.uint8), depth, K,
                 **mounting)


def test_network_segmenter_encodes_hha_and_says_which_plane_it_used():
    torch.manual_seed(0)
    seg = NetworkSegmenter(_hha_config(), net=build_two_stage(model_config(_hha_config())))
    assert seg.net.stage1.encoder_depth is not None and seg.net.stage1.depth_channels == 3
    depth, _, _ = render_floor_and_box()
    result = seg.step(_frame(depth))
    assert result.plane_source == "tracked" and result.road.shape == (H, W)
    assert result.timings_ms["encoding"] > 0
    # depth all missing: the mounting stands in, then the default; never an exception
    empty = np.zeros((H, W), np.float32)
    seg.reset()
    assert seg.step(_frame(empty, camera_height_m=1.1, camera_pitch_deg=10.0)
                    ).plane_source == "mounting"
    seg.reset()
    assert seg.step(_frame(empty)).plane_source == "default"
    plain = NetworkSegmenter(tiny_config(), net=build_two_stage(model_config(tiny_config())))
    assert plain.step(_frame(depth)).plane_source is None


def test_a_depth_model_under_an_hha_config_is_refused_naming_both(tmp_path, capsys):
    files = {}
    for trained, config in (("depth", tiny_config()), ("hha", _hha_config())):
        files[trained] = tmp_path / f"{trained}.safetensors"
        save_weights(build_two_stage(model_config(config)), files[trained])
    for trained, config, other in (("depth", _hha_config(), "hha"),
                                   ("hha", tiny_config(), "depth")):
        with pytest.raises(InputError, match=f"a model trained on {trained} input, but the "
                                             f"config's model.depth_encoding is {other}"):
            NetworkSegmenter(config, weights=files[trained])
    weights = files["depth"]
    config = tmp_path / "hha.yaml"
    config.write_text(yaml.safe_dump(_hha_config()))
    data = tmp_path / "data"
    assert main(["generate", "--scenario", "indoor", "--sequences", "1", "--frames", "1",
                 "--width", "96", "--height", "72", "--seed", "3", "--out", str(data),
                 "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["eval", "--data", str(data), "--config", str(config), "--weights",
                 str(weights)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert len(err) == 1 and "trained on depth input" in err[0] and "is hha" in err[0]


def test_model_config_checks_the_encoding():
    cfg = tiny_config()
    cfg["model"]["depth_encoding"] = "disparity"
    with pytest.raises(InputError, match="model.depth_encoding 'disparity': expected one of "
                                         "depth, hha"):
        model_config(cfg)
    cfg["model"]["depth_encoding"] = "hha"
    cfg["model"]["hha_mounting"] = [1.2]
    with pytest.raises(InputError, match=r"model.hha_mounting: expected \[height_m, pitch_deg\]"):
        model_config(cfg)
    assert model_config(_hha_config()).depth_channels == 3
    assert model_config(tiny_config()).depth_channels == 1


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data") / "tiny"
    assert main(["generate", "--scenario", "indoor", "--sequences", "2", "--frames", "3",
                 "--width", "96", "--height", "72", "--seed", "3", "--out", str(root),
                 "--no-progress"]) == 0
    return root


def test_the_cache_holds_hha_and_the_tracked_plane(data, tmp_path):
    from smallobstacle.training.data import build_cache

    cache = build_cache([str(data)], tmp_path / "c", SIZE, "both", progress=False)
    assert cache.arrays["hha"].shape == (6, *SIZE, 3) and cache.arrays["hha"].dtype == np.uint8
    assert cache.arrays["plane"].shape == (6, 4)
    sample = cache.sample(1)
    assert sample["hha"].shape == (*SIZE, 3) and sample["hha_prev"].shape == (*SIZE, 3)
    # on the simulated floor the tracked plane is near the true mounting (1.2 m, 15 deg):
    # within 8 cm on these 96x72 frames (the tracker's own error, which training sees)
    meta = json.loads((data / "meta.json").read_text())
    tracked = np.asarray(cache.arrays["plane_source"]) == 0
    assert tracked.any()
    offsets = np.asarray(cache.arrays["plane"])[tracked, 3]
    assert np.abs(offsets - meta["camera_height_m"]).max() < 0.08


@pytest.mark.parametrize("encoding", ["depth", "hha"])
def test_one_training_step_per_encoding(data, tmp_path, encoding):
    from smallobstacle.training.data import build_cache
    from smallobstacle.training.trainer import (
        TrainStep,
        make_optimizer,
        normalise_depth,
        parameter_groups,
        to_batch,
        train_config,
    )

    torch.manual_seed(0)
    cfg = _hha_config() if encoding == "hha" else tiny_config()
    tc = train_config(cfg)
    net = build_two_stage(model_config(cfg)).train()
    cache = build_cache([str(data)], tmp_path / "c", SIZE, "both", progress=False)
    batch = to_batch([cache.sample(i) for i in (1, 2)], torch.device("cpu"))
    normalise_depth(batch, 10.0, encoding)
    assert batch["depth"].shape[1] == (3 if encoding == "hha" else 1)
    step = TrainStep(net, "joint", tc)
    optimizer = make_optimizer(parameter_groups(net, "joint", tc), tc)
    before = net.stage2.encoder_depth.state_dict()
    before = {k: v.clone() for k, v in before.items()}
    losses = step(batch, torch.zeros(2, dtype=torch.bool))
    optimizer.zero_grad()
    losses["total"].backward()
    optimizer.step()
    assert torch.isfinite(losses["total"])
    after = net.stage2.encoder_depth.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)


def test_onnx_parity_with_hha_inputs(tmp_path):
    from smallobstacle.deployment.export import export_onnx, parity

    torch.manual_seed(0)
    net = build_two_stage(model_config(_hha_config()))
    export_onnx(net, SIZE, tmp_path / "onnx")
    manifest = json.loads((tmp_path / "onnx" / "manifest.json").read_text())
    assert manifest["size"] == list(SIZE)
    report = parity(net, tmp_path / "onnx")
    assert max(report["max_abs_diff"].values()) < 1e-3


def test_an_hha_model_file_runs_through_onnxruntime_like_torch(tmp_path):
    torch.manual_seed(0)
    cfg = _hha_config()
    net = build_two_stage(model_config(cfg))
    save_model(net, cfg, tmp_path / "m.safetensors", half=False)
    depth, _, _ = render_floor_and_box()
    frame = _frame(depth)
    a = NetworkSegmenter.from_model(tmp_path / "m.safetensors").step(frame)
    b = NetworkSegmenter.from_model(tmp_path / "m.safetensors", backend="onnxruntime"
                                    ).step(frame)
    assert a.plane_source == b.plane_source == "tracked"
    assert (a.stage2 == b.stage2).mean() > 0.99
