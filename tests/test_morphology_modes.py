"""The closing's modes (planning/morphology.py): paper, ground (a fixed size on the ground
per row) and keep_obstacles (stage 2's obstacle components survive the closing)."""

import json
import math

import numpy as np
import pytest
from tinydata import tiny_dataset

from smallobstacle.cli import main
from smallobstacle.commands._common import config_sha256
from smallobstacle.config import (
    DEFAULT_CONFIG,
    PostprocessConfig,
    load_config,
    postprocess_config,
)
from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.pipeline import Pipeline
from smallobstacle.planning.backhalf import BackHalf
from smallobstacle.planning.morphology import ground_closing_sizes, odd_size, refine_road
from smallobstacle.segmenters.ground_truth import GroundTruthSegmenter

K = CameraIntrinsics.default(640, 480)
GROUND = GroundModel(K, 1.2, 20.0)
GROUND_MODE = PostprocessConfig(mode="ground")


def ray_depth(row: float) -> float:
    """The optical-axis depth Z of the ground point seen at ``row`` (centre column), from
    the ray through the pixel and the plane 1.2 m below a camera pitched down 20 deg."""
    phi = math.radians(20.0)
    ray = np.array([0.0, (row - K.cy) / K.fy, 1.0])  # camera frame: x right, y down, z ahead
    down = np.array([0.0, math.cos(phi), math.sin(phi)])  # world "down" in the camera frame
    t = 1.2 / float(ray @ down)
    return t * ray[2]


def test_ground_sizes_are_eq8_of_the_side_over_the_rows_ground_scale():
    sizes = ground_closing_sizes(480, 7, GROUND, 0.03)
    for row in (120, 250, 400, 479):
        assert sizes[row] == odd_size(0.03 * K.fx / ray_depth(row))
    assert sizes[479] == 11 and sizes[250] == 5  # 1.59 m and 3.1 m ahead
    horizon = K.cy - K.fy * math.tan(math.radians(20.0))  # row 48.4
    assert (sizes[: int(horizon) + 1] == 7).all()  # no ground: the paper's a1
    assert (np.diff(sizes[60:]) >= 0).all()  # nearer rows, larger squares


def _road_with_hole(row: int, col: int, side: int) -> np.ndarray:
    road = np.ones((480, 640), np.uint8)
    road[row:row + side, col:col + side] = 0
    return road


def test_ground_mode_keeps_a_5cm_object_far_away_the_paper_fills():
    row = 200  # 4.2 m ahead: 5 cm is 6 px, under the paper's a1 = 7
    side = int(0.05 * K.fx / ray_depth(row + 3))
    assert side == 6
    road = _road_with_hole(row, 300, side)
    assert refine_road(road).min() == 1  # filled by the paper's closing
    refined = refine_road(road, GROUND_MODE, GROUND)
    assert refined[row + 3, 300 + 3] == 0  # kept (and grown by the erosion's margin)


def test_ground_mode_fills_a_2cm_speck_near_the_robot_the_paper_keeps():
    row = 440  # 1.7 m ahead: 8 px is 2.6 cm, a square of 9 px (3 cm) fills it
    road = _road_with_hole(row, 300, 8)
    assert refine_road(road)[row + 4, 304] == 0
    assert refine_road(road, GROUND_MODE, GROUND).min() == 1


def test_keep_obstacles_mode_keeps_only_stage2_obstacle_components_large_enough():
    road = _road_with_hole(300, 100, 4)
    road[300:304, 400:404] = 0
    obstacles = np.zeros_like(road)
    obstacles[300:304, 100:104] = 1  # stage 2 said obstacle here, not at column 400
    assert refine_road(road).min() == 1
    kept = refine_road(road, PostprocessConfig(mode="keep_obstacles"), obstacles=obstacles)
    assert kept[302, 102] == 0 and kept[295:310, 390:415].min() == 1
    none = refine_road(road, PostprocessConfig(mode="keep_obstacles", keep_min_area_px=17),
                       obstacles=obstacles)
    assert none.min() == 1  # 16 px < 17


