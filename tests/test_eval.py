"""``smallobstacle eval`` and the Evaluator: known predictions on a tiny dataset give known
numbers (ODR Eq. 16, NOFP Eq. 17, mIoU by class name, bins, missing metrics as null)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from smallobstacle import labels
from smallobstacle.cli import main
from smallobstacle.evaluation.evaluator import Evaluator, obstacle_geometry, predicted_obstacles
from smallobstacle.frame import CameraIntrinsics, InputError
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.pipeline import Pipeline
from smallobstacle.planning.backhalf import BackHalf
from smallobstacle.segmenters import GroundTruthSegmenter, SegResult
from smallobstacle.sources import open_source
from smallobstacle.sources.base import with_sequence_starts
from smallobstacle.sources.smallobs import SmallObsWriter

H, W = 48, 64
K = CameraIntrinsics.default(W, H)          # fx = 52.5
DEPTH_M = 2.0
A = (slice(30, 34), slice(10, 14))           # obstacle A: 4 x 4 px -> 4 * 2 / 52.5 = 0.152 m
B = (slice(36, 40), slice(40, 46))           # obstacle B: 6 px wide -> 0.229 m
BLOB = (slice(42, 45), slice(25, 28))        # where a false obstacle goes (road in truth)
CLASSES = ["floor", "wall"]
KEYS = {"miou1", "miou2", "odr", "nofp", "odr_refined", "nofp_refined", "odr_refined_off_road",
        "odr_headline_by_size", "odr_by_size",
        "odr_by_distance", "hausdorff_m", "temporal_consistency", "fps", "frames",
        "segmenter", "model", "network", "data", "skipped", "overrides", "config_sha256",
        "odometry_drift"}


def _truth() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    label = np.full((H, W), labels.OTHERS, np.uint8)
    label[24:] = labels.ROAD
    instance = np.zeros((H, W), np.uint16)
    for k, box in enumerate((A, B), start=1):
        label[box] = labels.OBSTACLE
        instance[box] = 10 * k
    scene = np.where(label == labels.OTHERS, 1, 0).astype(np.uint8)   # wall / floor
    return label, instance, scene


def write_dataset(root, scene=True, path=True, drop=None) -> str:
    """2 sequences x 2 frames, 64x48, a static view: two obstacles on the floor at 2 m."""
    meta = {"width": W, "height": H, "intrinsics": K.to_dict(), "camera_height_m": 1.2,
            "camera_pitch_deg": 15.0, "scenario": "indoor", "sequences": ["s0", "s1"]}
    if scene:
        meta.update(scene_classes=CLASSES, road_scene_classes=["floor"])
    writer = SmallObsWriter(root, meta)
    writer.write_meta()
    label, instance, scene_map = _truth()
    rgb = np.full((H, W, 3), 128, np.uint8)
    depth = np.full((H, W), DEPTH_M, np.float32)
    route = {"mean": [[47, 32], [30, 32]]} if path else None
    for seq in ("s0", "s1"):
        for k in range(2):
            flow = np.zeros((H, W, 2), np.float32) if k else None
            writer.write_frame(seq, k, rgb, depth, label, scene=scene_map if scene else None,
                               instance=instance, flow=flow, path=route)
    if drop:
        for f in (root / "s1" / drop).iterdir():
            f.unlink()
        (root / "s1" / drop).rmdir()
    return str(root)


class StubSegmenter:
    """Returns the true labels edited: ``miss`` boxes turned to road, ``blob_frames``
    (indices in the stream) get a false obstacle blob on the road; scene ids in its own
    class list ``("wall", "sky", "floor")``."""

    scene_classes = ("wall", "sky", "floor")

    def __init__(self, miss=(), blob_frames=()):
        self.miss, self.blob_frames, self.k = miss, set(blob_frames), 0

    def reset(self):
        pass

    def step(self, frame):
        label = frame.extras["label"].copy()
        for box in self.miss:
            label[box] = labels.ROAD
        if self.k in self.blob_frames:
            label[BLOB] = labels.OBSTACLE
        self.k += 1
        scene = np.where(frame.extras["scene"] == 1, 0, 2).astype(np.uint8)  # by name
        road = (label == labels.ROAD).astype(np.uint8)
        return SegResult(scene, (label != labels.OTHERS).astype(np.uint8), label, road,
                         {"total": 1.0})


def evaluate(data: str, segmenter, **kwargs) -> dict:
    ev = Evaluator(CLASSES, getattr(segmenter, "scene_classes", ()), **kwargs)
    pipe = Pipeline(segmenter, BackHalf())
    for starts, frame in with_sequence_starts(open_source(data)):
        if starts:
            pipe.reset()
            ev.reset()
        ev.update(frame, pipe.step(frame))
    return ev.report()


def _dense(path: np.ndarray, step: float = 0.001) -> np.ndarray:
    """The polyline ``path`` (N, 2) as points at most ``step`` apart."""
    pieces = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        pieces.append(a + np.linspace(0, 1, n + 1)[1:, None] * (b - a))
    return np.concatenate(pieces)


def _expected_hausdorff_m(data: str, range_m: float = 5.0) -> float:
    """The Hausdorff distance eval should report on ``data`` with the true segmentation,
    computed without evaluation.py: the route's pixels (row, col) intersected with the
    ground by hand (camera 1.2 m up, pitched 15 deg down), the plan's metric path, both
    cut to ``range_m`` ahead, and scipy's directed Hausdorff both ways, per frame."""
    from scipy.spatial.distance import directed_hausdorff

    pitch = np.radians(15.0)
    # camera axes (x right, y down, z forward) in the robot frame (x forward, y left, z up)
    axes = np.array([[0.0, -np.sin(pitch), np.cos(pitch)],
                     [-1.0, 0.0, 0.0],
                     [0.0, -np.cos(pitch), -np.sin(pitch)]])
    pipe = Pipeline(GroundTruthSegmenter(), BackHalf())
    distances = []
    for starts, frame in with_sequence_starts(open_source(data)):
        if starts:
            pipe.reset()
        plan = pipe.step(frame).plan
        rows, cols = frame.extras["path_mean"].T
        rays = axes @ np.stack([(cols - K.cx) / K.fx, (rows - K.cy) / K.fy,
                                np.ones_like(rows)])
        truth = (rays * (1.2 / -rays[2]))[:2].T  # where each ray meets the ground, 1.2 m down
        truth = truth[truth[:, 0] <= range_m]
        planned = plan.path_m[plan.path_m[:, 0] <= range_m]
        a, b = _dense(planned), _dense(truth)
        distances.append(max(directed_hausdorff(a, b)[0], directed_hausdorff(b, a)[0]))
    assert len(distances) == 4
    return float(np.median(distances))


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("tiny"))


