"""Fine-tuning on geometry labels: 255 out of every loss, folders without flow, --mix."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from tinyconfig import SIZE, tiny_config
from tinydata import geometry_dataset, tiny_dataset

from smallobstacle.cli import main
from smallobstacle.labels import IGNORE, NOT_ROAD, OBSTACLE, OTHERS, ROAD
from smallobstacle.models.config import model_config
from smallobstacle.segmenters.network import build_two_stage, load_model
from smallobstacle.training.data import TrainCache, build_cache
from smallobstacle.training.losses import downsample_labels, pyramid_loss
from smallobstacle.training.trainer import (
    TrainStep,
    batch_samples,
    mix_count,
    mix_total,
    normalise_depth,
    to_batch,
    train_config,
)


@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> Path:
    """A labelled dataset to mix in (all-road labels, no scene files)."""
    return tiny_dataset(tmp_path_factory.mktemp("sim") / "sim", frames=4)


# ------------------------------------------------------------------------------ losses
def test_an_all_ignored_batch_gives_zero_pyramid_loss_and_zero_gradients():
    torch.manual_seed(0)
    outputs = [torch.randn(2, 3, 48 // s, 64 // s, requires_grad=True) for s in (1, 2, 4, 8, 16)]
    target = torch.full((2, 48, 64), IGNORE)
    for weight in (None, torch.tensor([1.0, 4.0, 0.5])):
        loss = pyramid_loss(outputs, target, weight=weight)
        assert loss.item() == 0.0
        grads = torch.autograd.grad(loss, outputs)
        assert all(torch.equal(g, torch.zeros_like(g)) for g in grads)


def test_a_partly_ignored_batch_is_the_loss_over_its_labelled_pixels_alone():
    torch.manual_seed(1)
    logits = torch.randn(2, 3, 6, 8)
    target = torch.randint(0, 3, (2, 6, 8))
    target[0, :4] = IGNORE  # the top of one frame unsure
    target[1, :, 5:] = IGNORE
    labelled = target != IGNORE
    alone = F.cross_entropy(logits.permute(0, 2, 3, 1)[labelled], target[labelled])
    assert pyramid_loss(logits, target).item() == pytest.approx(alone.item(), rel=1e-6)
    # a side output at 1/2: its labels are the nearest full-resolution ones, 255 kept
    side = torch.randn(2, 3, 3, 4)
    small = downsample_labels(target, (3, 4))
    assert torch.equal(small, target[:, ::2, ::2])
    keep = small != IGNORE
    alone2 = F.cross_entropy(side.permute(0, 2, 3, 1)[keep], small[keep])
    assert pyramid_loss([logits, side], target).item() == pytest.approx(
        alone.item() + alone2.item(), rel=1e-6)


def test_side_output_labels_keep_255_as_255_never_a_class():
    target = torch.tensor([[[0, 255, 1], [255, 255, 1], [2, 255, 1]]])
    small = downsample_labels(target, (2, 2))
    assert small.tolist() == [[[0, 255], [255, 255]]]
    assert set(downsample_labels(target, (5, 7)).unique().tolist()) == {0, 1, 2, 255}


def _samples(label: np.ndarray, scene: np.ndarray) -> list[dict]:
    """Two frame pairs at the tiny size with no known flow."""
    rng = np.random.default_rng(2)
    h, w = SIZE
    return [{"rgb": rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
             "rgb_prev": rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
             "depth": np.full((h, w), 2.0, np.float32),
             "depth_prev": np.full((h, w), 2.0, np.float32),
             "flow": np.zeros((h, w, 2), np.float32), "flow_valid": np.zeros((h, w), bool),
             "label": label.copy(), "scene": scene.copy()} for _ in range(2)]


def test_a_train_step_on_an_all_ignored_batch_is_zero_with_zero_gradients():
    torch.manual_seed(0)
    cfg = tiny_config()
    net = build_two_stage(model_config(cfg)).train()
    ignore = np.full(SIZE, IGNORE, np.uint8)
    batch = to_batch(_samples(ignore, ignore), torch.device("cpu"))
    normalise_depth(batch, 10.0)
    step = TrainStep(net, "joint", train_config(cfg))
    for predicted in (False, True):  # stage 2 on the true ROI, then on stage 1's
        net.zero_grad(set_to_none=True)
        losses = step(batch, torch.full((2,), predicted))
        assert set(losses) == {"stage1", "stage2", "flow", "total"}
        assert {k: float(v.detach()) for k, v in losses.items()} == {
            "stage1": 0.0, "stage2": 0.0, "flow": 0.0, "total": 0.0}
        losses["total"].backward()
        grads = [p.grad for p in net.parameters() if p.grad is not None]
        assert grads and all(torch.count_nonzero(g) == 0 for g in grads)


def test_stage_2_keeps_ignored_pixels_in_its_input_and_cuts_only_others():
    cfg = tiny_config()
    net = build_two_stage(model_config(cfg)).train()
    label = np.full(SIZE, ROAD, np.uint8)
    label[:10] = OTHERS
    label[10:30, 20:40] = IGNORE  # unsure, maybe inside the road's contour
    batch = to_batch(_samples(label, np.full(SIZE, IGNORE, np.uint8)), torch.device("cpu"))
    normalise_depth(batch, 10.0)
    seen = {}
    encode = net.stage2.encode

    def spy(rgb, depth):
        seen["depth"] = depth.detach().clone()
        return encode(rgb, depth)

    net.stage2.encode = spy
    TrainStep(net, "2", train_config(cfg))(batch, torch.zeros(2, dtype=torch.bool))
    depth = seen["depth"][0, 0]
    assert torch.count_nonzero(depth[:10]) == 0  # others: cut, as at run time
    assert torch.all(depth[10:30, 20:40] == 0.2)  # 2 m / max_depth 10 m: kept
    assert torch.all(depth[30:] == 0.2)


def test_stage_1_learns_not_road_where_its_label_is_unknown_but_stage_2_knows():
    """Geometry labels: scene 255 off the road, stage 2 'others' above the horizon and
    'obstacle' on a box: stage 1's loss is the not-road term there, lowering the road
    classes' probability; road pixels keep their cross-entropy."""
    from smallobstacle.training.losses import not_road_loss, pyramid_loss

    torch.manual_seed(0)
    cfg = tiny_config()
    net = build_two_stage(model_config(cfg)).train()
    label = np.full(SIZE, IGNORE, np.uint8)
    label[:10] = OTHERS
    label[30:] = ROAD
    label[32:36, 20:30] = OBSTACLE
    scene = np.where(label == ROAD, 0, IGNORE).astype(np.uint8)
    scene[12:18] = NOT_ROAD                  # known not road, stage 2 unsure (255)
    batch = to_batch(_samples(label, scene), torch.device("cpu"))
    normalise_depth(batch, 10.0)
    step = TrainStep(net, "1", train_config(cfg))
    losses = step(batch, torch.zeros(2, dtype=torch.bool))
    with torch.no_grad():
        prev = net.stage1.encode(batch["rgb_prev"], batch["depth_prev"])
    not_road = ((batch["label"] == OTHERS) | (batch["label"] == OBSTACLE)
                | (batch["scene"] == NOT_ROAD))
    assert int(not_road[:, 12:18].sum()) == 2 * 6 * SIZE[1]
    assert float(losses["stage1"].detach()) > 0.0
    # the same forward pass again gives the two terms apart (the flow and skips as the step's)
    from smallobstacle.models.flow import propagate
    from smallobstacle.models.rednet import pad_to_multiple

    flow, scales = net.flow(pad_to_multiple(batch["rgb"]), pad_to_multiple(batch["rgb_prev"]))
    skips = propagate(net.stage1.skip_features(prev), flow, scales or None)
    outputs = net.stage1.decode(net.stage1.encode(batch["rgb"], batch["depth"]), skips,
                                size=SIZE, side_outputs=True)
    scene_target = batch["scene"].masked_fill(batch["scene"] == NOT_ROAD, IGNORE)
    expected = (pyramid_loss(outputs, scene_target)
                + not_road_loss(outputs, not_road, net.road_class_ids))
    assert float(losses["stage1"].detach()) == pytest.approx(float(expected.detach()), rel=1e-4)
    assert float(not_road_loss(outputs, not_road, net.road_class_ids).detach()) > 0.0


