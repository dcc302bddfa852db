import json

import cv2
import imageio_ffmpeg
import numpy as np

from smallobstacle.cli import main
from smallobstacle.commands.demo import sequence
from smallobstacle.samples import KINDS, road_mask


def test_sequence_is_deterministic_noisy_generated_masks():
    a = list(sequence(3, 160, 120, seed=1))
    b = list(sequence(3, 160, 120, seed=1))
    assert [kind for kind, _, _ in a] == list(KINDS[:3])
    for (_, rgb, raw), (_, rgb2, raw2) in zip(a, b, strict=True):
        assert rgb.shape == (120, 160, 3) and rgb.dtype == np.uint8
        assert raw.shape == (120, 160) and set(np.unique(raw)) <= {0, 1}
        assert (rgb == rgb2).all() and (raw == raw2).all()
    flipped = (a[0][2] != road_mask(KINDS[0], 160, 120, seed=1)).mean()
    assert 0.0005 < flipped < 0.005              # about 0.2 % of the pixels


def test_demo_writes_panels_video_and_metrics(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "3", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(result) >= {"out", "frames", "statuses", "median_latency_ms", "video", "metrics"}
    assert result["frames"] == 3 and sum(result["statuses"].values()) == 3
    assert set(result["statuses"]) <= {"reached", "blocked", "oscillating"}
    assert "total" in result["median_latency_ms"]
    for k in range(3):
        panel = cv2.imread(str(out / f"frame_{k:06d}.png"))
        assert panel.shape == (480, 4 * 640 + 3 * 4, 3)
    assert not (out / "frame_000003.png").exists()
    reader = imageio_ffmpeg.read_frames(str(out / "demo.mp4"))
    meta = next(reader)
    assert tuple(meta["size"]) == (4 * 640 + 3 * 4, 480) and sum(1 for _ in reader) == 3
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] == 3 and len(metrics["per_frame"]) == 3
    assert metrics["per_frame"][2]["kind"] == "blocked"
    assert metrics["per_frame"][2]["status"] == "blocked"
    assert abs(metrics["per_frame"][2]["rotate_deg"]) == 15.0
    assert (out / "config.yaml").exists()


def test_demo_rejects_zero_frames(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--frames", "0"]) == 2
    assert "--frames" in capsys.readouterr().err
