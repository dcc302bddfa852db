"""``smallobstacle label``: labels from geometry alone written as a smallobstacle-v1
dataset, scored against the source's true labels, resumed after an interruption, and the
bad-input cases (no depth, no ground plane, a frame without one, a foreign --out)."""

import json

import numpy as np
import pytest
from test_hha import H, K, W, render_floor_and_box

from smallobstacle.cli import main
from smallobstacle.labels import IGNORE, OBSTACLE, OTHERS, ROAD
from smallobstacle.sources.smallobs import SmallObsDataset, SmallObsWriter

BOXES = [{"forward": (1.6 + 0.05 * i, 1.8 + 0.05 * i), "lateral": (-0.15, 0.15),
          "up": (0.0, 0.10)} for i in range(3)]


def _truth(depth: np.ndarray, surface: np.ndarray) -> np.ndarray:
    truth = np.full((H, W), OTHERS, np.uint8)
    truth[(surface == 0) & (depth > 0)] = ROAD
    truth[surface > 0] = OBSTACLE
    return truth


def _dataset(root, wall_at=None, depthless=False, frames=3):
    """Two sequences of ``frames`` rendered floor-and-box frames with true labels; the
    frame ``wall_at = (sequence, index)`` sees a wall only (no ground plane)."""
    meta = {"width": W, "height": H, "intrinsics": K.to_dict(), "camera_height_m": 1.2,
            "camera_pitch_deg": 15.0, "scenario": "indoor",
            "scene_classes": ["floor", "wall", "window", "ceiling", "furniture", "objects"],
            "road_scene_classes": ["floor"], "sequences": ["seq000", "seq001"]}
    writer = SmallObsWriter(root, meta)
    writer.write_meta()
    rng = np.random.default_rng(0)
    for s, name in enumerate(meta["sequences"]):
        for i in range(frames):
            depth, surface, _ = render_floor_and_box(box=BOXES[i % len(BOXES)])
            truth = _truth(depth, surface)
            if wall_at == (s, i):
                depth = np.full((H, W), 2.0, np.float32)
            if depthless:
                depth = np.zeros((H, W), np.float32)
            writer.write_frame(name, i, rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                               depth, truth)
        writer.write_poses(name, np.arange(frames) / 15.0, np.tile(np.eye(4), (frames, 1, 1)))
    return root


def _label(source, out, *extra):
    return main(["label", "--source", str(source), "--out", str(out), "--no-progress",
                 "--json", *extra])


