"""End to end on real camera frames: the three TUM frames of ../shared/realdata laid out as
a TUM folder, through ``smallobstacle run --source tum:...`` with a tiny network; a plan
per frame, metric paths from the estimated mounting, the ROS 2 bag, and a stream that
goes on past bad frames."""

from __future__ import annotations

import json
from decimal import Decimal

import pytest
import yaml
from realframes import T0, tum_folder

from smallobstacle.cli import main
from smallobstacle.config import load_config


@pytest.fixture
def tiny_config(tmp_path):
    cfg = load_config("compact")
    cfg["model"].update(width=96, height=72, backbone_weights=None)  # random weights
    cfg["model"]["stage2"]["roi_crop"] = None
    for stage in ("stage1", "stage2"):
        cfg["model"][stage].pop("backbone_weights", None)
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def run_json(capsys, *argv) -> tuple[int, dict]:
    code = main(["run", *argv, "--json"])
    return code, json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_three_real_frames_end_to_end_with_metric_paths_and_a_bag(tmp_path, tiny_config,
                                                                   capsys):
    from rosbags.highlevel import AnyReader

    root = tum_folder(tmp_path / "tum")
    out, bag = tmp_path / "run", tmp_path / "bag"
    code, summary = run_json(capsys, "--source", f"tum:{root}", "--segmenter", "network",
                             "--config", str(tiny_config), "--out", str(out),
                             "--out-bag", str(bag))
    assert code == 0
    assert summary["frames"] == 3 and sum(summary["statuses"].values()) == 3
    assert summary["skipped"] == {"count": 0, "reasons": {}}
    plans = [json.loads(line) for line in (out / "plans.jsonl").read_text().splitlines()]
    assert [p["frame"] for p in plans] == [0, 1, 2]
    assert all(p["status"] in ("reached", "blocked", "oscillating") for p in plans)
    # No mounting in a TUM folder: estimated from each frame's depth (tracked).
    assert [p["mounting"] for p in plans] == ["estimated"] * 3
    assert plans[0]["ground_plane"]["camera_height_m"] == pytest.approx(1.777, abs=0.02)
    assert all(p["path_m"] is not None for p in plans)
    assert sorted(q.name for q in out.glob("overlay_*.png")) == [
        f"overlay_{k:06d}.png" for k in range(3)]
    with AnyReader([bag]) as reader:
        topics = [c.topic for c, _, _ in reader.messages()]
        stamps = sorted({t for _, t, _ in reader.messages()})
    assert topics.count("/smallobstacle/path") == 3 == topics.count("/smallobstacle/overlay")
    # Stamped like the input: the TUM timestamps, exact to the nanosecond.
    assert stamps == [int(Decimal(f"{T0 + k / 30:.6f}") * 10**9) for k in range(3)]


def test_a_bad_frame_yields_a_stop_record_and_the_stream_goes_on(tmp_path, capsys, monkeypatch):
    root = tum_folder(tmp_path / "tum", depth_offsets_s=(0.004, 0.05, 0.0))  # 1: unmatched
    out = tmp_path / "run"
    # Frame 2 fails in the segmenter: also a stop record.
    from smallobstacle.segmenters.range import RangeSegmenter

    step = RangeSegmenter.step

    def failing(self, frame):
        if frame.name.endswith(f"{T0 + 2 / 30:.6f}"):
            raise RuntimeError("boom")
        return step(self, frame)

    monkeypatch.setattr(RangeSegmenter, "step", failing)
    code, summary = run_json(capsys, "--source", f"tum:{root}", "--segmenter", "range",
                             "--out", str(out), "--no-images", "--camera-height-m", "1.8",
                             "--camera-pitch-deg", "29")
    assert code == 0
    assert summary["frames"] == 1
    assert summary["statuses"] == {**{k: v for k, v in summary["statuses"].items()
                                      if k != "stop"}, "stop": 2}
    assert summary["skipped"] == {"count": 2, "reasons": {"unmatched timestamp": 1,
                                                          "segmentation failed": 1}}
    plans = [json.loads(line) for line in (out / "plans.jsonl").read_text().splitlines()]
    assert [(p["frame"], p["status"]) for p in plans][1:] == [(1, "stop"), (2, "stop")]
    assert plans[2]["detail"] == "RuntimeError: boom" and plans[2]["path_px"] == []
    assert plans[0]["mounting"] == "flags" and "ground_plane" not in plans[0]


def test_a_stream_of_only_bad_frames_says_why(tmp_path, capsys):
    root = tum_folder(tmp_path / "tum", depth_offsets_s=(0.05,), frames=(0,))
    code = main(["run", "--source", f"tum:{root}", "--segmenter", "range", "--out",
                 str(tmp_path / "run")])
    assert code == 2
    assert "yielded no frames (1 skipped: {'unmatched timestamp': 1})" in capsys.readouterr().err


def test_an_existing_out_bag_is_refused_before_anything_is_written(tmp_path, capsys):
    """``--out-bag`` naming a folder that exists (or the ``--out`` folder itself) stops
    ``run`` before its first output: no ``--out`` folder, no config.yaml."""
    root = tum_folder(tmp_path / "tum", frames=(0,))
    bag = tmp_path / "bag"
    bag.mkdir()
    out = tmp_path / "run"
    code = main(["run", "--source", f"tum:{root}", "--segmenter", "range", "--out", str(out),
                 "--out-bag", str(bag)])
    assert code == 2 and f"--out-bag {bag}: already exists" in capsys.readouterr().err
    assert not out.exists()
    code = main(["run", "--source", f"tum:{root}", "--segmenter", "range", "--out", str(out),
                 "--out-bag", str(out)])
    assert code == 2 and "the --out folder itself" in capsys.readouterr().err
    assert not out.exists()
