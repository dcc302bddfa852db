"""SUN RGB-D reader on fixtures laid out like the release (SUNRGBD.zip + SUNRGBDtoolbox)."""

import logging
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import scipy.io

from smallobstacle import labels
from smallobstacle.frame import InputError, depth_from_mm
from smallobstacle.sources import open_source
from smallobstacle.sources.base import FrameSource
from smallobstacle.sources.sunrgbd import SunRGBD, folder_key, sunrgbd_depth

H, W = 48, 64
K = np.array([[518.857901, 0, 284.582449], [0, 519.469611, 208.736166], [0, 0, 1]])
ID = {name: i for i, name in enumerate(labels.SUNRGBD_37, start=1)}


def shifted(mm: np.ndarray) -> np.ndarray:
    """The release's encoding of millimetres: a 3-bit circular shift to the left."""
    mm = mm.astype(np.uint16)
    return (mm << np.uint16(3)) | (mm >> np.uint16(13))


def scene_label() -> np.ndarray:
    """37-class ids: wall on top, floor below with a floor mat, a chair, an unlabelled hole,
    blinds in the wall, books on the right edge."""
    lab = np.full((H, W), ID["wall"], np.uint16)
    lab[20:] = ID["floor"]
    lab[40:, 5:15] = ID["floor_mat"]
    lab[28:34, 28:36] = ID["chair"]
    lab[24:27, 50:54] = 0
    lab[2:10, 10:20] = ID["blinds"]
    lab[10:18, 58:] = ID["books"]
    return lab


def depth_mm(seed: int = 0) -> np.ndarray:
    mm = np.random.default_rng(seed).integers(400, 10000, (H, W)).astype(np.uint16)
    mm[0, :5] = [0, 1234, 8191, 8192, 9000]   # no reading, and across the 13-bit wrap
    return mm


def write_folder(image_root: Path, key: str, *, label: np.ndarray | None = None,
                 label_as: str = "png", seed: int = 0, depth_folder: str = "depth") -> Path:
    folder = image_root / key
    name = key.rsplit("/", 1)[-1]
    for sub in ("image", depth_folder):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    rgb = np.random.default_rng(seed).integers(0, 256, (H, W, 3), np.uint8)
    cv2.imwrite(str(folder / "image" / f"{name}.jpg"), rgb)
    cv2.imwrite(str(folder / depth_folder / f"{name}.png"), shifted(depth_mm(seed)))
    np.savetxt(folder / "intrinsics.txt", K, fmt="%.6f")
    (folder / "annotation2Dfinal").mkdir()
    (folder / "annotation2Dfinal" / "index.json").write_text("{}")
    if label is not None:
        (folder / "label").mkdir()
        if label_as == "png":
            cv2.imwrite(str(folder / "label" / "label.png"), label)
        else:
            np.save(folder / "label" / "label.npy", label)
    return folder


KEYS = ("kv1/NYUdata/NYU0001", "kv1/NYUdata/NYU0002", "kv2/kinect2data/000002_2014-05-26",
        "realsense/lg/2014_10_24-17_41_13-1311000073")


@pytest.fixture
def release(tmp_path):
    image_root = tmp_path / "SUNRGBD"
    for i, key in enumerate(KEYS):
        write_folder(image_root, key, label=scene_label(), seed=i,
                     label_as="npy" if i == 2 else "png")
    return tmp_path


def test_shift_decoding_is_the_circular_shift_in_millimetres():
    mm = np.array([[0, 1, 1234, 8191, 8192, 9000, 65535]], np.uint16)
    depth = sunrgbd_depth(shifted(mm), max_depth_m=None)
    assert depth.dtype == np.float32
    assert np.array_equal(depth, depth_from_mm(mm))
    assert depth[0, 2] == pytest.approx(1.234, abs=2e-7) and depth[0, 0] == 0
    assert depth[0, 5] == pytest.approx(9.0, abs=1e-6) and depth[0, 6] == pytest.approx(65.535)


def test_depth_is_clipped_at_8_m_as_the_toolbox_does():
    mm = np.array([[0, 1234, 7999, 8000, 8192, 9000, 65535]], np.uint16)
    depth = sunrgbd_depth(shifted(mm))
    assert depth.tolist()[0] == pytest.approx([0.0, 1.234, 7.999, 8.0, 8.0, 8.0, 8.0])


