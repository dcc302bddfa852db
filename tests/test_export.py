"""ONNX export (opset >= 17) and the onnxruntime backend: parity with torch within 1e-4."""

import json

import cv2
import numpy as np
import onnx
import pytest
import torch

from smallobstacle.cli import main
from smallobstacle.config import load_config
from smallobstacle.deployment.export import (
    GRAPHS,
    OrtBackend,
    export_onnx,
    net_fingerprint,
    parity,
    randomize_flow_heads,
)
from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.models.config import model_config
from smallobstacle.segmenters.network import NetworkSegmenter, build_two_stage, save_weights

SIZE = (96, 128)  # (h, w)


def tiny_config() -> dict:
    cfg = load_config("compact")  # MobileNetV3-Small stage 1, -Large stage 2
    cfg["model"].update(width=SIZE[1], height=SIZE[0])
    cfg["model"]["stage2"]["roi_crop"] = None  # the tests that crop set it
    return cfg


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    torch.manual_seed(0)
    net = build_two_stage(model_config(tiny_config()))
    randomize_flow_heads(net, seed=0)  # a fresh FlowNet's flow is 0 and its scale 1
    out = tmp_path_factory.mktemp("onnx")
    manifest = export_onnx(net, SIZE, out)
    return net, out, manifest


def test_four_graphs_with_opset_17_and_a_manifest(exported):
    net, out, manifest = exported
    assert not any(m.training for m in net.modules())  # the export leaves it in eval mode
    assert set(manifest["graphs"]) == set(GRAPHS) and manifest["size"] == list(SIZE)
    for name in GRAPHS:
        model = onnx.load(str(out / f"{name}.onnx"))
        onnx.checker.check_model(model)
        assert max(o.version for o in model.opset_import if o.domain in ("", "ai.onnx")) >= 17
        assert [i.name for i in model.graph.input] == manifest["graphs"][name]["inputs"]
    assert json.loads((out / "manifest.json").read_text()) == manifest


def test_randomized_heads_give_a_flow_and_scale_that_move_the_features(exported):
    from smallobstacle.models.rednet import pad_to_multiple

    net, _, _ = exported
    g = torch.Generator().manual_seed(3)
    rgb_c, rgb_p = torch.randn(2, 1, 3, *SIZE, generator=g)
    with torch.no_grad():
        flow, scales = net.flow(pad_to_multiple(rgb_c), pad_to_multiple(rgb_p))
        prev = net.encode1(rgb_p, torch.rand(1, net.stage1.depth_channels, *SIZE, generator=g))
        skips, _ = net.propagate(rgb_c, rgb_p, prev)
    # flow on the 1/4 grid: 0.5-3 px there (2-12 px of the input), not the zero of a new net
    assert 0.5 < float(flow.abs().max()) < 3.0
    assert float(flow.std()) > 0.05  # varies over the image: bilinear weights, not a shift
    assert len(scales) == 4 and all(0.7 < float(s.min()) < 0.95 and 1.05 < float(s.max()) < 1.4
                                    for s in scales)
    for warped, before in zip(skips, prev[:4], strict=True):  # grid_sample really moved them
        assert float((warped - before).abs().max()) > 0.1 * float(before.abs().max())
    fresh = build_two_stage(model_config(tiny_config()))
    with torch.no_grad():
        zero, ones = fresh.flow(pad_to_multiple(rgb_c), pad_to_multiple(rgb_p))
    assert float(zero.abs().max()) == 0.0 and all(bool((s == 1).all()) for s in ones)


def test_onnxruntime_folds_every_pad_before_a_convolution_into_it(exported, tmp_path):
    """EfficientNet-Lite's "SAME" pads (stage 2) are Pad nodes without torch's empty
    constant_value input, so onnxruntime's Pad fusion takes them into the Conv."""
    import onnxruntime as ort

    _, out, _ = exported
    model = onnx.load(str(out / "stage2.onnx"))
    consumers = {i: n.op_type for n in model.graph.node for i in n.input}
    pads = [n for n in model.graph.node if n.op_type == "Pad"]
    before_conv = [n for n in pads if consumers[n.output[0]] == "Conv"]
    assert len(before_conv) >= 8 and all("" not in n.input for n in pads)
    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED
    options.optimized_model_filepath = str(tmp_path / "optimized.onnx")
    ort.InferenceSession(str(out / "stage2.onnx"), options, providers=["CPUExecutionProvider"])
    left = [n for n in onnx.load(options.optimized_model_filepath).graph.node
            if n.op_type == "Pad"]
    assert len(left) == len(pads) - len(before_conv)


def test_onnxruntime_logits_equal_torch_within_1e_4_with_a_non_trivial_flow(exported):
    net, out, _ = exported
    report = parity(net, out, seed=1)
    diffs, magnitude = report["max_abs_diff"], report["compared_magnitude"]
    assert set(diffs) == {"stage1", "flow", "stage2"}
    assert set(magnitude) == {"flow", "skips", "stage1", "stage2"}
    assert max(diffs.values()) <= 1e-4, diffs
    assert 2.0 < magnitude["flow"] < 20.0  # input pixels: the warp was exercised
    assert magnitude["stage1"] > 1e-3 and magnitude["stage2"] > 1e-3


