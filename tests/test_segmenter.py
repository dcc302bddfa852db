"""Stateful inference: SegResult maps and timings, propagation state, weights, bad input."""

import json

import cv2
import numpy as np
import pytest
import yaml

from smallobstacle.cli import main
from smallobstacle.config import load_config
from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.segmenters.base import PARTS
from smallobstacle.segmenters.network import NetworkSegmenter, save_weights

SIZE = (72, 96)  # network input (h, w): tiny, for speed


def tiny_config() -> dict:
    cfg = load_config("compact")
    cfg["model"].update(width=SIZE[1], height=SIZE[0])
    cfg["model"]["stage2"]["roi_crop"] = None  # stage 2 on the whole frame
    return cfg


def frame(seed: int = 0, shift: int = 0, size=(90, 120)) -> Frame:
    """A smooth random scene; ``shift`` pans it by that many pixels."""
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 256, (size[0] // 6, size[1] // 6 + 4, 3), dtype=np.uint8)
    big = cv2.resize(coarse, (size[1] + 24, size[0]), interpolation=cv2.INTER_CUBIC)
    rgb = np.ascontiguousarray(big[:, shift:shift + size[1]])
    depth = np.tile(np.linspace(5, 0.5, size[0], dtype=np.float32)[:, None], (1, size[1]))
    return Frame(rgb, depth, CameraIntrinsics.default(size[1], size[0]))


@pytest.fixture(scope="module")
def seg():
    return NetworkSegmenter(tiny_config())


def test_results_are_uint8_maps_at_the_frame_size_with_timings(seg):
    seg.reset()
    r = seg.step(frame())
    for m in (r.scene, r.roi, r.stage2, r.road):
        assert m.shape == (90, 120) and m.dtype == np.uint8
    assert r.scene.max() < 13 and set(np.unique(r.roi)) <= {0, 1}
    assert set(np.unique(r.road)) <= {0, 1}
    np.testing.assert_array_equal(r.road, (r.stage2 == 0).astype(np.uint8))
    assert (r.stage2[r.roi == 0] == 2).all()  # others outside the ROI
    assert set(r.timings_ms) == set(PARTS) and r.timings_ms["flow"] == 0.0
    assert r.timings_ms["total"] >= r.timings_ms["stage1"] + r.timings_ms["stage2"]


def test_propagation_state_first_frame_reset_scene_cut_and_size_change(seg):
    seg.reset()
    assert seg.step(frame(shift=0)).propagated is False
    r = seg.step(frame(shift=1))
    assert r.propagated is True and r.timings_ms["flow"] > 0
    assert seg.step(frame(shift=2)).propagated is True
    seg.reset()
    assert seg.step(frame(shift=3)).propagated is False
    assert seg.step(frame(seed=7)).propagated is False        # a different scene: cut
    assert seg.step(frame(seed=7, shift=1)).propagated is True
    assert seg.step(frame(seed=7, size=(60, 80))).propagated is False  # a new stream


def test_weights_round_trip_through_safetensors(tmp_path, seg):
    path = tmp_path / "two_stage.safetensors"
    save_weights(seg.net, path)
    other = NetworkSegmenter(tiny_config(), weights=path)
    seg.reset()
    a, b = seg.step(frame()), other.step(frame())
    np.testing.assert_array_equal(a.scene, b.scene)
    np.testing.assert_array_equal(a.stage2, b.stage2)
    from safetensors.torch import load_file
    prefixes = {k.split(".")[0] for k in load_file(str(path))}
    assert prefixes == {"stage1", "stage2", "flow"}


def test_missing_or_foreign_weights_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="no such weights file"):
        NetworkSegmenter(tiny_config(), weights=tmp_path / "nope.safetensors")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not safetensors")
    with pytest.raises(InputError, match="cannot read"):
        NetworkSegmenter(tiny_config(), weights=bad)


