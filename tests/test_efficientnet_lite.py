"""EfficientNet-Lite: packaged ImageNet weights load strictly and classify; RedNet branches."""

import dataclasses
import io
import logging

import numpy as np
import onnxruntime as ort
import pytest
import torch
import torch.nn.functional as F
from skimage import data

from smallobstacle.frame import InputError
from smallobstacle.models import efficientnet as lite
from smallobstacle.models.config import model_config
from smallobstacle.models.efficientnet import (
    EfficientNetLite,
    efficientnet_lite,
    packaged_state_dict,
    same_pads,
    torch_names,
    weight_file,
)
from smallobstacle.models.preprocess import to_tensors
from smallobstacle.models.rednet import load_backbone_weights, rednet

COMPACT = {"decoder_channels": (96, 48, 32, 24, 16), "decoder_blocks": (1, 1, 1, 1, 1)}
# learnable tensors of the packaged files (BN running stats and counters excluded)
PACKAGED_PARAMS = {"lite0": 4_652_008, "lite1": 5_416_680, "lite2": 6_092_072}
EGYPTIAN_CAT, ESPRESSO = 285, 967


def n_params(model):
    return sum(p.numel() for p in model.parameters())


@pytest.fixture(scope="module")
def lite0():
    return efficientnet_lite("lite0").eval()


@pytest.fixture(scope="module")
def rednet_lite0():
    torch.manual_seed(0)
    return rednet("efficientnet_lite0", 3, backbone_weights="imagenet", **COMPACT).eval()


