"""The smallobstacle-v1 format: round trip, minimal datasets, half-written frames, errors."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from smallobstacle.frame import CameraIntrinsics, InputError, depth_from_mm, depth_to_mm
from smallobstacle.sources.smallobs import (
    FORMAT,
    Sample,
    SmallObsDataset,
    SmallObsWriter,
    complete_frames,
    read_flo,
    read_tum,
    write_flo,
)

H, W = 24, 32


def _meta(sequences=("seq000",)) -> dict:
    return {"width": W, "height": H,
            "intrinsics": CameraIntrinsics.default(W, H).to_dict(),
            "camera_height_m": 1.2, "camera_pitch_deg": 15.0, "scenario": "indoor",
            "scene_classes": ["floor", "wall", "window", "ceiling", "furniture", "objects"],
            "road_scene_classes": ["floor"], "sequences": list(sequences)}


def _arrays(rng: np.random.Generator) -> dict:
    flow = rng.normal(0, 3, (H, W, 2)).astype(np.float32)
    valid = rng.random((H, W)) > 0.2
    depth = rng.uniform(0.3, 9.0, (H, W)).astype(np.float32)
    depth[0, :5] = 0.0
    return dict(rgb=rng.integers(0, 256, (H, W, 3), dtype=np.uint8), depth=depth,
                label=rng.choice(np.array([0, 1, 2, 255], np.uint8), (H, W)),
                scene=rng.integers(0, 6, (H, W), dtype=np.uint8),
                instance=rng.integers(0, 60000, (H, W), dtype=np.uint16),
                flow=flow, flow_valid=valid,
                path={"annotators": [[[23, 16], [10, 15]], [[23, 16], [11, 17], [10, 16]]],
                      "mean": [[23, 16], [10.5, 16.25]]})


def _poses(n: int, rng: np.random.Generator) -> np.ndarray:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 0.5, (n, 3))).as_matrix()
    poses[:, :3, 3] = rng.normal(0, 3, (n, 3))
    return poses


def test_round_trip_is_exact_for_every_file(tmp_path):
    rng = np.random.default_rng(0)
    writer = SmallObsWriter(tmp_path, _meta())
    writer.write_meta()
    frames = [_arrays(rng) for _ in range(2)]
    for k, a in enumerate(frames):
        writer.write_frame("seq000", k, **a)
    poses = _poses(2, rng)
    writer.write_poses("seq000", np.array([0.0, 1 / 30]), poses)

    ds = SmallObsDataset(tmp_path)
    assert [s.name for s in ds.sequences] == ["seq000"] and len(ds) == 2
    for k, s in enumerate(ds):
        a = frames[k]
        assert s.index == k and s.sequence == "seq000"
        np.testing.assert_array_equal(s.frame.rgb, a["rgb"])
        np.testing.assert_array_equal(s.frame.depth, depth_from_mm(depth_to_mm(a["depth"])))
        assert s.frame.depth[0, 0] == 0.0
        np.testing.assert_array_equal(s.label, a["label"])
        np.testing.assert_array_equal(s.scene, a["scene"])
        np.testing.assert_array_equal(s.instance, a["instance"])
        assert s.instance.dtype == np.uint16
        np.testing.assert_array_equal(s.flow_valid, a["flow_valid"])
        np.testing.assert_array_equal(s.flow[a["flow_valid"]], a["flow"][a["flow_valid"]])
        assert np.isnan(s.flow[~a["flow_valid"]]).all()
        np.testing.assert_array_equal(s.path_mean, np.array(a["path"]["mean"]))
        assert [p.tolist() for p in s.path_annotators] == a["path"]["annotators"]
        np.testing.assert_allclose(s.frame.pose, poses[k], atol=1e-12)
        assert s.frame.timestamp == [0.0, 1 / 30][k]
        assert s.frame.intrinsics == CameraIntrinsics.default(W, H)
        assert (s.frame.camera_height_m, s.frame.camera_pitch_deg) == (1.2, 15.0)
    assert ds.unavailable_metrics() == {}
    assert not any(".partial" in p.name for p in tmp_path.rglob("*"))


def test_flo_file_is_middlebury_layout(tmp_path):
    flow = np.arange(2 * 3 * 2, dtype=np.float32).reshape(2, 3, 2)
    valid = np.array([[True, False, True], [True, True, True]])
    write_flo(tmp_path / "a.flo", flow, valid)
    raw = (tmp_path / "a.flo").read_bytes()
    assert len(raw) == 12 + 2 * 3 * 2 * 4
    assert np.frombuffer(raw[:4], "<f4")[0] == np.float32(202021.25)
    assert np.frombuffer(raw[4:12], "<i4").tolist() == [3, 2]  # width, height
    body = np.frombuffer(raw[12:], "<f4")
    assert body[:2].tolist() == [0.0, 1.0] and (body[2:4] > 1e9).all()
    back, ok = read_flo(tmp_path / "a.flo")
    np.testing.assert_array_equal(ok, valid)
    np.testing.assert_array_equal(back[valid], flow[valid])


def test_tum_poses_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    poses = _poses(5, rng)
    SmallObsWriter(tmp_path, _meta()).write_poses("s", np.arange(5) * 0.1, poses)
    lines = [ln for ln in (tmp_path / "s" / "poses.txt").read_text().splitlines()
             if not ln.startswith("#")]
    assert len(lines) == 5 and all(len(ln.split()) == 8 for ln in lines)
    t, back = read_tum(tmp_path / "s" / "poses.txt")
    np.testing.assert_allclose(t, np.arange(5) * 0.1)
    np.testing.assert_allclose(back, poses, atol=1e-12)


def test_required_files_only_dataset_reads_and_names_missing_metrics(tmp_path):
    rng = np.random.default_rng(2)
    meta = _meta()
    del meta["scene_classes"], meta["road_scene_classes"]
    writer = SmallObsWriter(tmp_path, meta)
    writer.write_meta()
    a = _arrays(rng)
    a["label"][:] = 0
    a["label"][5:8, 5:8] = 1   # one obstacle ...
    a["label"][15, 20] = 1     # ... and another
    writer.write_frame("seq000", 0, a["rgb"], a["depth"], a["label"])
    ds = SmallObsDataset(tmp_path)
    (s,) = list(ds)
    assert s.scene is s.instance is s.flow is s.flow_valid is s.path_mean is None
    assert s.frame.pose is None and s.frame.timestamp == 0.0
    assert set(ds.unavailable_metrics()) == {"miou1", "hausdorff", "temporal_consistency"}
    assert "path/" in ds.unavailable_metrics()["hausdorff"]
    assert ds.available_metrics() == ["miou2", "odr", "nofp"]
    ids = s.obstacle_instances()
    assert ids.max() == 2 and (ids > 0).sum() == 10
    assert any("8-connected" in n for n in ds.notes)


def test_half_written_frame_is_not_accepted(tmp_path):
    rng = np.random.default_rng(3)
    writer = SmallObsWriter(tmp_path, _meta())
    writer.write_meta()
    for k in range(3):
        writer.write_frame("seq000", k, **_arrays(rng))
    seq = tmp_path / "seq000"
    # frame 2 interrupted: its label is only a temporary file
    os.replace(seq / "label" / "000002.png", seq / "label" / ".000002.png.123.partial")
    assert complete_frames(seq) == 2
    ds = SmallObsDataset(tmp_path)
    assert len(ds) == 2 and [s.index for s in ds] == [0, 1]
    with pytest.raises(IndexError):
        ds.sequences[0][2]


def test_frames_after_a_gap_are_ignored_and_noted(tmp_path):
    rng = np.random.default_rng(4)
    writer = SmallObsWriter(tmp_path, _meta())
    writer.write_meta()
    for k in range(3):
        writer.write_frame("seq000", k, **_arrays(rng))
    (tmp_path / "seq000" / "rgb" / "000001.png").unlink()
    ds = SmallObsDataset(tmp_path)
    assert len(ds) == 1
    assert any("frames from 1 on are ignored" in n for n in ds.notes)


def test_per_sequence_meta_overrides_root(tmp_path):
    rng = np.random.default_rng(5)
    writer = SmallObsWriter(tmp_path, _meta(("a", "b")))
    writer.write_meta()
    for name in ("a", "b"):
        writer.write_frame(name, 0, **_arrays(rng))
    writer.write_sequence_meta("b", {"camera_height_m": 0.8,
                                     "intrinsics": {"fx": 30.0, "fy": 31.0, "cx": 15.5,
                                                    "cy": 11.5}})
    ds = SmallObsDataset(tmp_path)
    a, b = (seq[0].frame for seq in ds.sequences)
    assert a.camera_height_m == 1.2 and b.camera_height_m == 0.8
    assert b.intrinsics == CameraIntrinsics(30.0, 31.0, 15.5, 11.5)
    assert b.camera_pitch_deg == 15.0  # not overridden


def _dataset_with_one_frame(tmp_path):
    writer = SmallObsWriter(tmp_path, _meta())
    writer.write_meta()
    writer.write_frame("seq000", 0, **_arrays(np.random.default_rng(6)))
    return tmp_path / "seq000"


def test_missing_meta_json_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="meta.json: missing"):
        SmallObsDataset(tmp_path)


def test_wrong_format_string_is_an_input_error(tmp_path):
    _dataset_with_one_frame(tmp_path)
    meta = json.loads((tmp_path / "meta.json").read_text())
    meta["format"] = "smallobstacle-v0"
    (tmp_path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match=f"expected '{FORMAT}'"):
        SmallObsDataset(tmp_path)


@pytest.mark.parametrize("sub, payload, message", [
    ("rgb", b"not a png", "000000.png: unreadable image"),
    ("depth", None, "expected 16-bit 1-channel PNG"),
    ("label", "size", "size 16x24, meta.json says 32x24"),
    ("flow", b"PIEH", "not a Middlebury .flo"),
    ("path", b"{\"mean\": [1, 2]}", "mean must be a non-empty list"),
])
def test_bad_frame_files_raise_input_errors_naming_the_file(tmp_path, sub, payload, message):
    import cv2

    seq = _dataset_with_one_frame(tmp_path)
    ext = {"flow": "flo", "path": "json"}.get(sub, "png")
    target = seq / sub / f"000000.{ext}"
    if payload is None:  # an 8-bit depth image
        cv2.imwrite(str(target), np.zeros((H, W), np.uint8))
    elif payload == "size":
        cv2.imwrite(str(target), np.zeros((H, W // 2), np.uint8))
    else:
        target.write_bytes(payload)
    ds = SmallObsDataset(tmp_path)
    with pytest.raises(InputError, match=message) as err:
        ds.sequences[0][0]
    assert str(target) in str(err.value)


def test_label_values_outside_the_classes_are_rejected(tmp_path):
    import cv2

    seq = _dataset_with_one_frame(tmp_path)
    cv2.imwrite(str(seq / "label" / "000000.png"), np.full((H, W), 7, np.uint8))
    with pytest.raises(InputError, match=r"label values \[7\]"):
        SmallObsDataset(tmp_path).sequences[0][0]


def test_too_few_poses_is_an_input_error(tmp_path):
    seq = _dataset_with_one_frame(tmp_path)
    (seq / "poses.txt").write_text("# empty\n")
    with pytest.raises(InputError, match="0 poses for 1 frames"):
        SmallObsDataset(tmp_path)


def test_obstacle_instances_of_a_given_map_are_renumbered_for_the_metrics():
    label = np.zeros((6, 8), np.uint8)
    instance = np.zeros((6, 8), np.uint16)
    label[1:3, 1:3], instance[1:3, 1:3] = 1, 300  # dataset ids need not run 1..n
    label[4, 5:7], instance[4, 5:7] = 1, 7
    s = Sample(None, label, None, instance, None, None, None, None, "seq000", 0)
    ids = s.obstacle_instances()
    assert ids.dtype == np.int32 and ids[1, 1] == 2 and ids[4, 5] == 1 and ids.max() == 2
    s.instance = None  # without a map: the 8-connected components of label == 1
    np.testing.assert_array_equal(np.unique(s.obstacle_instances()), [0, 1, 2])