# ------------------------------------------------------------------------ data, --mix
def test_a_folder_without_flow_pairs_its_frames_and_skips_the_flow_term(geo, tmp_path):
    cache = build_cache([str(geo)], tmp_path / "c", SIZE, "indoor", progress=False)
    assert cache.arrays["prev"].tolist() == [-1, 0, 1, 2]
    assert not np.asarray(cache.arrays["flow_valid"]).any()
    scene = np.asarray(cache.arrays["scene"])
    assert set(np.unique(scene)) == {0, NOT_ROAD, IGNORE}
    assert (scene[:, :3] == NOT_ROAD).all()     # "not road": the model lacks it, not road
    cfg = tiny_config()
    torch.manual_seed(0)
    net = build_two_stage(model_config(cfg)).train()
    samples = [cache.sample(i) for i in (1, 2)]
    assert all("rgb_prev" in s for s in samples)  # real pairs: propagation trains
    batch = to_batch(samples, torch.device("cpu"))
    normalise_depth(batch, 10.0)
    losses = TrainStep(net, "joint", train_config(cfg))(batch, torch.zeros(2, dtype=torch.bool))
    values = {k: float(v.detach()) for k, v in losses.items()}
    assert values["flow"] == 0.0 and values["stage1"] > 0 and values["stage2"] > 0


