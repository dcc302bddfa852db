import pytest
import torch
import torch.nn.functional as F

from smallobstacle.frame import InputError
from smallobstacle.models.rednet import rednet
from smallobstacle.training.losses import downsample_labels, pyramid_loss


def five_outputs(b=2, c=4, h=32, w=48, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(b, c, h // s, w // s, generator=g) for s in (1, 2, 4, 8, 16)]


def target(b=2, c=4, h=32, w=48, seed=1):
    g = torch.Generator().manual_seed(seed)
    t = torch.randint(0, c, (b, h, w), generator=g)
    t[:, :5, :7] = 255  # ignored corner
    return t


def test_pyramid_loss_is_the_sum_of_five_cross_entropies_eq2():
    outs, t = five_outputs(), target()
    # nearest downsampling by an integer factor s picks every s-th pixel from the first
    manual = sum(F.cross_entropy(o, t[:, ::s, ::s], ignore_index=255)
                 for o, s in zip(outs, (1, 2, 4, 8, 16), strict=True))
    torch.testing.assert_close(pyramid_loss(outs, t), manual)
    assert pyramid_loss(outs, t) > 5 * 1.0  # 4 classes, random logits: each CE is > 1


def test_class_weights_match_weighted_cross_entropy():
    outs, t = five_outputs(), target()
    weight = torch.tensor([0.5, 1.0, 2.0, 3.0])
    manual = sum(F.cross_entropy(o, t[:, ::s, ::s], weight=weight, ignore_index=255)
                 for o, s in zip(outs, (1, 2, 4, 8, 16), strict=True))
    torch.testing.assert_close(pyramid_loss(outs, t, weight=weight), manual)


def test_ignored_pixels_do_not_count_and_an_all_ignored_map_adds_zero():
    out = torch.zeros(1, 2, 2, 2)
    out[0, 0, 0, 0] = 10.0  # confident, right on the one counted pixel
    t = torch.full((1, 2, 2), 255)
    t[0, 0, 0] = 0
    assert pyramid_loss([out], t).item() == pytest.approx(F.cross_entropy(
        out[:, :, :1, :1], t[:, :1, :1]).item())
    assert pyramid_loss([out], torch.full((1, 2, 2), 255)).item() == 0.0


def test_labels_downsample_nearest_without_blending():
    t = torch.tensor([[[0, 0, 7, 7], [0, 0, 7, 7], [255, 255, 3, 3], [255, 255, 3, 3]]])
    assert downsample_labels(t, (2, 2)).tolist() == [[[0, 7], [255, 3]]]
    assert downsample_labels(t, (3, 3)).dtype == torch.int64
    assert set(downsample_labels(t, (3, 3)).unique().tolist()) <= {0, 3, 7, 255}


def test_rednet_training_outputs_train_every_side_output():
    model = rednet("resnet18", 3).train()
    rgb, depth = torch.randn(2, 3, 64, 96), torch.rand(2, 1, 64, 96)
    t = torch.randint(0, 3, (2, 64, 96))
    pyramid_loss(model(rgb, depth), t).backward()
    for conv in (*model.side, model.final_up):
        assert conv.weight.grad is not None and conv.weight.grad.abs().sum() > 0


def test_bad_loss_inputs_are_input_errors():
    with pytest.raises(InputError, match="target"):
        pyramid_loss(five_outputs(), torch.zeros(2, 32, 48))
    with pytest.raises(InputError, match="does not match"):
        pyramid_loss(five_outputs(b=1), target())
    with pytest.raises(InputError, match="no outputs"):
        pyramid_loss([], target())


def test_not_road_loss_is_the_mean_negative_log_of_the_non_road_probability():
    import torch

    from smallobstacle.training.losses import not_road_loss

    logits = torch.tensor([[[[2.0, 0.0]], [[0.0, 0.0]], [[1.0, -1.0]]]], requires_grad=True)
    not_road = torch.tensor([[[True, False]]])           # (1, 1, 2): the first pixel only
    loss = not_road_loss(logits, not_road, road_class_ids=[0])
    p = torch.softmax(logits.detach()[0, :, 0, 0], 0)
    assert float(loss.detach()) == pytest.approx(float(-torch.log(1 - p[0])), rel=1e-6)
    loss.backward()
    assert logits.grad[0, 0, 0, 0] > 0                   # lowers the road logit there
    assert float(logits.grad[0, :, 0, 1].abs().sum()) == 0.0   # the other pixel: nothing
    # no pixel counted: 0, and pyramid outputs add
    assert float(not_road_loss(logits, torch.zeros_like(not_road), [0]).detach()) == 0.0
    two = not_road_loss([logits, logits], not_road, [0])
    assert float(two.detach()) == pytest.approx(2 * float(loss.detach()), rel=1e-6)
