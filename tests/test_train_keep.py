"""train --keep: where a label is 255, the outputs are pulled towards the starting model's."""

import copy
import csv
import json
from argparse import Namespace

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from test_train_ignore import _samples
from tinyconfig import SIZE, tiny_config

from smallobstacle.cli import main
from smallobstacle.commands.adapt import _train_args
from smallobstacle.labels import IGNORE, OBSTACLE, OTHERS, ROAD
from smallobstacle.models.config import model_config
from smallobstacle.segmenters.network import build_two_stage, load_model
from smallobstacle.training.losses import beyond_road, keep_loss
from smallobstacle.training.trainer import TrainStep, normalise_depth, to_batch, train_config


# -------------------------------------------------------------------------- the loss
def test_keep_loss_is_the_mean_kl_divergence_over_the_masked_pixels():
    torch.manual_seed(0)
    student = torch.randn(2, 3, 4, 5, requires_grad=True)
    teacher = torch.randn(2, 3, 4, 5)
    mask = torch.zeros(2, 4, 5, dtype=torch.bool)
    mask[0, :2] = True
    mask[1, 3, 1:4] = True                              # 10 + 3 pixels
    loss = keep_loss(student, teacher, mask)
    p = F.softmax(teacher, 1).permute(0, 2, 3, 1)[mask]  # (13, 3)
    log_q = F.log_softmax(student, 1).permute(0, 2, 3, 1)[mask]
    expected = (p * (p.log() - log_q)).sum(1).mean()
    assert loss.item() == pytest.approx(expected.item(), rel=1e-6) and loss.item() > 0
    grad = torch.autograd.grad(loss, student)[0]
    outside = ~mask[:, None].expand_as(grad)
    assert torch.count_nonzero(grad[outside]) == 0      # only the masked pixels learn
    assert torch.count_nonzero(grad[~outside]) > 0
    assert keep_loss(teacher, teacher, mask).item() == pytest.approx(0.0, abs=1e-7)


def test_an_empty_mask_adds_zero_with_zero_gradients():
    student = torch.randn(1, 3, 4, 5, requires_grad=True)
    loss = keep_loss(student, torch.randn(1, 3, 4, 5), torch.zeros(1, 4, 5, dtype=torch.bool))
    assert loss.item() == 0.0
    assert torch.count_nonzero(torch.autograd.grad(loss, student)[0]) == 0


def test_keep_loss_shape_mistakes_are_input_errors():
    from smallobstacle.frame import InputError

    with pytest.raises(InputError, match="must be the same"):
        keep_loss(torch.zeros(1, 3, 4, 5), torch.zeros(1, 2, 4, 5),
                  torch.ones(1, 4, 5, dtype=torch.bool))
    with pytest.raises(InputError, match="does not match"):
        keep_loss(torch.zeros(1, 3, 4, 5), torch.zeros(1, 3, 4, 5),
                  torch.ones(1, 5, 4, dtype=torch.bool))


# --------------------------------------------------------------------- in the step
def _batch(label: np.ndarray, scene: np.ndarray) -> dict:
    batch = to_batch(_samples(label, scene), torch.device("cpu"))
    normalise_depth(batch, 10.0)
    return batch


def test_the_term_counts_only_ignored_pixels_and_is_zero_for_the_starting_model():
    torch.manual_seed(0)
    cfg = tiny_config()
    net = build_two_stage(model_config(cfg)).eval()
    teacher = copy.deepcopy(net)
    step = TrainStep(net, "joint", train_config(cfg), teacher, keep=2.0).eval()
    label = np.full(SIZE, IGNORE, np.uint8)            # geometry: near road, far unsure
    label[30:] = ROAD
    label[32:36, 20:30] = OBSTACLE
    label[:6] = OTHERS
    scene = np.where(label == ROAD, 0, IGNORE).astype(np.uint8)
    batch = _batch(label, scene)
    none = torch.zeros(2, dtype=torch.bool)
    losses = step(batch, none)
    assert float(losses["keep"].detach()) == pytest.approx(0.0, abs=1e-6)  # its own teacher
    with torch.no_grad():                               # the model moves away from it
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    losses = step(batch, none)
    assert float(losses["keep"].detach()) > 1e-4
    parts = {k: float(v.detach()) for k, v in losses.items() if k != "total"}
    assert float(losses["total"].detach()) == pytest.approx(
        parts["stage1"] + parts["stage2"] + 0.5 * parts["flow"] + 2.0 * parts["keep"], rel=1e-5)
    # every pixel labelled (scene known, stage 2 known): nothing for the term to keep
    full = np.where(label == IGNORE, OTHERS, label).astype(np.uint8)
    known = _batch(full, np.where(full == ROAD, 0, 1).astype(np.uint8))
    assert float(step(known, none)["keep"].detach()) == 0.0
    # without a teacher, or at weight 0, there is no such term
    assert "keep" not in TrainStep(net, "joint", train_config(cfg)).eval()(batch, none)
    assert "keep" not in TrainStep(net, "joint", train_config(cfg), teacher, 0.0).eval()(
        batch, none)