def test_ground_truth_segmenter_scores_perfectly(data):
    r = evaluate(data, GroundTruthSegmenter())
    assert r["frames"] == 4
    assert r["miou1"] == 1.0 and r["miou2"] == 1.0
    assert r["odr"] == 1.0 and r["nofp"] == 0.0
    assert r["temporal_consistency"] == 1.0          # static view, zero flow
    # The planned path against the route projected by hand, by scipy: 0.343 m, the
    # plan's far end (3.27 m ahead, 0.12 m left) from the route's (2.96 m, 0.03 m right).
    expected = _expected_hausdorff_m(data)
    assert expected == pytest.approx(0.343, abs=0.002)
    assert r["hausdorff_m"]["median"] == pytest.approx(expected, abs=0.006)  # 1 cm resampling
    assert r["hausdorff_m"]["mean"] == pytest.approx(expected, abs=0.006)
    # A: 4 px x 2 m / 52.5 = 0.152 m, B: 6 px -> 0.229 m. On the ground (pitch 15 deg) A is
    # 1.85 m ahead and 0.76 m left: 2.003 m away; B 1.79 m ahead, 0.42 m right: 1.84 m.
    assert r["odr_by_size"]["10-20cm"] == {"TI": 4, "SPI": 4, "odr": 1.0}
    assert r["odr_by_size"]["20-50cm"] == {"TI": 4, "SPI": 4, "odr": 1.0}
    assert r["odr_by_size"]["5-10cm"] == {"TI": 0, "SPI": 0, "odr": None}
    assert [b["TI"] for b in r["odr_by_distance"].values()] == [4, 4, 0]
    assert r["odr_headline_by_size"]["10-20cm"] == {"TI": 4, "SPI": 4, "odr": 1.0}
    # at 64x48 the morphology's squares are 1 px: the refined road is the raw one
    assert r["odr_refined"] == 1.0 and r["odr_refined_off_road"] == 1.0