def test_onnxruntime_segmenter_matches_torch_frame_by_frame(exported, tmp_path):
    net, out, _ = exported
    weights = tmp_path / "w.safetensors"
    save_weights(net, weights)
    cfg = tiny_config()  # the random flow explains no real motion: propagate whatever its
    cfg["model"]["flow"]["scene_cut"] = 1.0  # error, so the warp runs on both backends
    by_torch = NetworkSegmenter(cfg, weights=weights)
    by_ort = NetworkSegmenter(cfg, weights=weights, backend="onnxruntime", onnx_dir=out)
    rng = np.random.default_rng(0)  # a smooth scene: panning it is not a scene cut
    base = cv2.resize(rng.integers(0, 256, (12, 18, 3), dtype=np.uint8), (144, 96))
    depth = rng.uniform(0.5, 5, (96, 128)).astype(np.float32)
    for shift in (0, 2, 4):
        f = Frame(np.ascontiguousarray(base[:, shift:shift + 128]), depth,
                  CameraIntrinsics.default(128, 96))
        a, b = by_torch.step(f), by_ort.step(f)
        assert a.propagated == b.propagated == (shift > 0)
        # argmax of logits equal within 1e-4 agrees except at exact ties
        assert (a.scene != b.scene).mean() < 1e-3 and (a.stage2 != b.stage2).mean() < 1e-3


def test_export_directory_must_match_the_config_size(exported):
    net, out, _ = exported
    with pytest.raises(InputError, match="exported for"):
        OrtBackend.from_net(net, (64, 64), onnx_dir=out)
    with pytest.raises(InputError, match="not an export directory"):
        OrtBackend(out / "missing")


def test_export_directory_is_reused_only_for_the_network_it_was_exported_from(exported,
                                                                              tmp_path):
    net, out, manifest = exported
    assert manifest["fingerprint"] == net_fingerprint(net, SIZE)
    assert len(manifest["fingerprint"]) == 64
    assert OrtBackend.from_net(net, SIZE, onnx_dir=out).manifest == manifest  # same net
    other = build_two_stage(model_config(tiny_config()))
    other.load_state_dict(net.state_dict())
    assert net_fingerprint(other, SIZE) == manifest["fingerprint"]
    with torch.no_grad():
        next(other.parameters()).view(-1)[0] += 1e-3  # one weight differs
    assert net_fingerprint(other, SIZE) != manifest["fingerprint"]
    with pytest.raises(InputError, match="exported from another network"):
        OrtBackend.from_net(other, SIZE, onnx_dir=out)
    other.load_state_dict(net.state_dict())
    other.road_class_ids = [0, 1]  # same weights, other road classes
    with pytest.raises(InputError, match="exported from another network"):
        OrtBackend.from_net(other, SIZE, onnx_dir=out)
    old = tmp_path / "old"  # an export without a fingerprint (an older version's)
    old.mkdir()
    for name in GRAPHS:
        (old / f"{name}.onnx").write_bytes((out / f"{name}.onnx").read_bytes())
    (old / "manifest.json").write_text(json.dumps(
        {k: v for k, v in manifest.items() if k != "fingerprint"}))
    with pytest.raises(InputError, match="exported from another network"):
        OrtBackend.from_net(net, SIZE, onnx_dir=old)
    assert (old / "manifest.json").read_text().find("fingerprint") == -1  # left untouched


def test_export_command_writes_graphs_and_reports_parity(tmp_path, capsys):
    import yaml
    cfg = tiny_config()
    cfg["model"].update(width=64, height=64)
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(cfg))
    assert main(["export", "--config", str(path), "--out", str(tmp_path / "o"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["opset"] >= 17 and report["size"] == [64, 64]
    assert max(report["max_abs_diff"].values()) <= 1e-4
    assert set(report["compared_magnitude"]) == {"flow", "skips", "stage1", "stage2"}
    assert report["compared_magnitude"]["flow"] > 1.0  # random heads: no identity warp
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == sorted(
        [f"{g}.onnx" for g in GRAPHS] + ["manifest.json"])
    assert main(["export", "--config", str(path), "--weights", str(tmp_path / "x.safetensors"),
                 "--out", str(tmp_path / "o2")]) == 2


def test_export_out_onto_a_file_or_below_one_is_one_line_and_exit_2(tmp_path, capsys):
    import yaml
    cfg = tiny_config()
    cfg["model"].update(width=64, height=64)
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(cfg))
    existing = tmp_path / "notes.txt"
    existing.write_text("keep me")
    for out, problem in [(existing, "is an existing file; the export needs a folder"),
                         (existing / "sub", "cannot write the export folder: Not a directory")]:
        assert main(["export", "--config", str(path), "--out", str(out), "--json"]) == 2
        captured = capsys.readouterr()
        assert captured.out == ""
        lines = [line for line in captured.err.splitlines() if "error:" in line]
        assert lines == [f"smallobstacle export: error: {out}: {problem}"], captured.err
    assert existing.read_text() == "keep me"


@pytest.mark.slow
def test_paper_config_full_resolution_parity_with_a_non_trivial_flow(tmp_path):
    """The paper's network (ResNet-50 / ResNet-34, 640x480): minutes on two cores."""
    torch.manual_seed(0)
    mc = model_config(load_config("paper"))
    net = build_two_stage(mc)
    randomize_flow_heads(net, seed=0)
    export_onnx(net, mc.size, tmp_path)
    report = parity(net, tmp_path, seed=0)
    diffs, magnitude = report["max_abs_diff"], report["compared_magnitude"]
    assert magnitude["flow"] > 2.0, magnitude
    # Random ResNet logits reach ~1e4: float32 rounding then exceeds 1e-4 absolute, so
    # the bound is 1e-4 or 1e-5 of the largest value compared, whichever is larger.
    for part, size in (("stage1", "stage1"), ("stage2", "stage2"), ("flow", "skips")):
        assert diffs[part] <= max(1e-4, 1e-5 * magnitude[size]), report
