"""ONNX export (opset >= 17) and the onnxruntime backend: parity with torch within 1e-4."""

import json

import cv2
import numpy as np
import onnx
import pytest
import torch

from smallobstacle.cli import main
from smallobstacle.config import load_config
from smallobstacle.export import GRAPHS, OrtBackend, export_onnx, net_fingerprint, parity
from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.models.config import model_config
from smallobstacle.segmenters.network import NetworkSegmenter, build_two_stage, save_weights

SIZE = (96, 128)  # (h, w)


def tiny_config() -> dict:
    cfg = load_config("compact")  # MobileNetV3-Small stage 1, -Large stage 2
    cfg["model"].update(width=SIZE[1], height=SIZE[0])
    return cfg


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    torch.manual_seed(0)
    net = build_two_stage(model_config(tiny_config()))
    out = tmp_path_factory.mktemp("onnx")
    manifest = export_onnx(net, SIZE, out)
    return net, out, manifest


def test_four_graphs_with_opset_17_and_a_manifest(exported):
    _, out, manifest = exported
    assert set(manifest["graphs"]) == set(GRAPHS) and manifest["size"] == list(SIZE)
    for name in GRAPHS:
        model = onnx.load(str(out / f"{name}.onnx"))
        onnx.checker.check_model(model)
        assert max(o.version for o in model.opset_import if o.domain in ("", "ai.onnx")) >= 17
        assert [i.name for i in model.graph.input] == manifest["graphs"][name]["inputs"]
    assert json.loads((out / "manifest.json").read_text()) == manifest


def test_onnxruntime_logits_equal_torch_within_1e_4(exported):
    net, out, _ = exported
    diffs = parity(net, out, seed=1)
    assert set(diffs) == {"stage1", "flow", "stage2"}
    assert max(diffs.values()) <= 1e-4, diffs


def test_onnxruntime_segmenter_matches_torch_frame_by_frame(exported, tmp_path):
    net, out, _ = exported
    weights = tmp_path / "w.safetensors"
    save_weights(net, weights)
    by_torch = NetworkSegmenter(tiny_config(), weights=weights)
    by_ort = NetworkSegmenter(tiny_config(), weights=weights, backend="onnxruntime", onnx_dir=out)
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
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == sorted(
        [f"{g}.onnx" for g in GRAPHS] + ["manifest.json"])
    assert main(["export", "--config", str(path), "--weights", str(tmp_path / "x.safetensors"),
                 "--out", str(tmp_path / "o2")]) == 2