def test_a_mode_without_its_input_is_the_papers():
    rng = np.random.default_rng(3)
    road = (rng.random((120, 160)) > 0.08).astype(np.uint8)
    paper = refine_road(road)
    np.testing.assert_array_equal(refine_road(road, GROUND_MODE, None), paper)
    np.testing.assert_array_equal(
        refine_road(road, PostprocessConfig(mode="keep_obstacles"), GROUND, None), paper)
    # and with no obstacle at all, keep_obstacles is the paper's chain done in two steps
    np.testing.assert_array_equal(
        refine_road(road, PostprocessConfig(mode="keep_obstacles"),
                    obstacles=np.zeros_like(road)), paper)


@pytest.mark.parametrize("kw, message", [
    ({"mode": "rows"}, "postprocess.mode: unknown mode 'rows'"),
    ({"ground_closing_m": 0.0}, "postprocess.ground_closing_m"),
    ({"keep_min_area_px": -1}, "postprocess.keep_min_area_px"),
    ({"keep_min_area_px": 2.5}, "postprocess.keep_min_area_px"),
])
def test_bad_mode_settings_are_one_line_errors(kw, message):
    with pytest.raises(InputError, match=message.replace(".", r"\.")):
        PostprocessConfig(**kw)


def test_the_paper_config_keeps_eqs_7_8():
    assert postprocess_config(load_config("paper")).mode == "paper"


def test_pipeline_hands_stage2_obstacles_to_the_keep_mode():
    label = np.zeros((480, 640), np.uint8)
    label[300:304, 300:304] = 1  # a 4 px obstacle: the paper's closing fills it
    frame = Frame(np.zeros((480, 640, 3), np.uint8), np.ones((480, 640), np.float32), K)
    frame.extras["label"] = label
    paper = Pipeline(GroundTruthSegmenter(), BackHalf()).step(frame)
    keep = Pipeline(GroundTruthSegmenter(),
                    BackHalf(PostprocessConfig(mode="keep_obstacles"))).step(frame)
    assert paper.refined_road.min() == 1
    assert keep.refined_road[301, 301] == 0


def test_eval_set_picks_the_mode_and_refuses_network_keys(tmp_path, capsys):
    data = tiny_dataset(tmp_path / "d", frames=2)
    args = ["eval", "--segmenter", "ground-truth", "--data", str(data), "--json"]
    reports = {}
    for mode in ("ground", "paper", None):
        assert main([*args, *(["--set", f"postprocess.mode={mode}"] if mode else [])]) == 0
        reports[mode] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert reports[mode]["frames"] == 2
    # the back half the report measured: the overrides and the config they resolve to
    assert reports["ground"]["overrides"] == {"postprocess.mode": "ground"}
    assert reports[None]["overrides"] == {}
    cfg = load_config(DEFAULT_CONFIG)
    for mode, report in reports.items():
        if mode:
            cfg_mode = {**cfg, "postprocess": {**cfg["postprocess"], "mode": mode}}
        assert report["config_sha256"] == config_sha256(cfg_mode if mode else cfg), mode
    assert len({r["config_sha256"] for r in reports.values()}) == 3
    assert main([*args, "--set", "model.width=64"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("--set model.width: only postprocess.*, planning.* keys here (the "
                        "network's keys come with the model)") and "\n" not in err
    assert main([*args, "--set", "postprocess.mode=rows"]) == 2
    assert "unknown mode 'rows'" in capsys.readouterr().err


def test_kept_obstacles_counts_areas_as_opencv_s_stats_do_and_views_a_bool_mask():
    import cv2

    from smallobstacle.planning.morphology import binary, kept_obstacles

    rng = np.random.default_rng(11)
    for density in (0.002, 0.02, 0.2):
        obstacles = rng.random((120, 160)) < density
        _, ids, stats, _ = cv2.connectedComponentsWithStats(obstacles.view(np.uint8), 8)
        for min_area in (2, 3, 6):
            big = stats[:, cv2.CC_STAT_AREA] >= min_area
            big[0] = False
            np.testing.assert_array_equal(kept_obstacles(obstacles, min_area), big[ids])
            np.testing.assert_array_equal(kept_obstacles(obstacles.astype(np.uint8) * 7,
                                                         min_area), big[ids])
    assert binary(obstacles).base is obstacles  # a bool mask is read in place
    np.testing.assert_array_equal(binary(np.array([[0, 3], [255, 0]], np.uint8)),
                                  [[0, 1], [1, 0]])