def test_a_class_the_model_lacks_is_not_road_only_where_the_data_names_its_roads(tmp_path):
    """Without ``road_scene_classes`` the data does not say what is road: an unknown
    class stays 255; a class it names as road is never NOT_ROAD."""
    plain = geometry_dataset(tmp_path / "plain", frames=2, road_classes=None)
    scene = np.asarray(build_cache([str(plain)], tmp_path / "c1", SIZE, "indoor",
                                   progress=False).arrays["scene"])
    assert set(np.unique(scene)) == {0, IGNORE}
    roads = geometry_dataset(tmp_path / "roads", frames=2, road_classes=("floor", "not road"))
    scene = np.asarray(build_cache([str(roads)], tmp_path / "c2", SIZE, "indoor",
                                   progress=False).arrays["scene"])
    assert set(np.unique(scene)) == {0, IGNORE}


def test_mix_counts_hold_the_share_exactly_even_at_batch_2():
    assert [mix_count(k, 2, 0.3) for k in range(10)] == [1, 0, 1, 0, 1, 1, 0, 1, 0, 1]
    assert [mix_count(k, 4, 0.5) for k in range(5)] == [2] * 5
    assert [mix_count(k, 10, 0.0) for k in range(5)] == [0] * 5
    for share, batch in ((0.3, 2), (0.25, 3), (0.9, 2), (0.01, 10)):
        counts = [mix_count(k, batch, share) for k in range(1000)]
        assert sum(counts) == mix_total(1000, batch, share) == round(1000 * batch * share)
        assert all(0 <= c <= batch for c in counts)