def test_missing_one_of_two_obstacles_halves_odr_and_a_false_blob_counts_per_frame(data):
    r = evaluate(data, StubSegmenter(miss=[B], blob_frames=[2]))
    assert r["odr"] == 0.5
    assert r["nofp"] == 0.25                          # one false blob in four frames
    assert r["odr_refined_off_road"] == 0.5           # B is road for the planner too
    assert r["odr_by_size"]["10-20cm"]["odr"] == 1.0 and r["odr_by_size"]["20-50cm"]["odr"] == 0
    # mIoU1: the stub's ids (wall 0, sky 1, floor 2) are mapped to the data's by name.
    assert r["miou1"] == 1.0
    # mIoU2 over 4 frames: B's 24 obstacle pixels predicted as road in each, the blob's 9
    # road pixels as obstacle in one.
    road, obst = 4 * ((H - 24) * W - 40), 4 * 40
    iou_road = (road - 9) / (road + 4 * 24)
    iou_obst = (obst - 4 * 24) / (obst + 9)
    assert r["miou2"] == pytest.approx((iou_road + iou_obst + 1.0) / 3, abs=1e-4)


def test_headline_filters_range_and_area(data):
    # At 64x48 one pixel stands for 100 at 640x480: 2000 px there is 20 px here, so A
    # (16 px) is too small and B (24 px) counts; a false blob of 9 px is not counted.
    r = evaluate(data, StubSegmenter(miss=[B], blob_frames=[0]), min_area_px=2000)
    assert r["odr"] == 0.0 and r["nofp"] == 0.0
    assert r["odr_by_size"]["10-20cm"]["odr"] == 1.0      # the bins keep every obstacle
    assert r["odr_headline_by_size"]["10-20cm"]["TI"] == 0  # only the headline's (B)
    assert r["odr_headline_by_size"]["20-50cm"] == {"TI": 4, "SPI": 0, "odr": 0.0}
    r = evaluate(data, GroundTruthSegmenter(), range_m=1.0)
    assert r["odr"] is None                               # nothing within 1 m


def test_scene_class_lists_map_by_name_and_unknown_classes_count_as_wrong(data):
    class Sky(StubSegmenter):
        def step(self, frame):
            out = super().step(frame)
            out.scene[:12] = 1       # "sky" on half of the wall rows: not a data class
            return out

    r = evaluate(data, Sky())
    wall = 24 * W
    iou_wall = (wall - 12 * W) / wall
    assert r["miou1"] == pytest.approx((1.0 + iou_wall) / 2, abs=1e-4)


def test_the_geometry_labels_not_road_class_is_no_class_for_miou1(data):
    """A geometry-labelled dataset's ``"not road"`` pixels name no class a model predicts:
    they are out of mIoU1, not a class scored 0."""
    ev = Evaluator([*CLASSES, labels.NOT_ROAD_CLASS], StubSegmenter.scene_classes)
    pipe = Pipeline(StubSegmenter(), BackHalf())
    not_road = len(CLASSES)
    for starts, frame in with_sequence_starts(open_source(data)):
        if starts:
            pipe.reset()
            ev.reset()
        result = pipe.step(frame)
        frame.extras["scene"] = np.where(frame.extras["scene"] == 1, not_road,
                                         frame.extras["scene"]).astype(np.uint8)
        frame.extras["scene"][:4] = 1                     # a few wall rows stay wall
        ev.update(frame, result)
    assert ev.report()["miou1"] == 1.0


def test_missing_scene_and_path_files_give_null_not_zero(tmp_path):
    d = write_dataset(tmp_path, scene=False, path=False)
    lines = _cli(["eval", "--data", d, "--segmenter", "ground-truth", "--json"])
    r = json.loads(lines[-1])
    assert set(r) == KEYS
    assert r["miou1"] is None and r["hausdorff_m"] is None
    assert r["odr"] == 1.0 and r["miou2"] == 1.0 and r["model"] is None and r["network"] is None
    # A segmenter without scene output (scene_classes = ()) has no mIoU1 either.
    class NoScene(GroundTruthSegmenter):
        scene_classes = ()

    with_scene = write_dataset(tmp_path / "b")
    assert evaluate(with_scene, GroundTruthSegmenter())["miou1"] == 1.0
    assert evaluate(with_scene, NoScene())["miou1"] is None