def test_release_folder_reads_back_depth_intrinsics_and_mapped_labels(release):
    source = SunRGBD(release)
    assert isinstance(source, FrameSource)
    assert source.ground_truth == frozenset({"label", "scene"})
    frames = list(source)
    assert [f.name for f in frames] == sorted(KEYS)
    f = frames[0]
    folder = release / "SUNRGBD" / f.name
    assert f.rgb.shape == (H, W, 3) and f.rgb.dtype == np.uint8
    jpg = cv2.imread(str(next((folder / "image").glob("*.jpg"))))
    assert np.array_equal(f.rgb, jpg[..., ::-1])
    assert f.depth.dtype == np.float32
    assert np.array_equal(f.depth, np.minimum(depth_from_mm(depth_mm(0)), np.float32(8.0)))
    assert f.depth[0, 0] == 0 and f.depth[0, 4] == 8.0  # 9 m, clipped as the toolbox does
    assert (f.intrinsics.fx, f.intrinsics.fy, f.intrinsics.cx, f.intrinsics.cy) == pytest.approx(
        (518.857901, 519.469611, 284.582449, 208.736166))
    assert f.camera_height_m is None and f.camera_pitch_deg is None
    assert f.extras["sequence"] == f.name and f.extras["prev_rgb"] is None
    cls = {c: i for i, c in enumerate(labels.INDOOR_SCENE_CLASSES)}
    scene = f.extras["scene"]
    assert scene.dtype == np.uint8 and scene.shape == (H, W)
    assert scene[45, 8] == cls["floor"]      # floor_mat -> floor
    assert scene[5, 12] == cls["window"]     # blinds -> window
    assert scene[0, 40] == cls["wall"]
    assert scene[30, 30] == cls["furniture"]  # chair
    assert scene[12, 60] == cls["objects"]   # books
    assert scene[25, 51] == labels.IGNORE    # unlabelled
    assert np.array_equal(f.extras["source_label37"], scene_label().astype(np.uint8))
    # .npy labels read the same
    assert np.array_equal(frames[2].extras["scene"], scene)


def test_stage2_label_is_the_eq3_rule_on_the_floor(release):
    f = next(iter(SunRGBD(release)))
    lab = f.extras["label"]
    assert lab[45, 8] == labels.ROAD and lab[47, 0] == labels.ROAD   # floor mat, floor
    assert (lab[28:34, 28:36] == labels.OBSTACLE).all()              # chair on the floor
    assert (lab[24:27, 50:54] == labels.IGNORE).all()                # unlabelled, enclosed
    assert (lab[:20] == labels.OTHERS).all()                         # the wall
    assert (lab == labels.OBSTACLE).sum() == 6 * 8


def test_split_file_lists_folders_by_toolbox_path_or_relative(release):
    (release / "train.txt").write_text(
        "# trainval\n/n/fs/sun3d/data/SUNRGBD/kv2/kinect2data/000002_2014-05-26/\n"
        "kv1/NYUdata/NYU0002\n")
    (release / "test.txt").write_text("SUNRGBD/kv1/NYUdata/NYU0001\n")
    train = SunRGBD(release, "train")
    assert [f.name for f in train] == ["kv1/NYUdata/NYU0002", "kv2/kinect2data/000002_2014-05-26"]
    assert [f.name for f in SunRGBD(release, "test")] == ["kv1/NYUdata/NYU0001"]


def test_split_file_second_column_names_the_label_png(tmp_path):
    write_folder(tmp_path / "SUNRGBD", "kv1/NYUdata/NYU0001", label=None)
    lab = scene_label()
    lab[:] = ID["floor"]
    (tmp_path / "labels37").mkdir()
    cv2.imwrite(str(tmp_path / "labels37" / "000001.png"), lab.astype(np.uint8))
    (tmp_path / "test.txt").write_text("kv1/NYUdata/NYU0001 labels37/000001.png\n")
    (f,) = SunRGBD(tmp_path, "test")
    assert (f.extras["label"] == labels.ROAD).all()


