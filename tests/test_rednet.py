import logging

import pytest
import torch
import torch.nn.functional as F
import torchvision
from safetensors.torch import save_file

from smallobstacle.frame import CameraIntrinsics, InputError
from smallobstacle.models.rednet import (
    FUSIONS,
    RedNet,
    hub_weight_file,
    load_backbone_weights,
    pad_to_multiple,
    rednet,
)

REFERENCE_REDNET_R50_PARAMS = 81_970_233  # JindongJiang/RedNet, RedNet(num_classes=37)


def n_params(model):
    return sum(p.numel() for p in model.parameters())


@pytest.fixture(scope="module")
def r18():
    torch.manual_seed(0)
    return rednet("resnet18", num_classes=6)


def inputs(b, h, w, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, 3, h, w, generator=g), torch.rand(b, 1, h, w, generator=g)


def test_resnet50_rednet_has_the_reference_parameter_count():
    n = n_params(rednet("resnet50", 37))
    assert n == 81_970_233
    assert abs(n - REFERENCE_REDNET_R50_PARAMS) <= 0.005 * REFERENCE_REDNET_R50_PARAMS


@pytest.mark.parametrize(("encoder", "classes", "expected"), [
    ("resnet34", 3, 76_452_751), ("resnet18", 3, 56_236_431), ("resnet18", 6, 56_238_750)])
def test_narrower_encoders_have_their_exact_parameter_counts(encoder, classes, expected):
    assert n_params(rednet(encoder, classes)) == expected


