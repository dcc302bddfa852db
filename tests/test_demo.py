import json

import cv2
import imageio_ffmpeg
import numpy as np

from smallobstacle.cli import main
from smallobstacle.commands.demo import obstacle_record


def test_demo_runs_the_shipped_network_and_names_its_hash(tmp_path, capsys):
    from smallobstacle.segmenters.network import DEFAULT_MODEL, file_sha256

    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["segmenter"] == "network"
    assert result["model_sha256"] == file_sha256(DEFAULT_MODEL)
    assert result["frames"] == 2 and sum(result["statuses"].values()) == 2
    assert {"miou1", "miou2", "odr", "nofp"} <= set(result["metrics"])
    assert 0.0 <= result["metrics"]["miou2"] <= 1.0
    plans = (out / "plans.jsonl").read_text().splitlines()
    assert len(plans) == 2 and json.loads(plans[0])["status"] in (
        "reached", "blocked", "oscillating")
    assert result["median_latency_ms"]["segmentation"] > 0


def test_demo_writes_panels_video_and_metrics(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "3", "--segmenter", "ground-truth",
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(result) >= {"out", "frames", "statuses", "obstacles", "median_latency_ms",
                           "video", "metrics", "plans", "segmenter", "model_sha256"}
    assert result["model_sha256"] is None
    assert result["frames"] == 3 and sum(result["statuses"].values()) == 3
    assert result["statuses"] == {"reached": 3}  # the test-split walk, seed 0: open floor
    assert {"segmentation", "morphology", "destination", "apf", "back_half",
            "total"} == set(result["median_latency_ms"])
    # on the true labels the paper's stage-2 mIoU is 1
    assert result["metrics"]["miou2"] == 1.0
    for k in range(3):
        strip = cv2.imread(str(out / f"frame_{k:06d}.png"))
        assert strip.shape == (480, 4 * 640 + 3 * 4, 3)
    assert not (out / "frame_000003.png").exists()
    reader = imageio_ffmpeg.read_frames(str(out / "demo.mp4"))
    meta = next(reader)
    assert tuple(meta["size"]) == (4 * 640 + 3 * 4, 480) and sum(1 for _ in reader) == 3
    metrics = json.loads(open(result["metrics_file"]).read())
    assert metrics["frames"] == 3 and len(metrics["per_frame"]) == 3
    # The simulated walk has obstacles in view, and on the true road no path crosses one.
    assert metrics["obstacles"]["true_obstacles"] > 0
    assert 0 < metrics["obstacles"]["kept_by_morphology"] <= metrics["obstacles"]["true_obstacles"]
    assert metrics["obstacles"]["frames_with_executed_steps_on_obstacle"] == 0
    assert (out / "config.yaml").exists()
    # the masks bench planning --demo times the back half on: on the true labels, the same
    true = cv2.imread(str(out / "masks" / "true_000001.png"), cv2.IMREAD_UNCHANGED)
    seg = cv2.imread(str(out / "masks" / "stage2_000001.png"), cv2.IMREAD_UNCHANGED)
    assert true.shape == (480, 640) and set(np.unique(true)) <= {0, 1, 2, 255}
    assert ((seg == 0) == (true == 0)).mean() > 0.99  # 0.2 % speckle
    cameras = json.loads((out / "masks" / "meta.json").read_text())["frames"]
    assert len(cameras) == 3 and cameras[0]["camera_height_m"] > 0
    assert main(["bench", "planning", "--runs", "1", "--reference-runs", "1", "--demo",
                 str(out), "--demo-runs", "2", "--json"]) == 0
    demo = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["demo"]
    assert demo["frames"] == 3 and demo["runs"] == 2
    assert sum(demo["ground_truth"]["statuses"].values()) == 6
    assert demo["ground_truth"]["median_ms"]["total"] > 0
    assert main(["bench", "planning", "--demo", str(tmp_path / "none")]) == 2
    assert "no masks/meta.json" in capsys.readouterr().err


def test_obstacle_record_counts_kept_obstacles_and_path_crossings():
    label = np.zeros((20, 20), np.uint8)
    instance = np.zeros((20, 20), np.uint16)
    label[5:8, 9:12], instance[5:8, 9:12] = 1, 1      # crossed by a straight path up column 10
    label[5:6, 2:3], instance[5:6, 2:3] = 1, 2        # one pixel, filled by the morphology
    refined = np.ones((20, 20), np.uint8)
    refined[5:8, 9:12] = 0
    straight = np.array([[19.0 - r, 10.0] for r in range(20)])
    record = obstacle_record(instance, label, refined, straight)
    assert record == {"true_obstacles": 2, "kept_by_morphology": 1, "path_on_obstacle": True,
                      "executed_steps_on_obstacle": False}  # 5 steps: rows 19..14 only
    aside = np.array([[19.0 - r, 16.0] for r in range(20)])
    assert obstacle_record(instance, label, refined, aside)["path_on_obstacle"] is False


def test_demo_rejects_zero_frames(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--frames", "0"]) == 2
    assert "--frames" in capsys.readouterr().err