def test_bad_input_is_rejected_before_any_tensor_work(seg):
    rgb = np.zeros((90, 120, 3), np.uint8)
    with pytest.raises(InputError, match="differ in size"):
        Frame(rgb, np.ones((90, 100), np.float32), CameraIntrinsics.default())
    with pytest.raises(InputError, match="negative"):
        Frame(rgb, -np.ones((90, 120), np.float32), CameraIntrinsics.default())
    with pytest.raises(InputError, match="expected a Frame"):
        seg.step((rgb, np.ones((90, 120), np.float32)))
    with pytest.raises(InputError, match="backend"):
        NetworkSegmenter(tiny_config(), backend="tensorrt")


def test_bench_model_reports_every_part(tmp_path, capsys):
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(tiny_config()))
    assert main(["bench", "model", "--config", str(path), "--runs", "2", "--warmup", "0",
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"config", "backend", "precision", "resolution", "frame_size", "depth_encoding",
            "stage2_size", "median_ms", "fps", "back_half_ms", "loop_fps", "params", "device",
            "cpu", "torch_threads", "propagation", "flow_source"} == set(report)
    assert report["resolution"] == "96x72" and report["backend"] == "torch"
    assert report["precision"] == "fp32" and report["back_half_ms"] > 0
    assert report["loop_fps"] == pytest.approx(
        1000 / (report["median_ms"]["total"] + report["back_half_ms"]), rel=0.01, abs=0.006)
    assert set(report["cpu"]) == {"model", "cores", "avx512_vnni", "avx_vnni"}
    assert report["frame_size"] == "640x480" and report["stage2_size"] == "96x72"
    assert report["depth_encoding"] == "hha" and report["median_ms"]["encoding"] > 0  # compact


def test_bench_model_times_hha_and_the_roi_crop(tmp_path, capsys):
    cfg = tiny_config()
    cfg["model"]["depth_encoding"] = "hha"
    cfg["model"]["stage2"]["roi_crop"] = [64, 128]
    path = tmp_path / "hha.yaml"
    path.write_text(yaml.safe_dump(cfg))
    assert main(["bench", "model", "--config", str(path), "--runs", "2", "--warmup", "0",
                 "--frame-size", "320x240", "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (report["frame_size"], report["stage2_size"], report["depth_encoding"]) == (
        "320x240", "128x64", "hha")
    assert main(["bench", "model", "--config", str(path), "--frame-size", "640"]) == 2
    assert "--frame-size '640': expected WxH pixels" in capsys.readouterr().err
    assert set(report["median_ms"]) == set(PARTS) and report["median_ms"]["flow"] > 0
    p = report["params"]
    assert p["total"] == p["stage1"] + p["flow"] + p["stage2"] and p["flow"] > 0
    # fps is rounded to 2 decimals in the report
    assert report["fps"] == pytest.approx(1000 / report["median_ms"]["total"], rel=0.01, abs=0.006)


def test_fp16_runs_each_part_under_float16_autocast_close_to_float32(seg, capsys):
    import copy

    import torch

    half = NetworkSegmenter(tiny_config(), net=copy.deepcopy(seg.net), precision="fp16")
    casts = []
    original = half.net.encode1

    def encode1(*args):
        casts.append(torch.is_autocast_enabled("cpu"))
        return original(*args)

    half.net.encode1 = encode1
    seg.reset()
    for shift in range(3):
        a, b = seg.step(frame(shift=shift)), half.step(frame(shift=shift))
        assert b.scene.shape == a.scene.shape == (90, 120) and b.scene.dtype == np.uint8
        assert b.propagated == a.propagated == (shift > 0)
        assert (a.scene == b.scene).mean() > 0.9  # the same random weights, rounded
    assert casts == [True, True, True]
    with pytest.raises(InputError, match="precision 'bf16'"):
        NetworkSegmenter(tiny_config(), net=seg.net, precision="bf16")
    assert main(["bench", "model", "--backend", "onnxruntime", "--precision", "fp16"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("--precision fp16 runs under torch's float16 autocast: use "
                        "--backend torch (a GPU: --device cuda)") and "\n" not in err