@pytest.mark.parametrize(("h", "w"), [(100, 130), (240, 320), (250, 333), (64, 64)])
def test_training_forward_gives_five_maps_at_1_2_4_8_16_of_the_input(r18, h, w):
    r18.train()
    outs = r18(*inputs(2, h, w))
    ceil = [(-(-h // s), -(-w // s)) for s in (1, 2, 4, 8, 16)]
    assert [tuple(o.shape) for o in outs] == [(2, 6, *hw) for hw in ceil]


@pytest.mark.parametrize(("h", "w"), [(100, 130), (240, 320), (250, 333)])
def test_eval_forward_gives_logits_at_the_input_size(r18, h, w):
    r18.eval()
    with torch.no_grad():
        out = r18(*inputs(1, h, w))
    assert out.shape == (1, 6, h, w)
    assert out.dtype == torch.float32


def test_odd_sizes_are_zero_padded_bottom_right_and_cropped_back(r18):
    r18.eval()
    rgb, depth = inputs(1, 100, 130)
    with torch.no_grad():
        out = r18(rgb, depth)
        padded = r18(F.pad(rgb, (0, 30, 0, 28)), F.pad(depth, (0, 30, 0, 28)))
    assert padded.shape == (1, 6, 128, 160)
    torch.testing.assert_close(out, padded[..., :100, :130])
    assert pad_to_multiple(rgb).shape == (1, 3, 128, 160)


def test_encode_returns_fused_features_at_strides_2_to_32(r18):
    r18.eval()
    with torch.no_grad():
        feats = r18.encode(*inputs(1, 100, 130))
    assert r18.channels == (64, 64, 128, 256, 512)
    assert [tuple(f.shape) for f in feats] == [
        (1, 64, 64, 80), (1, 64, 32, 40), (1, 128, 16, 20), (1, 256, 8, 10), (1, 512, 4, 5)]
    assert [tuple(s.shape) for s in r18.skip_features(feats)] == [
        tuple(f.shape) for f in feats[:4]]


def test_first_scale_is_the_sum_of_the_two_branches(r18):
    r18.eval()
    rgb, depth = inputs(1, 64, 96)
    with torch.no_grad():
        f0 = r18.encode(rgb, depth)[0]
        expected = r18.encoder_rgb.stage(0, rgb) + r18.encoder_depth.stage(0, depth)
    torch.testing.assert_close(f0, expected)
    assert r18.encoder_depth.conv1.weight.shape == (64, 1, 7, 7)


def test_decode_with_own_skips_equals_forward_and_other_skips_change_it(r18):
    r18.eval()
    rgb, depth = inputs(1, 96, 128)
    with torch.no_grad():
        feats = r18.encode(rgb, depth)
        own = r18.decode(feats, skips=r18.skip_features(feats))[0]
        zeros = r18.decode(feats, skips=[torch.zeros_like(s) for s in feats[:4]])[0]
        # the skips are all that is taken from `features` besides the deepest map
        other = r18.encode(*inputs(1, 96, 128, seed=1))
        mixed = r18.decode([*other[:4], feats[4]], skips=feats[:4])[0]
        forward = r18(rgb, depth)
    torch.testing.assert_close(own, forward)
    torch.testing.assert_close(mixed, forward)
    assert (zeros - forward).abs().max() > 1e-3


def test_decode_side_outputs_and_crop(r18):
    r18.eval()
    with torch.no_grad():
        feats = r18.encode(*inputs(1, 100, 130))
        outs = r18.decode(feats, size=(100, 130), side_outputs=True)
        uncropped = r18.decode(feats)
    assert [tuple(o.shape[-2:]) for o in outs] == [(100, 130), (50, 65), (25, 33), (13, 17),
                                                    (7, 9)]
    assert len(uncropped) == 1 and uncropped[0].shape == (1, 6, 128, 160)


def test_bad_tensor_inputs_are_input_errors(r18):
    rgb, depth = inputs(1, 64, 64)
    with pytest.raises(InputError, match="rgb must be"):
        r18(torch.randn(1, 4, 64, 64), depth)
    with pytest.raises(InputError, match="depth must be"):
        r18(rgb, torch.rand(1, 3, 64, 64))
    with pytest.raises(InputError, match="differ"):
        r18(rgb, torch.rand(1, 1, 64, 32))
    with pytest.raises(InputError, match="float"):
        r18(rgb.to(torch.uint8), depth)
    with pytest.raises(InputError, match="4 skip"):
        r18.decode(r18.encode(rgb, depth), skips=[])
    with pytest.raises(InputError, match="encoder"):
        rednet("vgg16")
    with pytest.raises(InputError, match="fusion"):
        rednet("resnet18", fusion="concat")


def test_a_new_fusion_plugs_in_without_touching_the_encoder(monkeypatch):
    class MaxFusion(torch.nn.Module):
        def __init__(self, channels):
            super().__init__()

        def forward(self, rgb, depth):
            return torch.maximum(rgb, depth)

    monkeypatch.setitem(FUSIONS, "max", MaxFusion)
    model = rednet("resnet18", 3, fusion="max").eval()
    rgb, depth = inputs(1, 64, 64)
    with torch.no_grad():
        f0 = model.encode(rgb, depth)[0]
        expected = torch.maximum(model.encoder_rgb.stage(0, rgb),
                                 model.encoder_depth.stage(0, depth))
    torch.testing.assert_close(f0, expected)


# ------------------------------------------------------------------ ImageNet initialisation
def fake_imagenet_state():
    torch.manual_seed(3)
    return torchvision.models.resnet18(weights=None).state_dict()


def assert_loaded(model, state):
    for k, v in model.encoder_rgb.state_dict().items():
        torch.testing.assert_close(v, state[k], rtol=0, atol=0)
    depth = model.encoder_depth.state_dict()
    torch.testing.assert_close(depth["conv1.weight"],
                               state["conv1.weight"].mean(dim=1, keepdim=True))
    torch.testing.assert_close(depth["layer3.1.conv2.weight"], state["layer3.1.conv2.weight"])


@pytest.mark.parametrize("fmt", ["pth", "safetensors"])
def test_backbone_weights_from_a_torchvision_file(tmp_path, fmt):
    state = fake_imagenet_state()
    path = tmp_path / f"resnet18-f37072fd.{fmt}"
    if fmt == "pth":
        torch.save(state, path)
    else:
        save_file({k: v.contiguous() for k, v in state.items()}, str(path))
    model = rednet("resnet18", 6, backbone_weights=path)
    assert_loaded(model, state)


def test_backbone_weights_from_the_hub_cache_or_scratch_with_a_notice(tmp_path, monkeypatch,
                                                                      caplog):
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))
    model = RedNet("resnet18", 6)
    with caplog.at_level(logging.WARNING):
        assert load_backbone_weights(model, "hub") is False
    assert "training from scratch" in caplog.text
    state = fake_imagenet_state()
    (tmp_path / "checkpoints").mkdir()
    torch.save(state, tmp_path / "checkpoints" / "resnet18-f37072fd.pth")
    assert hub_weight_file("resnet18") == tmp_path / "checkpoints" / "resnet18-f37072fd.pth"
    assert load_backbone_weights(model, "hub") is True
    assert_loaded(model, state)


def test_bad_backbone_weight_files_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="no such backbone weight file"):
        rednet("resnet18", 6, backbone_weights=tmp_path / "missing.pth")
    r34 = tmp_path / "resnet34.pth"
    torch.save(torchvision.models.resnet34(weights=None).state_dict(), r34)
    with pytest.raises(InputError, match="not a torchvision resnet18 state dict"):
        rednet("resnet18", 6, backbone_weights=r34)
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="cannot read weights"):
        rednet("resnet18", 6, backbone_weights=junk)
    text = tmp_path / "file.txt"
    text.write_text("hello weights\n")  # pickle fails on it with a bare opcode, "104"
    with pytest.raises(InputError, match="cannot read weights: not a torch .pth or "
                                         ".safetensors file"):
        rednet("resnet18", 6, backbone_weights=text)


