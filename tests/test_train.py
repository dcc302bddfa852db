"""smallobstacle train: losses fall, checkpoints resume after kill -9, DDP replicas agree."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from tinyconfig import SIZE, tiny_config
from tinydata import generated_dataset

from smallobstacle.cli import main
from smallobstacle.config import load_config
from smallobstacle.frame import InputError
from smallobstacle.models.config import model_config
from smallobstacle.segmenters.network import build_two_stage, load_model
from smallobstacle.training.checkpoint import latest_checkpoint
from smallobstacle.training.data import build_cache
from smallobstacle.training.trainer import (
    TrainStep,
    flow_target,
    learning_rate_factor,
    make_optimizer,
    normalise_depth,
    parameter_groups,
    to_batch,
    train_config,
)


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return generated_dataset(tmp_path_factory.mktemp("data") / "tiny")


@pytest.fixture(scope="module")
def config_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cfg") / "tiny.yaml"
    path.write_text(yaml.safe_dump(tiny_config()))
    return path


def test_cache_holds_every_frame_at_the_network_size_with_pairs_and_mapped_classes(data,
                                                                                   tmp_path):
    cache = build_cache([str(data)], tmp_path / "c", SIZE, "both", progress=False)
    assert len(cache) == 6
    assert cache.arrays["rgb"].shape == (6, 48, 64, 3)
    assert cache.arrays["flow"].shape == (6, 48, 64, 2)
    # frame 0 of each sequence has no previous frame; the others follow their predecessor
    assert cache.arrays["prev"].tolist() == [-1, 0, 1, -1, 3, 4]
    # indoor ids (floor 0 ... objects 5) keep their ids in the 13-class list of "both"
    scene = np.asarray(cache.arrays["scene"])
    assert set(np.unique(scene)) <= set(range(6)) | {255}
    # a second call with the same inputs reuses the cache; another size rebuilds it
    mtime = (tmp_path / "c" / "rgb.npy").stat().st_mtime_ns
    build_cache([str(data)], tmp_path / "c", SIZE, "both", progress=False)
    assert (tmp_path / "c" / "rgb.npy").stat().st_mtime_ns == mtime
    assert len(build_cache([str(data)], tmp_path / "c", (24, 32), "both", progress=False)
               .arrays["rgb"][0]) == 24


def test_a_few_steps_on_one_batch_lower_every_loss(data, tmp_path):
    torch.manual_seed(0)
    cfg = tiny_config()
    # 2e-3 for stage 1 and the flow net (the paper's rate): at 3e-3 the flow net, which
    # stage 1's loss also reaches through the feature warp, overshoots (its loss more than doubles
    # at step 12 from 0.16).
    cfg["train"].update(optimizer="adamw", lr_stage1=2e-3, lr_stage2=3e-3)
    tc = train_config(cfg)
    net = build_two_stage(model_config(cfg)).train()
    cache = build_cache([str(data)], tmp_path / "c", SIZE, "both", progress=False)
    batch = to_batch([cache.sample(i) for i in (1, 2, 4, 5)], torch.device("cpu"))
    normalise_depth(batch, 10.0)
    step = TrainStep(net, "joint", tc)
    optimizer = make_optimizer(parameter_groups(net, "joint", tc), tc)
    no_predicted_roi = torch.zeros(4, dtype=torch.bool)
    history = []
    for _ in range(12):
        losses = step(batch, no_predicted_roi)
        optimizer.zero_grad()
        losses["total"].backward()
        optimizer.step()
        history.append({k: float(v.detach()) for k, v in losses.items()})
    assert set(history[0]) == {"stage1", "stage2", "flow", "total"}
    for key in ("stage1", "stage2", "total"):  # 0.28, 0.008 and 0.18 of the first
        assert history[-1][key] < 0.7 * history[0][key], (key, history[0][key],
                                                          history[-1][key])
    # The flow loss (the end-point error, px at the 1/4 grid, weighted 0.5 in the total)
    # starts at the zero-flow error, 0.2455, and falls more slowly and less steadily,
    # pulled by stage 1's loss too: the mean of the last 3 steps is 0.74 of the first
    # (0.66-0.76 over torch seeds 0-11).
    flow = [h["flow"] for h in history]
    assert flow[0] == pytest.approx(0.2455, abs=1e-3)
    assert np.mean(flow[-3:]) < 0.8 * flow[0], flow


def test_the_flow_net_alone_learns_the_ground_truth_flow(data, tmp_path):
    torch.manual_seed(0)
    cfg = tiny_config()
    cfg["train"].update(optimizer="adamw", lr_stage1=1e-3)
    tc = train_config(cfg)
    net = build_two_stage(model_config(cfg)).train()
    cache = build_cache([str(data)], tmp_path / "c", SIZE, "both", progress=False)
    batch = to_batch([cache.sample(i) for i in (1, 2, 4, 5)], torch.device("cpu"))
    normalise_depth(batch, 10.0)
    assert float(batch["flow"].abs().max()) > 0.5  # the walk moves the camera
    step = TrainStep(net, "flow", tc)
    optimizer = make_optimizer(parameter_groups(net, "flow", tc), tc)
    history = []
    for _ in range(15):
        losses = step(batch, torch.zeros(4, dtype=torch.bool))
        optimizer.zero_grad()
        losses["total"].backward()
        optimizer.step()
        history.append(float(losses["flow"].detach()))
    assert set(losses) == {"flow", "total"}
    assert min(history[-3:]) < 0.8 * history[0], history


def test_stage_2_alone_leaves_stage_1_and_the_flow_net_untouched(data, tmp_path):
    cfg = tiny_config()
    tc = train_config(cfg)
    net = build_two_stage(model_config(cfg)).train()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    groups = parameter_groups(net, "2", tc)
    assert [g["name"] for g in groups] == ["stage2"]
    cache = build_cache([str(data)], tmp_path / "c", SIZE, "both", progress=False)
    batch = to_batch([cache.sample(i) for i in (1, 2)], torch.device("cpu"))
    normalise_depth(batch, 10.0)
    losses = TrainStep(net, "2", tc)(batch, torch.ones(2, dtype=torch.bool))
    optimizer = make_optimizer(groups, tc)
    losses["total"].backward()
    optimizer.step()
    after = net.state_dict()
    assert set(losses) == {"stage2", "total"}
    changed = {k.split(".")[0] for k in before
               if after[k].dtype.is_floating_point and not torch.equal(before[k], after[k])}
    assert changed == {"stage2"}


def test_flow_target_is_the_valid_weighted_mean_in_the_coarse_grid_pixels():
    flow = torch.zeros(1, 2, 8, 8)
    flow[:, 0] = 8.0  # 8 input pixels = 2 pixels of the 1/4 grid
    valid = torch.ones(1, 8, 8, dtype=torch.bool)
    valid[:, :4, :4] = False
    flow[:, 0, :4, :4] = 100.0  # invalid: must not count
    target, weight = flow_target(flow, valid, (2, 2), 4)
    assert weight[0].tolist() == [[0.0, 1.0], [1.0, 1.0]]
    assert target[0, 0].tolist() == [[0.0, 2.0], [2.0, 2.0]]  # no valid pixel: weight 0
    assert target[0, 1].abs().max() == 0


def test_schedules_follow_the_paper_and_the_budget():
    paper = train_config(load_config("paper"))
    assert learning_rate_factor(paper, 0, 49.9, 0.1) == 1.0
    assert learning_rate_factor(paper, 0, 50.0, 0.1) == pytest.approx(0.8)
    assert learning_rate_factor(paper, 0, 120.0, 0.1) == pytest.approx(0.64)
    compact = train_config(tiny_config())
    assert learning_rate_factor(compact, 10, 0.0, 0.5) == pytest.approx(0.5)
    assert learning_rate_factor(compact, 10, 0.0, 1.0) == pytest.approx(0.0)


def test_train_command_writes_model_metrics_curves_and_a_loadable_model(data, config_file,
                                                                        tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--config", str(config_file), "--data", str(data), "--val",
                 str(data), "--out", str(out), "--epochs", "2", "--no-progress",
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["steps"] == 6 and report["epochs"] == 2.0 and report["frames"] == 6
    for name in ("metrics.csv", "curves.png", "model.safetensors", "model.safetensors.sha256",
                 "summary.json", "config.yaml"):
        assert (out / name).is_file(), name
    rows = (out / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("step,epoch") and rows[-1].startswith("6,2.0")
    config, net, sha = load_model(out / "model.safetensors")
    assert config["model"]["width"] == 64 and len(sha) == 64
    assert next(net.parameters()).dtype == torch.float32
    # resuming a finished run trains no further step
    assert main(["train", "--config", str(config_file), "--data", str(data), "--out",
                 str(out), "--epochs", "2", "--resume", "--no-progress", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["steps"] == 6


def test_init_parts_puts_a_new_stage_2_encoder_on_a_trained_stage_1(data, config_file,
                                                                    tmp_path, capsys):
    first = tmp_path / "first"
    assert main(["train", "--config", str(config_file), "--data", str(data), "--out",
                 str(first), "--epochs", "1", "--no-progress"]) == 0
    other = ["--set", "model.stage2.encoder=mobilenet_v3_large"]
    base = ["train", "--config", str(config_file), "--data", str(data), "--epochs", "1",
            "--no-progress", "--stage", "2", "--init", str(first / "model.safetensors"),
            *other]
    capsys.readouterr()
    assert main([*base, "--out", str(tmp_path / "whole")]) == 2
    assert "--init-parts takes the parts that fit" in capsys.readouterr().err
    assert main([*base, "--out", str(tmp_path / "bad"), "--init-parts", "stage1,stage2"]) == 2
    assert "its stage2 has another architecture" in capsys.readouterr().err
    assert main([*base, "--out", str(tmp_path / "new"), "--init-parts", "stage1,flow"]) == 0
    assert f"stage1 from {first / 'model.safetensors'}; flow from" in capsys.readouterr().err
    config, net, _ = load_model(tmp_path / "new" / "model.safetensors")
    _, trained, _ = load_model(first / "model.safetensors")
    assert config["model"]["stage2"]["encoder"] == "mobilenet_v3_large"
    for part in ("stage1", "flow"):  # taken, and stage-2 training leaves them as they were
        mine, theirs = getattr(net, part).state_dict(), getattr(trained, part).state_dict()
        assert all(torch.equal(mine[k], theirs[k]) for k in theirs), part


def test_a_model_whose_hash_differs_is_refused(data, config_file, tmp_path):
    out = tmp_path / "run"
    assert main(["train", "--config", str(config_file), "--data", str(data), "--out",
                 str(out), "--epochs", "1", "--no-progress", "--stage", "2", "--set",
                 "train.stage2_class_weights=[1, 6, 1]"]) == 0
    assert load_model(out / "model.safetensors")[0]["train"]["stage2_class_weights"] == [
        1, 6, 1]
    model = out / "model.safetensors"
    (out / "model.safetensors.sha256").write_text("0" * 64 + "  model.safetensors\n")
    with pytest.raises(InputError, match="differs"):
        load_model(model)
    with pytest.raises(InputError, match="not a safetensors model|no such"):
        bad = tmp_path / "bad.safetensors"
        bad.write_bytes(b"not a model")
        load_model(bad)


def test_train_refuses_bad_settings_before_the_first_step(data, config_file, tmp_path,
                                                          capsys):
    bad = tiny_config()
    bad["train"]["optimiser"] = "sgd"
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(bad))
    assert main(["train", "--config", str(path), "--data", str(data), "--out",
                 str(tmp_path / "o")]) == 2
    assert "optimiser" in capsys.readouterr().err
    assert main(["train", "--config", str(config_file), "--data", str(tmp_path / "none"),
                 "--out", str(tmp_path / "o")]) == 2
    assert "no such file or folder" in capsys.readouterr().err
    blocked = tmp_path / "file"
    blocked.write_text("x")
    assert main(["train", "--config", str(config_file), "--data", str(data), "--out",
                 str(blocked / "out")]) == 2
    assert "cannot write" in capsys.readouterr().err
    assert main(["train", "--config", str(config_file), "--data", str(data), "--out",
                 str(tmp_path / "fresh"), "--resume"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(["train", "--config", str(config_file), "--data", str(data), "--out",
                 str(tmp_path / "o2"), "--set", "train.batch_size"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err
    assert main(["train", "--config", str(config_file), "--data", str(data), "--out",
                 str(tmp_path / "o3"), "--set", "train.optimizer=adam"]) == 2
    assert "train.optimizer" in capsys.readouterr().err


def _train_process(args: list[str], env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "smallobstacle", "train", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, **(env or {})})


def test_resume_after_kill_minus_9_continues_from_the_last_checkpoint(data, tmp_path):
    cfg = tiny_config(checkpoint_minutes=0.0001)  # a checkpoint after every step
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "run"
    args = ["--config", str(path), "--data", str(data), "--out", str(out), "--epochs", "40",
            "--no-progress", "--json"]
    proc = _train_process(args)
    deadline = time.time() + 120
    step = 0
    while time.time() < deadline and step < 4:
        time.sleep(0.2)
        folder = latest_checkpoint(out)
        if folder is not None:
            try:
                step = json.loads((folder / "state.json").read_text())["step"]
            except (OSError, ValueError):
                pass
    assert step >= 4, "no checkpoint within 2 minutes"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = json.loads((latest_checkpoint(out) / "state.json").read_text())["step"]
    assert killed_at >= 4
    resumed = _train_process([*args[:-4], "--epochs", "3", "--resume", "--no-progress",
                              "--json"])
    stdout, stderr = resumed.communicate(timeout=180)
    assert resumed.returncode == 0, stderr[-2000:]
    report = json.loads(stdout.strip().splitlines()[-1])
    # 3 steps per epoch: a resumed run past its 3-epoch budget stops at once, otherwise it
    # finishes the budget; either way it starts from the killed run's step, not from 0
    assert report["steps"] == max(killed_at, 9)
    rows = (out / "metrics.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows][-1] == report["steps"]


def test_two_gloo_processes_end_with_identical_weights(data, config_file, tmp_path):
    torchrun = Path(sys.executable).with_name("torchrun")
    out = tmp_path / "ddp"
    proc = subprocess.run(
        [str(torchrun), "--nproc_per_node", "2", "--master_port", "29531", "-m",
         "smallobstacle", "train", "--config", str(config_file), "--data", str(data),
         "--out", str(out), "--epochs", "2", "--threads", "1", "--no-progress", "--json"],
        capture_output=True, text=True, timeout=300,
        env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["world_size"] == 2
    # 6 frames, 3 per process, batch 2 per process: 1 step per epoch, 4 images per step
    assert report["steps"] == 2 and report["images"] == 8
    assert report["replica_max_abs_diff"] == 0.0