def test_allsplit_mat_gives_the_toolbox_split(release):
    mat = release / "SUNRGBDtoolbox" / "traintestSUNRGBD"
    mat.mkdir(parents=True)
    prefix = "/n/fs/sun3d/data/SUNRGBD/"
    alltrain = np.array([[prefix + KEYS[3], prefix + KEYS[0]]], dtype=object)
    alltest = np.array([[prefix + KEYS[1] + "/"]], dtype=object)
    scipy.io.savemat(mat / "allsplit.mat", {"alltrain": alltrain, "alltest": alltest})
    assert [f.name for f in SunRGBD(release, "train")] == sorted([KEYS[0], KEYS[3]])
    (f,) = SunRGBD(release, "test")
    assert f.name == KEYS[1]
    # a folder the split names but the disk lacks is an error naming it
    scipy.io.savemat(mat / "allsplit.mat", {"alltrain": np.array([[prefix + "kv1/x/NYU9"]],
                                                                   dtype=object),
                                            "alltest": alltest})
    with pytest.raises(InputError, match=r"kv1/x/NYU9/intrinsics.txt"):
        SunRGBD(release, "train")


def test_missing_root_split_or_unknown_split_are_clear_errors(release, tmp_path):
    with pytest.raises(InputError, match="no such folder"):
        SunRGBD(tmp_path / "nope")
    with pytest.raises(InputError, match=r"train.txt.*allsplit.mat"):
        SunRGBD(release, "train")
    with pytest.raises(InputError, match="unknown split"):
        SunRGBD(release, "val")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no image folders"):
        SunRGBD(tmp_path / "empty")


def test_corrupt_image_is_skipped_counted_and_the_stream_goes_on(release, caplog):
    bad = release / "SUNRGBD" / KEYS[1] / "image" / "NYU0002.jpg"
    bad.write_bytes(b"not a jpeg")
    (release / "SUNRGBD" / KEYS[2] / "label" / "label.npy").unlink()
    source = SunRGBD(release)
    with caplog.at_level(logging.WARNING):
        names = [f.name for f in source]
    assert names == [KEYS[0], KEYS[3]]
    assert source.skipped == {"unreadable image": 1, "missing label": 1}
    assert "NYU0002" in caplog.text


def test_unlabelled_release_carries_no_ground_truth_and_bfx_depth(tmp_path):
    write_folder(tmp_path, "kv1/NYUdata/NYU0001", depth_folder="depth_bfx", seed=3)
    source = SunRGBD(tmp_path, depth_folder="depth_bfx")
    assert source.ground_truth == frozenset()
    (f,) = source
    assert "label" not in f.extras
    assert np.array_equal(f.depth, np.minimum(depth_from_mm(depth_mm(3)), np.float32(8.0)))
    assert list(SunRGBD(tmp_path)) == [] and SunRGBD(tmp_path).entries  # no depth/ folder


def test_resize_scales_intrinsics_and_limit_stops_early(release):
    source = SunRGBD(release, size=(24, 32), limit=2)
    frames = list(source)
    assert len(frames) == 2 and frames[0].rgb.shape == (24, 32, 3)
    assert frames[0].extras["label"].shape == (24, 32)
    assert frames[0].intrinsics.fx == pytest.approx(518.857901 / 2)
    assert frames[0].intrinsics.cx == pytest.approx((284.582449 + 0.5) / 2 - 0.5)


def test_open_source_spec_and_trainer_attributes(release):
    (release / "test.txt").write_text(KEYS[0] + "\n")
    source = open_source(f"sunrgbd:{release}:test")
    assert isinstance(source, SunRGBD) and source.split == "test"
    assert source.scene_classes == labels.INDOOR_SCENE_CLASSES
    assert source.road_scene_classes == ("floor",)
    assert len(list(open_source(f"sunrgbd:{release}", limit=3))) == 3
    with pytest.raises(InputError):
        open_source(f"sunrgbd:{release}/missing")


def test_folder_key_strips_the_toolbox_prefix():
    assert folder_key("/n/fs/sun3d/data/SUNRGBD/kv1/NYUdata/NYU0001/") == "kv1/NYUdata/NYU0001"
    assert folder_key("SUNRGBD/xtion/sun3ddata/a") == "xtion/sun3ddata/a"
    assert folder_key("kv2/align_kv2/b") == "kv2/align_kv2/b"