# ----------------------------------------------------------------------- model config
def test_bundled_model_sections_give_the_papers_and_the_compact_networks():
    from smallobstacle.config import load_config
    from smallobstacle.models.config import model_config

    paper, compact = model_config(load_config("paper")), model_config(load_config("compact"))
    assert (paper.stage1.encoder, paper.stage2.encoder, paper.size) == ("resnet50", "resnet34",
                                                                       (480, 640))
    assert (paper.stage1_classes, paper.stage2_classes) == (6, 3)
    assert paper.stage1.decoder_blocks == (6, 4, 3, 3, 3)
    assert n_params(paper.build_stage(2)) == 76_452_751
    # compact: a lighter encoder for stage 1 (the road) than for stage 2 (the obstacles),
    # one stage 1 for indoor and outdoor scenes (6 + 7 classes)
    assert (compact.stage1.encoder, compact.stage2.encoder, compact.size) == (
        "mobilenet_v3_small", "efficientnet_lite0", (240, 320))
    assert compact.stage2.backbone_weights == "imagenet"
    stage1, stage2 = compact.build_stage(1), compact.build_stage(2)
    assert stage1.num_classes == 13 and stage1.channels == (16, 16, 24, 48, 576)
    assert stage2.num_classes == 3 and stage2.channels == (16, 24, 40, 112, 320)
    # HHA: the depth stems take 3 channels, 2 x 16 x 3 x 3 = 288 and 2 x 32 x 3 x 3 = 576
    # weights more than depth's 2_134_105 and 6_174_807
    assert compact.depth_encoding == "hha"
    assert (n_params(stage1), n_params(stage2)) == (2_134_393, 6_175_383)
    # a 5 cm obstacle 3 m away still covers several pixels at the compact resolution
    fx = CameraIntrinsics.default(compact.width, compact.height).fx
    assert fx * 0.05 / 3.0 == pytest.approx(4.375)


def test_model_section_errors_are_input_errors():
    from smallobstacle.models.config import model_config

    for section, message in [({"model": {"depth": 1}}, "unknown keys"),
                             ({"model": {"stage1": {"encoder": "vgg"}}}, "encoder"),
                             ({"model": {"stage1": {"decoder_blocks": [1, 1]}}}, "5 numbers"),
                             ({"model": {"scene": "moon"}}, "scene"),
                             ({"model": {"max_depth": 0}}, "positive")]:
        with pytest.raises(InputError, match=message):
            model_config(section)
    assert model_config({"model": {"flow": {"a": 1}}}).flow == {"a": 1}


# ------------------------------------------------------------------ compact encoders
@pytest.mark.parametrize(("encoder", "channels"), [
    ("mobilenet_v3_small", (16, 16, 24, 48, 576)), ("mobilenet_v3_large", (16, 24, 40, 112, 960))])
def test_mobilenet_branches_tap_the_same_five_strides(encoder, channels):
    model = rednet(encoder, 3, decoder_channels=(64, 32, 32, 16, 16), decoder_blocks=(1,) * 5)
    assert model.channels == channels
    model.train()
    outs = model(*inputs(2, 100, 130))
    assert [tuple(o.shape[-2:]) for o in outs] == [(100, 130), (50, 65), (25, 33), (13, 17),
                                                    (7, 9)]
    model.eval()
    with torch.no_grad():
        feats = model.encode(*inputs(1, 96, 128))
    assert [tuple(f.shape) for f in feats] == [
        (1, c, 96 // 2 ** (i + 1), 128 // 2 ** (i + 1)) for i, c in enumerate(channels)]


def test_mobilenet_backbone_weights_average_the_first_conv_for_depth(tmp_path):
    torch.manual_seed(4)
    state = torchvision.models.mobilenet_v3_small(weights=None).state_dict()
    path = tmp_path / "mobilenet_v3_small-047dcff4.pth"
    torch.save(state, path)
    model = rednet("mobilenet_v3_small", 3, backbone_weights=path)
    for k, v in model.encoder_rgb.state_dict().items():
        torch.testing.assert_close(v, state[k], rtol=0, atol=0)
    torch.testing.assert_close(model.encoder_depth.state_dict()["features.0.0.weight"],
                               state["features.0.0.weight"].mean(dim=1, keepdim=True))


def test_backbone_weights_from_a_folder_of_torchvision_files(tmp_path, caplog):
    state = fake_imagenet_state()
    torch.save(state, tmp_path / "resnet18-f37072fd.pth")
    model = rednet("resnet18", 6, backbone_weights=tmp_path)   # found by torchvision's name
    assert_loaded(model, state)
    with caplog.at_level(logging.WARNING):                     # no resnet34 file there
        assert load_backbone_weights(RedNet("resnet34", 3), tmp_path) is False
    assert "training from scratch" in caplog.text