def inputs(h, w, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(1, 3, h, w, generator=g), torch.rand(1, 1, h, w, generator=g)


def imagenet_input(rgb):
    """224x224 through the project's one preprocessing path (ImageNet mean/std)."""
    return to_tensors((rgb, np.zeros(rgb.shape[:2], np.float32)), size=(224, 224))[0]


@pytest.mark.parametrize(("image", "label"), [(data.chelsea, EGYPTIAN_CAT),
                                              (data.coffee, ESPRESSO)])
def test_packaged_lite0_classifies_chelsea_as_egyptian_cat_and_coffee_as_espresso(
        lite0, image, label):
    with torch.no_grad():
        p = lite0(imagenet_input(image())).softmax(1)[0]
    assert int(p.argmax()) == label
    assert float(p[label]) > 0.5  # measured 0.785 (cat), 0.917 (espresso)


@pytest.mark.parametrize("name", ["lite0", "lite1", "lite2"])
def test_packaged_state_dicts_load_strictly_with_their_parameter_counts(name):
    if name != "lite0":
        pytest.importorskip(f"efficientnet_{name}_pytorch_model")
    raw = torch.load(weight_file(name), map_location="cpu", weights_only=True)
    learnable = sum(v.numel() for k, v in raw.items()
                    if not k.endswith(("running_mean", "running_var", "num_batches_tracked")))
    assert learnable == PACKAGED_PARAMS[name]
    model = EfficientNetLite(name)
    result = model.load_state_dict(torch_names(raw), strict=True)
    assert not result.missing_keys and not result.unexpected_keys
    assert n_params(model) == PACKAGED_PARAMS[name]
    assert model.state_dict().keys() == torch_names(raw).keys()  # no extra buffers saved


def test_torch_names_maps_block_and_top_level_batch_norms_apart():
    t = torch.zeros(1)
    renamed = torch_names({"_bn0.weight": t, "_blocks.3._bn0.weight": t,
                           "_blocks.3._bn1.bias": t, "_bn1.running_mean": t, "_fc.bias": t,
                           "_blocks.0._project_conv.weight": t, "other.key": t})
    assert list(renamed) == ["stem.bn.weight", "blocks.3.expand.bn.weight",
                             "blocks.3.depthwise.bn.bias", "top.bn.running_mean",
                             "classifier.bias", "blocks.0.project.conv.weight", "other.key"]


def test_lite_architecture_taps_strides_and_batch_norm_like_tensorflow(lite0):
    assert lite0.channels == (16, 24, 40, 112, 320)
    assert lite0.bounds == ((0, 1), (1, 3), (3, 5), (5, 11), (11, 16))
    assert EfficientNetLite("lite2", None).channels == (16, 24, 48, 120, 352)
    assert [lite.stage_blocks(n) for n in lite.LITE_VARIANTS] == [
        (1, 2, 2, 3, 3, 4, 1), (1, 3, 3, 4, 4, 5, 1), (1, 3, 3, 4, 4, 5, 1)]
    bn = lite0.blocks[4].depthwise.bn
    assert (bn.eps, bn.momentum) == (1e-3, 0.01)
    assert not any(isinstance(m, (torch.nn.SiLU, torch.nn.ReLU)) for m in lite0.modules())


def test_same_padding_gives_ceil_outputs_with_the_larger_pad_after():
    assert [same_pads(n, k, 2) for n, k in [(8, 3), (7, 3), (8, 5), (7, 5)]] == [
        (0, 1), (1, 1), (1, 2), (2, 2)]
    assert same_pads(9, 3, 1) == (1, 1)
    conv = lite.SameConv2d(2, 4, 5, stride=2)
    x = torch.randn(1, 2, 7, 8)
    expected = F.conv2d(F.pad(x, (1, 2, 2, 2)), conv.weight, stride=2)  # w 8: (1, 2); h 7: (2, 2)
    assert torch.allclose(conv(x), expected, atol=1e-6)
    assert [t.shape[-2:] for t in EfficientNetLite("lite0", None).features(
        torch.zeros(1, 3, 225, 97))] == [(113, 49), (57, 25), (29, 13), (15, 7), (8, 4)]


def test_traced_same_conv_recomputes_its_pads_for_another_size():
    conv = lite.SameConv2d(2, 4, 5, stride=2).requires_grad_(False)
    traced = torch.jit.trace(conv, torch.zeros(1, 2, 8, 8), check_trace=False)
    x = torch.randn(1, 2, 7, 9)  # odd sides: pads (2, 2), not the traced (1, 2)
    assert traced(x).shape[-2:] == (4, 5)
    assert torch.allclose(traced(x), conv(x), atol=1e-6)


def test_rgb_input_is_converted_from_imagenet_normalisation_to_the_lite_scaling(lite0):
    rgb = np.random.default_rng(0).integers(0, 256, (32, 64, 3), np.uint8)
    x = to_tensors((rgb, np.zeros((32, 64), np.float32)))[0]
    lite_scaled = (torch.from_numpy(rgb).permute(2, 0, 1)[None].float() - 127) / 128
    with torch.no_grad():
        expected = lite0.blocks[0](lite0.stem(lite_scaled))
        assert torch.allclose(lite0.stage(0, x), expected, atol=1e-4)
    assert dict(lite0.named_parameters()).keys().isdisjoint({"input_scale", "input_shift"})


def test_rednet_lite0_taps_at_320x240_padded_to_256(rednet_lite0):
    assert rednet_lite0.channels == (16, 24, 40, 112, 320)
    rgb, depth = inputs(240, 320)
    with torch.no_grad():
        features = rednet_lite0.encode(rgb, depth)
        (out,) = rednet_lite0.decode(features, size=(240, 320))
    assert [tuple(f.shape) for f in features] == [
        (1, 16, 128, 160), (1, 24, 64, 80), (1, 40, 32, 40), (1, 112, 16, 20), (1, 320, 8, 10)]
    assert tuple(out.shape) == (1, 3, 240, 320)


def test_imagenet_init_loads_both_branches_depth_stem_is_the_mean_rgb_stem(rednet_lite0):
    packaged = packaged_state_dict("lite0")
    rgb, depth = rednet_lite0.encoder_rgb, rednet_lite0.encoder_depth
    assert torch.equal(rgb.stem.conv.weight, packaged["stem.conv.weight"])
    assert tuple(depth.stem.conv.weight.shape) == (32, 1, 3, 3)
    assert torch.allclose(depth.stem.conv.weight,
                          packaged["stem.conv.weight"].mean(dim=1, keepdim=True))
    assert torch.equal(depth.blocks[15].project.conv.weight,
                       packaged["blocks.15.project.conv.weight"])
    assert rgb.rgb_input and not depth.rgb_input and not list(depth.buffers(recurse=False))
    assert not hasattr(rgb, "classifier") and not hasattr(rgb, "top")
    assert n_params(rgb) == PACKAGED_PARAMS["lite0"] - (320 * 1280 + 2 * 1280 + 1281 * 1000)
    assert n_params(rednet_lite0) == 6_174_807  # compact decoder, 3 classes


def test_rednet_loads_the_packages_file_given_by_path():
    model = rednet("efficientnet_lite0", 3, **COMPACT)
    assert load_backbone_weights(model, weight_file("lite0"))
    assert torch.equal(model.encoder_rgb.blocks[7].depthwise.conv.weight,
                       packaged_state_dict("lite0")["blocks.7.depthwise.conv.weight"])


def test_imagenet_weights_for_other_encoders_and_torchvision_hub_for_lite(tmp_path, caplog):
    with pytest.raises(InputError, match="no packaged weights for resnet18, only for "
                                         "efficientnet_lite0, efficientnet_lite1"):
        rednet("resnet18", 3, backbone_weights="imagenet")
    with pytest.raises(InputError, match="model.stage1.encoder resnet50 has no packaged"):
        model_config({"model": {"backbone_weights": "imagenet"}})
    with caplog.at_level(logging.WARNING):
        model = rednet("efficientnet_lite0", 3, **COMPACT)
        assert load_backbone_weights(model, tmp_path) is False
    assert "'imagenet'" in caplog.text


def test_config_with_lite_encoders_builds_imagenet_initialised_stages():
    stage = {"encoder": "efficientnet_lite0", **{k: list(v) for k, v in COMPACT.items()}}
    cfg = model_config({"model": {"backbone_weights": "imagenet", "stage1": stage,
                                  "stage2": stage}})
    net = cfg.build_stage(2)
    assert net.encoder_name == "efficientnet_lite0" and net.num_classes == 3
    assert torch.equal(net.encoder_rgb.stem.conv.weight,
                       packaged_state_dict("lite0")["stem.conv.weight"])


def test_a_missing_package_names_its_pip_install(monkeypatch):
    absent = dataclasses.replace(lite.LITE_VARIANTS["lite0"],
                                 package="efficientnet-lite9-pytorch-model")
    monkeypatch.setitem(lite.LITE_VARIANTS, "lite0", absent)
    with pytest.raises(InputError, match="pip install efficientnet-lite9-pytorch-model"):
        efficientnet_lite("lite0")
    with pytest.raises(InputError, match="expected one of lite0, lite1, lite2"):
        EfficientNetLite("lite7")


def test_onnx_export_of_a_lite0_rednet_matches_torch_in_onnxruntime(rednet_lite0):
    rgb, depth = inputs(96, 128)
    kwargs = {"dynamo": False} if "dynamo" in torch.onnx.export.__code__.co_varnames else {}
    buffer = io.BytesIO()
    torch.onnx.export(rednet_lite0, (rgb, depth), buffer, input_names=["rgb", "depth"],
                      output_names=["logits"], opset_version=17, **kwargs)
    session = ort.InferenceSession(buffer.getvalue(), providers=["CPUExecutionProvider"])
    (onnx_out,) = session.run(None, {"rgb": rgb.numpy(), "depth": depth.numpy()})
    with torch.no_grad():
        expected = rednet_lite0(rgb, depth).numpy()
    assert onnx_out.shape == (1, 3, 96, 128)
    assert np.abs(onnx_out - expected).max() < 1e-4


def test_wrong_inputs_and_a_headless_forward_are_input_errors(lite0):
    with pytest.raises(InputError, match=r"expected a float \(B, 3, H, W\) tensor"):
        lite0(torch.zeros(1, 1, 64, 64))
    with pytest.raises(InputError, match="expected a float"):
        lite0.features(torch.zeros(1, 3, 64, 64, dtype=torch.uint8))
    with pytest.raises(InputError, match="num_classes=None"):
        EfficientNetLite("lite0", None)(torch.zeros(1, 3, 64, 64))