def _summary(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_label_writes_a_dataset_of_geometry_labels_scored_against_the_truth(tmp_path, capsys):
    data = _dataset(tmp_path / "data")
    assert _label(data, tmp_path / "out") == 0
    summary = _summary(capsys)
    assert summary["frames_read"] == 6 and summary["frames_written"] == 6
    assert summary["skipped_no_plane"] == 0 and summary["sequences"] == ["seq000", "seq001"]
    assert summary["mounting"]["camera_height_m"] == pytest.approx(1.2, abs=0.01)
    assert summary["mounting"]["camera_pitch_deg"] == pytest.approx(15.0, abs=0.2)
    quality = summary["quality"]
    assert quality["frames"] == 6
    assert quality["road"]["precision"] == 1.0 and quality["obstacle"]["precision"] == 1.0
    # the box's lower rows lie in the band between road and obstacle: ignore
    assert quality["road"]["recall"] > 0.6 and quality["obstacle"]["recall"] > 0.5
    assert quality["by_size"]["20-50cm"]["instances_labelled"] == 6
    # labels carried back from the nearer views (poses: the dataset's), scored apart
    assert summary["carry"]["views"] == 6 and summary["carry"]["unposed"] == 0
    assert summary["quality_carried"]["frames"] == 6
    assert summary["labels"]["carry"] == {"method": "carry_back", "horizon_s": 5.0}
    out = SmallObsDataset(tmp_path / "out")
    assert len(out) == 6 and [s.name for s in out.sequences] == ["seq000", "seq001"]
    meta = out.meta
    assert meta["labels"]["method"] == "geometry" and meta["labels"]["ignore"] == 255
    assert meta["labels"]["rule"]["obstacle_height_m"] == 0.05
    assert meta["intrinsics"] == K.to_dict() and meta["scene_classes"][0] == "floor"
    # the model's classes and "not road" (what stands above the floor), which is no road
    assert meta["scene_classes"][-1] == "not road" and meta["road_scene_classes"] == ["floor"]
    not_road_id = len(meta["scene_classes"]) - 1
    assert quality["not_road"]["precision"] == 1.0 and quality["not_road"]["labelled_px"] > 0
    sample = out.sequences[0][0]
    assert set(np.unique(sample.label)) <= {ROAD, OBSTACLE, OTHERS, IGNORE}
    assert set(np.unique(sample.scene)) == {0, not_road_id, IGNORE}
    assert ((sample.scene == 0) == (sample.label == ROAD)).all()
    # stage 2's obstacles and others are not road for stage 1
    assert (sample.scene[np.isin(sample.label, (OBSTACLE, OTHERS))] == not_road_id).all()
    assert out.sequences[0].poses is not None          # the source's poses carried over
    assert (tmp_path / "out" / "overlays" / "seq000_000000.png").is_file()
    seq_meta = json.loads((tmp_path / "out" / "seq000" / "meta.json").read_text())
    assert seq_meta["source_frames"] == ["seq000/000000", "seq000/000001", "seq000/000002"]


def test_the_source_labels_are_never_read_for_the_labels(tmp_path, capsys):
    """The same frames with their true labels swapped for all-obstacle give the same
    labels (only the scores change)."""
    data = _dataset(tmp_path / "data")
    assert _label(data, tmp_path / "a") == 0
    capsys.readouterr()
    for seq in ("seq000", "seq001"):
        for i in range(3):
            import cv2

            cv2.imwrite(str(data / seq / "label" / f"{i:06d}.png"),
                        np.full((H, W), OBSTACLE, np.uint8))
    assert _label(data, tmp_path / "b") == 0
    assert _summary(capsys)["quality"]["road"]["precision"] == 0.0
    for seq in ("seq000", "seq001"):
        a = (tmp_path / "a" / seq / "label" / "000001.png").read_bytes()
        assert a == (tmp_path / "b" / seq / "label" / "000001.png").read_bytes()


def test_every_k_and_a_frame_without_a_plane_is_skipped_and_counted(tmp_path, capsys):
    data = _dataset(tmp_path / "data", wall_at=(1, 1))
    assert _label(data, tmp_path / "out") == 0
    summary = _summary(capsys)
    assert summary["frames_tried"] == 6 and summary["skipped_no_plane"] == 1
    assert summary["frames_written"] == 5
    seq_meta = json.loads((tmp_path / "out" / "seq001" / "meta.json").read_text())
    assert seq_meta["source_frames"] == ["seq001/000000", "seq001/000002"]
    assert seq_meta["skipped_no_plane"] == 1
    assert _label(data, tmp_path / "every", "--every", "2", "--no-carry") == 0
    summary = _summary(capsys)
    assert summary["frames_read"] == 6 and summary["frames_tried"] == 4
    assert summary["frames_written"] == 4                 # frames 0 and 2 of each
    assert summary["carry"] is None and summary["quality_carried"] is None
    assert summary["labels"]["carry"] is None


def test_label_resumes_after_an_interruption(tmp_path, capsys, monkeypatch):
    data = _dataset(tmp_path / "data")
    assert _label(data, tmp_path / "whole") == 0
    whole = _summary(capsys)
    calls = {"n": 0}
    original = SmallObsWriter.write_frame

    def interrupted(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt
        return original(self, *args, **kwargs)

    monkeypatch.setattr(SmallObsWriter, "write_frame", interrupted)
    assert _label(data, tmp_path / "out") == 130
    monkeypatch.setattr(SmallObsWriter, "write_frame", original)
    capsys.readouterr()
    assert _label(data, tmp_path / "out") == 2              # not without --resume
    assert "--resume" in capsys.readouterr().err
    kept = (tmp_path / "out" / "seq000" / "label" / "000000.png").stat().st_mtime_ns
    assert _label(data, tmp_path / "out", "--resume") == 0
    summary = _summary(capsys)
    assert summary["frames_kept"] == 4 and summary["frames_written"] == 2
    assert summary["quality"] == whole["quality"]
    assert (tmp_path / "out" / "seq000" / "label" / "000000.png").stat().st_mtime_ns == kept
    for seq in ("seq000", "seq001"):
        for sub in ("label", "scene", "depth"):
            for i in range(3):
                name = f"{seq}/{sub}/{i:06d}.png"
                assert (tmp_path / "out" / name).read_bytes() == \
                    (tmp_path / "whole" / name).read_bytes(), name
    # a resume with other settings is refused
    assert _label(data, tmp_path / "out", "--resume", "--every", "2") == 2
    assert "other settings" in capsys.readouterr().err


def test_out_onto_a_folder_not_ours_is_refused_and_nothing_deleted(tmp_path, capsys):
    data = _dataset(tmp_path / "data")
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "todo.txt").write_text("keep me")
    assert _label(data, notes) == 2
    assert "not an earlier `smallobstacle label` run" in capsys.readouterr().err
    assert sorted(p.name for p in notes.iterdir()) == ["todo.txt"]
    assert _label(data, data, "--resume") == 2            # the source dataset itself
    assert "not an earlier" in capsys.readouterr().err
    assert (data / "seq000" / "label" / "000000.png").is_file()
    # an earlier run of ours with a stranger's file in it: refused too
    assert _label(data, tmp_path / "out") == 0
    (tmp_path / "out" / "seq000" / "mine.txt").write_text("x")
    assert _label(data, tmp_path / "out", "--resume") == 2
    assert "mine.txt" in capsys.readouterr().err
    assert (tmp_path / "out" / "seq000" / "mine.txt").is_file()


def test_a_source_without_depth_is_one_line(tmp_path, capsys):
    data = _dataset(tmp_path / "data", depthless=True)
    assert _label(data, tmp_path / "out") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert str(data) in err and "no depth readings in any of the 6 frames tried" in err
    assert not (tmp_path / "out").exists()


def test_a_recording_without_any_ground_plane_says_how_many_frames_were_tried(tmp_path, capsys):
    from tinydata import tiny_dataset  # a flat 2 m wall in every frame

    data = tiny_dataset(tmp_path / "data", frames=4)
    assert _label(data, tmp_path / "out") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "no ground plane found in any of the 4 frames tried" in err
    assert not (tmp_path / "out").exists()