def test_toolbox_seg_mat_labels_through_h5py(release):
    h5py = pytest.importorskip("h5py")
    meta_dir = release / "SUNRGBDtoolbox" / "Metadata"
    meta_dir.mkdir(parents=True)
    for key in KEYS:  # no converted labels: the toolbox's are the only ones
        for f in (release / "SUNRGBD" / key / "label").iterdir():
            f.unlink()
    order = [KEYS[2], KEYS[0], KEYS[1], KEYS[3]]  # the Meta order, not sorted
    meta = np.zeros((1, len(order)), dtype=[("sequenceName", "O"), ("rgbpath", "O")])
    for i, key in enumerate(order):
        meta[0, i] = ("SUNRGBD/" + key, f"/n/fs/sun3d/data/SUNRGBD/{key}/image/x.jpg")
    scipy.io.savemat(meta_dir / "SUNRGBDMeta.mat", {"SUNRGBDMeta": meta})
    with h5py.File(meta_dir / "SUNRGBD2Dseg.mat", "w", userblock_size=512) as f:
        refs = []
        for i, _ in enumerate(order):
            lab = scene_label()
            lab[0, 0] = ID["bed"] if i == 1 else ID["wall"]  # marks which entry was read
            refs.append(f.create_dataset(f"#refs#/{i}", data=lab.T.astype(np.float64)).ref)
        f.create_dataset("SUNRGBD2Dseg/seglabel", data=np.array(refs, h5py.ref_dtype)[:, None])
    source = SunRGBD(release)
    frames = list(source)
    by_name = {fr.name: fr for fr in frames}
    cls = labels.INDOOR_SCENE_CLASSES
    assert by_name[KEYS[0]].extras["scene"][0, 0] == cls.index("furniture")   # bed
    assert by_name[KEYS[1]].extras["scene"][0, 0] == cls.index("wall")
    assert by_name[KEYS[0]].extras["scene"][45, 8] == cls.index("floor")


def test_toolbox_seg_mat_without_h5py_is_a_clear_error(release, monkeypatch):
    import builtins

    meta_dir = release / "SUNRGBDtoolbox" / "Metadata"
    meta_dir.mkdir(parents=True)
    (meta_dir / "SUNRGBD2Dseg.mat").write_bytes(b"MATLAB 7.3 MAT-file")
    (release / "SUNRGBD" / KEYS[0] / "label" / "label.png").unlink()
    real_import = builtins.__import__

    def no_h5py(name, *args, **kwargs):
        if name == "h5py":
            raise ImportError("no h5py")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_h5py)
    with pytest.raises(InputError, match="needs h5py"):
        SunRGBD(release)


def test_docs_table_is_the_labels_lut():
    doc = (Path(__file__).parents[1] / "docs" / "datasets.md").read_text()
    rows = re.findall(r"^\| (\d+) \| `(\w+)` \| (\w+) \|", doc, re.M)
    lut = labels.sunrgbd_to_scene_lut()
    assert [(int(i), n) for i, n, _ in rows] == list(enumerate(labels.SUNRGBD_37, start=1))
    assert [labels.INDOOR_SCENE_CLASSES.index(s) for _, _, s in rows] == list(lut[1:38])


def test_train_reads_a_sunrgbd_release_into_its_cache(release, tmp_path, capsys):
    import json

    from tinyconfig import tiny_config_file

    from smallobstacle.cli import main
    from smallobstacle.training.data import TrainCache

    path = tiny_config_file(tmp_path)
    out = tmp_path / "run"
    assert main(["train", "--config", str(path), "--data", f"sunrgbd:{release}", "--out",
                 str(out), "--epochs", "1", "--no-progress", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["frames"] == 4
    cache = TrainCache.open(out / "cache")
    # every image is its own sequence: no pairs; indoor ids keep theirs in "both"
    assert cache.arrays["prev"].tolist() == [-1, -1, -1, -1]
    assert set(np.unique(cache.arrays["scene"])) <= set(range(6)) | {255}