def _cli(argv) -> list[str]:
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(argv) == 0
    return out.getvalue().strip().splitlines()


def test_cli_prints_a_table_and_one_json_object_last(data):
    lines = _cli(["eval", "--data", data, "--segmenter", "ground-truth", "--json",
                  "--max-frames", "3"])
    r = json.loads(lines[-1])
    assert set(r) == KEYS and r["frames"] == 3 and r["segmenter"] == "ground-truth"
    assert r["data"] == data and r["fps"] > 0
    assert any(line.strip().startswith("mIoU2 (%)") and line.endswith("100.0")
               for line in lines[:-1])


@pytest.mark.parametrize("drop, missing", [("depth", "s1/depth"), ("label", "s1/label")])
def test_a_folder_in_the_wrong_format_names_the_missing_file(tmp_path, capsys, drop, missing):
    d = write_dataset(tmp_path, drop=drop)
    assert main(["eval", "--data", d, "--segmenter", "ground-truth"]) == 2
    assert missing in capsys.readouterr().err
    (tmp_path / "meta.json").unlink()
    assert main(["eval", "--data", d, "--segmenter", "ground-truth"]) == 2
    assert "meta.json" in capsys.readouterr().err


def test_network_without_weights_or_model_is_refused_with_one_line(data, capsys):
    assert main(["eval", "--data", data, "--config", "paper"]) == 2
    assert "--weights" in capsys.readouterr().err
    with pytest.raises(InputError):
        Evaluator(range_m=0)


def test_obstacle_geometry_from_depth_and_from_the_ground_without_depth():
    ids = np.zeros((H, W), np.int32)
    ids[A] = 1
    ids[B] = 2
    depth = np.full((H, W), DEPTH_M, np.float32)
    depth[B] = 0.0                                   # no reading on B
    ground = GroundModel(K, 1.2, 15.0)
    size, dist = obstacle_geometry(ids, 2, depth, K, 15.0, ground)
    assert size[0] == pytest.approx(4 * DEPTH_M / K.fx)
    # B: where its lowest row meets the ground, centre column 42.5.
    gx, gy = ground.pixel_to_ground(39, 42.5)
    assert dist[1] == pytest.approx(float(np.hypot(gx, gy)))
    z = gx * np.cos(np.radians(15)) + 1.2 * np.sin(np.radians(15))
    assert size[1] == pytest.approx(6 * z / K.fx)
    size, dist = obstacle_geometry(ids, 2, depth, K, 15.0, None)
    assert np.isnan(dist[1]) and np.isnan(size[1])


def test_predicted_obstacles_are_non_road_inside_the_road_contour():
    road = np.zeros((10, 10), np.uint8)
    road[5:] = 1
    road[7, 4] = 0                                   # enclosed: an obstacle
    road[5, 0] = 0                                   # on the contour's edge: not enclosed
    got = predicted_obstacles(road)
    assert got.sum() == 1 and got[7, 4]


def test_bench_morphology_keeps_obstacles_wider_than_the_closing(tmp_path, capsys):
    # at 64x48, k1 = 1/80 gives a 1 px closing (keeps both 4 and 6 px obstacles); k1 = 1/8
    # gives a 7 px closing, which fills the 4 px obstacle A and the 6 px obstacle B
    root = write_dataset(tmp_path / "d")
    assert main(["bench", "morphology", "--data", root, "--k1", "0.0125", "0.125",
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["frames"] == 4
    paper, wide = report["results"]
    assert paper["elements_px"][0] == 1 and wide["elements_px"][0] == 7
    assert paper["obstacles"] == wide["obstacles"] == 8
    assert paper["kept_fraction"] == 1.0 and wide["kept_fraction"] == 0.0
    # A is 10-20 cm (0.15 m) 2-4 m away on the ground, B (lower in the image, nearer)
    # 20-50 cm (0.23 m) under 2 m away
    assert paper["kept"]["10-20cm"] == {"2-4m": {"fraction": 1.0, "n": 4}}
    assert wide["kept"]["20-50cm"] == {"0-2m": {"fraction": 0.0, "n": 4}}
