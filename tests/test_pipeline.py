import json

import numpy as np
import pytest

from smallobstacle.cli import main
from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.pipeline import Pipeline
from smallobstacle.planning.backhalf import BackHalf
from smallobstacle.segmenters.ground_truth import GroundTruthSegmenter
from smallobstacle.sources import open_source


def _frame(label, **kw):
    h, w = label.shape
    f = Frame(np.zeros((h, w, 3), np.uint8), np.ones((h, w), np.float32),
              CameraIntrinsics.default(w, h), **kw)
    f.extras["label"] = label
    return f


def test_ground_truth_pipeline_plans_on_the_true_road_with_metric_path():
    label = np.zeros((120, 160), np.uint8)  # all road
    result = Pipeline(GroundTruthSegmenter(), BackHalf()).step(
        _frame(label, camera_height_m=1.2, camera_pitch_deg=15.0))
    assert result.refined_road.shape == (120, 160)
    assert result.refined_road.min() == 1
    assert result.plan.destination is not None and result.plan.destination[0] == 0
    assert result.plan.path_m is not None and result.plan.path_m.shape[1] == 2
    assert {"segmentation", "back_half", "morphology", "apf", "total"} <= set(result.timings_ms)


def test_ground_truth_pipeline_without_mounting_has_no_metric_path_and_blocks_on_a_wall():
    label = np.full((120, 160), 1, np.uint8)  # all obstacle
    plan = Pipeline(GroundTruthSegmenter(), BackHalf()).step(_frame(label)).plan
    assert plan.path_m is None
    assert plan.status == "blocked" and abs(plan.rotate_deg) == 15.0


def test_ground_truth_segmenter_needs_labels():
    f = _frame(np.zeros((8, 8), np.uint8))
    del f.extras["label"]
    with pytest.raises(InputError, match="needs labels"):
        GroundTruthSegmenter().step(f)


@pytest.mark.parametrize("spec, message", [
    ("sim:", "expected sim:SCENARIO"),
    ("sim:indoor:x", "not an integer"),
    ("sim:lunar", "expected a scenario in indoor, outdoor"),
    ("sim:indoor:0:val", "a split in train, test"),
    ("/nonexistent/folder", "no such file"),
])
def test_bad_sources_are_clear_errors(spec, message):
    with pytest.raises(InputError, match=message):
        next(iter(open_source(spec, limit=1)))


def test_run_command_on_the_simulated_world_writes_one_plan_per_frame(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["run", "--source", "sim:indoor:3", "--segmenter", "ground-truth",
                 "--max-frames", "3", "--out", str(out), "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["frames"] == 3 and sum(summary["statuses"].values()) == 3
    plans = [json.loads(line) for line in (out / "plans.jsonl").read_text().splitlines()]
    assert [p["frame"] for p in plans] == [0, 1, 2]
    # Pinned: in this world a box stands just left of the robot's line to the destination;
    # with the 0.5 m metric footprint (62 px half-width at row 404) the APF stops in front
    # of it, pushed to and fro (the paper's APF has no way round a local minimum), and
    # the planner falls back on the least-cost route round it (planning/route.py). The
    # compact config's keep_obstacles morphology keeps only components of at least 25 px,
    # so here it plans as the paper's closing does (keeping every component, the
    # destinations were [116, 281], [115, 285], [112, 292]). The 640x480 frames are
    # planned at 320x240 (planning.plan_width_px; at 640x480 the destinations were
    # [116, 277], [115, 276], [112, 284]).
    assert [(p["status"], p["rotate_deg"]) for p in plans] == [("reached", 0.0)] * 3
    assert [p["destination"] for p in plans] == [[120, 270], [118, 274], [114, 282]]
    assert all(p["path_m"] is not None for p in plans)  # the sim knows its mounting
    assert sorted(q.name for q in out.glob("overlay_*.png")) == [
        "overlay_000000.png", "overlay_000001.png", "overlay_000002.png"]
    assert (out / "run.mp4").stat().st_size > 0


def test_path_distance_compares_planned_and_true_paths_within_range_in_metres():
    from types import SimpleNamespace

    from smallobstacle.commands.run import path_distance_m
    from smallobstacle.geometry.ground import GroundModel

    f = _frame(np.zeros((480, 640), np.uint8), camera_height_m=1.2, camera_pitch_deg=15.0)
    ground = GroundModel(f.intrinsics, 1.2, 15.0)
    rows = np.linspace(479, 200, 30)
    cols = np.full_like(rows, 320.0)
    x, y = ground.pixel_to_ground(rows, cols)
    f.extras["path_mean"] = np.stack([rows, cols], axis=1)
    same = SimpleNamespace(path_m=np.stack([x, y], axis=1))
    assert path_distance_m(f, same) == pytest.approx(0.0, abs=1e-9)
    beside = SimpleNamespace(path_m=np.stack([x, y + 0.3], axis=1))   # 0.3 m to the left
    assert path_distance_m(f, beside) == pytest.approx(0.3, abs=0.011)
    # Beyond the range the paths may part: cutting at 2 m ignores a far detour.
    detour = np.stack([x, np.where(x > 2.0, y + 3.0, y)], axis=1)
    assert path_distance_m(f, SimpleNamespace(path_m=detour), range_m=2.0) < 0.02
    assert path_distance_m(f, SimpleNamespace(path_m=None)) is None