def test_train_on_geometry_labels_from_a_model_writes_a_model_that_loads(geo, tiny, tmp_path,
                                                                          capsys):
    config, init = tiny
    out = tmp_path / "run"
    assert main(["train", "--config", str(config), "--data", str(geo), "--init", str(init),
                 "--epochs", "1", "--out", str(out), "--no-progress", "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["steps"] == 2 and report["frames"] == 4 and "mix_images" not in report
    cfg, net, _ = load_model(out / "model.safetensors")
    _, first, _ = load_model(init)
    assert cfg["model"]["width"] == 64
    after, before = net.state_dict(), first.state_dict()
    assert all(torch.isfinite(v).all() for v in after.values() if v.is_floating_point())
    changed = [k for k in after if not torch.equal(after[k], before[k])]
    assert any(k.startswith("stage1.") for k in changed)
    assert any(k.startswith("stage2.") for k in changed)


def _record_draws(monkeypatch) -> list[str]:
    """The folder name of the cache each ``TrainCache.sample`` call reads, in order."""
    drawn = []
    sample = TrainCache.sample

    def record(self, i):
        drawn.append(Path(self.root).name)
        return sample(self, i)

    monkeypatch.setattr(TrainCache, "sample", record)
    return drawn


def test_batches_draw_the_share_from_the_mix_cache_and_the_rest_in_turn(geo, sim, tmp_path,
                                                                        monkeypatch):
    data = build_cache([str(geo)], tmp_path / "cache", SIZE, "indoor", progress=False)
    mix = build_cache([str(sim)], tmp_path / "cache" / "mix", SIZE, "indoor", progress=False)
    drawn = _record_draws(monkeypatch)
    order = np.array([2, 0, 3, 1])  # this epoch's shuffle of the 4 frames
    # share 0.3 at batch 2: floor(4 / (0.7 * 2)) = 2 steps an epoch; 10 steps
    batches = [batch_samples(data, order, mix, {"step": k, "position": k % 2}, 2, 0.3, [0, 0])
               for k in range(10)]
    assert [m for _, m in batches] == [1, 0, 1, 0, 1, 1, 0, 1, 0, 1]
    assert drawn.count("mix") == 6 and drawn.count("cache") == 14  # 0.3 of 20 samples
    assert all(len(samples) == 2 for samples, _ in batches)
    # each batch: its --data frames first, then its mix frames
    assert drawn[:6] == ["cache", "mix", "cache", "cache", "cache", "mix"]
    # the same step draws the same frames (a resumed run draws what this one did)
    again = batch_samples(data, order, mix, {"step": 7, "position": 1}, 2, 0.3, [0, 0])[0]
    for a, b in zip(again, batches[7][0], strict=True):
        assert np.array_equal(a["rgb"], b["rgb"])
    # within an epoch the data frames are taken in turn: step 0 frame 2, step 1 frames 0, 3
    assert np.array_equal(batches[1][0][0]["rgb"], data.sample(0)["rgb"])
    assert np.array_equal(batches[1][0][1]["rgb"], data.sample(3)["rgb"])


def test_train_with_mix_draws_the_asked_share(geo, sim, tiny, tmp_path, capsys, monkeypatch):
    config, init = tiny
    drawn = _record_draws(monkeypatch)
    out = tmp_path / "run"
    # 4 frames, batch 2, share 0.3: floor(4 / (0.7 * 2)) = 2 steps, 1 + 0 mix samples
    assert main(["train", "--config", str(config), "--data", str(geo), "--init", str(init),
                 "--mix", f"{sim}:0.3", "--epochs", "1", "--out", str(out), "--no-progress",
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["steps"] == 2 and report["mix_share"] == 0.3
    assert drawn == ["cache", "mix", "cache", "cache"] and report["mix_images"] == 1
    assert (out / "cache" / "mix" / "cache.json").is_file()
    load_model(out / "model.safetensors")


@pytest.mark.parametrize("mix, message", [
    ("{sim}:1", "SHARE must be in [0, 1), got 1"),
    ("{sim}:-0.1", "SHARE must be in [0, 1), got -0.1"),
    ("{sim}:nan", "SHARE must be in [0, 1), got nan"),
    ("{sim}:lots", "SHARE 'lots' is not a number"),
    ("0.3", "expected DATA:SHARE"),
    ("{unlabelled}:0.3", "not a labelled dataset (no stage-2 label files)"),
    ("{tmp}/nothing:0.3", "no such file or folder"),
])
def test_bad_mix_is_one_line_before_anything_is_written(geo, sim, tiny, tmp_path, capsys,
                                                        mix, message):
    config, _ = tiny
    unlabelled = tiny_dataset(tmp_path / "unlabelled", frames=2)
    shutil.rmtree(unlabelled / "seq000" / "label")
    out = tmp_path / "run"
    arg = mix.format(sim=sim, unlabelled=unlabelled, tmp=tmp_path)
    assert main(["train", "--config", str(config), "--data", str(geo), "--mix", arg,
                 "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_a_second_mix_is_refused(geo, sim, tiny, tmp_path, capsys):
    config, _ = tiny
    assert main(["train", "--config", str(config), "--data", str(geo), "--mix", f"{sim}:0.2",
                 "--mix", f"{sim}:0.3", "--out", str(tmp_path / "run"),
                 "--no-progress"]) == 2
    assert "--mix given 2 times" in capsys.readouterr().err