def test_only_the_far_field_beyond_the_labelled_road_is_kept():
    """255 above the farthest road label of a column is the far field the term keeps; a
    255 among the labelled floor (a dark tile without a reading) is the near field, where
    the starting model is what adapting corrects: not kept."""
    label = torch.full((1, 5, 3), IGNORE)
    label[0, 2:, 0] = ROAD            # column 0: road from row 2 down
    label[0, 3, 0] = IGNORE           # ... with an unread tile in it
    label[0, 4, 1] = ROAD             # column 1: only the bottom row
    label[0, 1, 1] = OBSTACLE         # (an obstacle label is no road)
    np.testing.assert_array_equal(beyond_road(label, ROAD)[0].numpy(),
                                  [[1, 1, 1], [1, 1, 1], [0, 1, 1], [0, 1, 1], [0, 0, 1]])
    torch.manual_seed(0)
    cfg = tiny_config()
    net = build_two_stage(model_config(cfg)).eval()
    teacher = copy.deepcopy(net)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    step = TrainStep(net, "joint", train_config(cfg), teacher, keep=1.0).eval()
    none = torch.zeros(2, dtype=torch.bool)
    floor = np.full(SIZE, ROAD, np.uint8)
    floor[:6] = OTHERS
    floor[20:24, 10:20] = IGNORE  # holes in the floor: near field
    scene = np.where(floor == ROAD, 0, np.where(floor == IGNORE, IGNORE, 1)).astype(np.uint8)
    assert float(step(_batch(floor, scene), none)["keep"].detach()) == 0.0
    floor[:6] = IGNORE            # the far field unlabelled: kept
    scene[:6] = IGNORE
    assert float(step(_batch(floor, scene), none)["keep"].detach()) > 1e-4


# ------------------------------------------------------------------------ the command
def test_train_keep_from_a_model_records_the_term_and_resumes_only_with_it(geo, tiny,
                                                                            tmp_path, capsys):
    config, init = tiny
    out = tmp_path / "run"
    args = ["train", "--config", str(config), "--data", str(geo), "--init", str(init),
            "--out", str(out), "--no-progress", "--json"]
    assert main([*args, "--epochs", "1", "--keep", "0.5"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["keep"] == 0.5 and report["steps"] == 2
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert rows and float(rows[-1]["keep"]) > 0.0
    load_model(out / "model.safetensors")
    assert main([*args, "--epochs", "2", "--resume", "--keep", "1"]) == 2
    assert "a run with --keep 0.5; resume it with that weight" in capsys.readouterr().err
    assert main([*args, "--epochs", "2", "--resume", "--keep", "0.5"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["steps"] == 4


@pytest.mark.parametrize("extra, message", [
    (["--keep", "1"], "--keep: distils the starting model, so it needs --init MODEL"),
    (["--keep", "-1", "--init", "{init}"], "--keep -1.0: expected a weight >= 0"),
    (["--keep", "nan", "--init", "{init}"], "--keep nan: expected a weight >= 0"),
])
def test_bad_keep_is_one_line_before_anything_is_written(geo, tiny, tmp_path, capsys, extra,
                                                         message):
    config, init = tiny
    out = tmp_path / "run"
    assert main(["train", "--config", str(config), "--data", str(geo), "--out", str(out),
                 "--no-progress", *[e.format(init=init) for e in extra]]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_adapt_hands_its_keep_weight_to_the_fine_tuning(tmp_path):
    args = Namespace(mix=None, keep=0.7, threads=None, no_progress=True)
    targs = _train_args(args, tmp_path / "c.yaml", "init.safetensors", tmp_path / "train",
                        tmp_path / "run", 3.0, False)
    assert targs.keep == 0.7 and targs.init == "init.safetensors" and targs.minutes == 3.0
