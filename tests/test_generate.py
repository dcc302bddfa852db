"""``smallobstacle generate``: determinism, resuming, the reader accepts it, bad inputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from smallobstacle.cli import main
from smallobstacle.sim.generate import SPLITS, generate
from smallobstacle.sources.smallobs import SmallObsDataset

TINY = dict(scenario="indoor", sequences=2, frames=3, seed=3, width=160, height=120,
            workers=2, progress_bar=False)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("gen") / "a"
    result = generate(out, **TINY)
    assert (result.frames_written, result.frames_skipped) == (6, 0)
    return out


def test_same_seed_writes_identical_bytes(tiny, tmp_path):
    result = generate(tmp_path / "b", **{**TINY, "workers": 1})
    assert result.frames_written == 6
    a, b = _files(tiny), _files(tmp_path / "b")
    assert sorted(a) == sorted(b)
    assert [k for k in a if a[k] != b[k]] == []
    assert not any(".partial" in k for k in a)


def test_generated_dataset_reads_back_with_all_ground_truth(tiny):
    ds = SmallObsDataset(tiny)
    assert [s.name for s in ds.sequences] == ["seq000", "seq001"] and len(ds) == 6
    assert ds.unavailable_metrics() == {}
    samples = list(ds.sequences[0])
    assert samples[0].flow is None and not (tiny / "seq000" / "flow" / "000000.flo").exists()
    for s in samples[1:]:
        assert s.flow.shape == (120, 160, 2) and s.flow_valid.mean() > 0.5
    for s in samples:
        assert s.frame.rgb.shape == (120, 160, 3) and s.frame.pose.shape == (4, 4)
        assert set(np.unique(s.label).tolist()) <= {0, 1, 2, 255}
        assert s.scene is not None and s.instance is not None
    assert samples[1].frame.timestamp == pytest.approx(1 / 15)
    meta = json.loads((tiny / "meta.json").read_text())
    assert meta["format"] == "smallobstacle-v1" and meta["scenario"] == "indoor"
    assert (meta["width"], meta["height"]) == (160, 120)


def test_interrupted_run_resumes_and_rewrites_only_the_missing_frame(tiny, tmp_path):
    import shutil

    out = tmp_path / "c"
    shutil.copytree(tiny, out)
    before = _files(out)
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    lost = out / "seq001" / "label" / "000002.png"
    lost.unlink()
    (out / "seq001" / "rgb" / ".000002.png.999.partial").write_bytes(b"half")
    result = generate(out, **{**TINY, "workers": 1})
    assert (result.frames_written, result.frames_skipped) == (1, 5)
    assert _files(out) == before
    changed = sorted(str(p.relative_to(out)) for p in stamps if p.stat().st_mtime_ns != stamps[p])
    frame2 = {"rgb": "png", "depth": "png", "label": "png", "scene": "png",
              "instance": "png", "flow": "flo", "path": "json"}
    expected = {f"seq001/{d}/000002.{e}" for d, e in frame2.items()}
    assert set(changed) <= expected and "seq001/label/000002.png" in changed
    again = generate(out, **{**TINY, "workers": 1})
    assert (again.frames_written, again.frames_skipped) == (0, 6)


def test_cli_json_report(tiny, capsys):
    code = main(["generate", "--scenario", "indoor", "--sequences", "2", "--frames", "3",
                 "--seed", "3", "--width", "160", "--height", "120", "--out", str(tiny),
                 "--no-progress", "--json"])
    assert code == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(report) == {"out", "split", "frames_written", "frames_skipped", "seconds",
                           "fps"}
    assert (report["frames_written"], report["frames_skipped"], report["split"]) == (0, 6, None)


@pytest.mark.parametrize("argv, message", [
    (["--scenario", "moon"], "unknown scenario 'moon'; expected one of indoor, outdoor\n"),
    (["--split", "sim-mars-test"], "unknown split 'sim-mars-test'"),
    (["--scenario", "indoor", "--width", "16"], "width must be an integer in 32..4096"),
    (["--scenario", "indoor", "--height", "5000"], "height must be an integer in 32..4096"),
    (["--scenario", "indoor", "--frames", "0"], "frames must be an integer in 1.."),
    (["--scenario", "indoor", "--world-split", "val"],
     "unknown world split 'val'; expected one of train, test, shift\n"),
    (["--split", "sim-indoor-test", "--frames", "3"], "--split fixes its own settings"),
    ([], "give --split NAME or --scenario"),
])
def test_bad_arguments_exit_2_with_a_clear_message(tmp_path, capsys, argv, message):
    assert main(["generate", "--out", str(tmp_path / "x"), "--no-progress", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_unwritable_output_folder_exits_2(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["generate", "--scenario", "indoor", "--out", str(blocker / "sub"),
                 "--no-progress"]) == 2
    assert "cannot write the output folder" in capsys.readouterr().err


def test_other_settings_on_an_existing_dataset_are_refused(tiny, capsys):
    assert main(["generate", "--scenario", "indoor", "--sequences", "2", "--frames", "3",
                 "--seed", "8", "--width", "160", "--height", "120", "--out", str(tiny),
                 "--no-progress"]) == 2
    assert "holds a different dataset" in capsys.readouterr().err


def test_splits_are_fixed_and_test_splits_use_test_worlds():
    assert set(SPLITS) == {f"sim-{s}-{k}" for s in ("indoor", "outdoor")
                           for k in ("train", "test", "test-blur")} | {"shift-adapt",
                                                                       "shift-eval"}
    for name, sp in SPLITS.items():
        assert sp.world_split == ("shift" if name.startswith("shift") else
                                  "test" if "test" in name else "train")
        assert sp.blur == name.endswith("-blur") and (sp.width, sp.height) == (640, 480)
    assert SPLITS["sim-indoor-test-blur"].seed == SPLITS["sim-indoor-test"].seed
    assert len({sp.seed for sp in SPLITS.values()}) == 6


def test_blurred_twin_has_the_same_world_and_nearly_the_same_ground_truth(tiny, tmp_path):
    generate(tmp_path / "blur", **{**TINY, "sequences": 1, "workers": 1, "blur": True})
    sharp = SmallObsDataset(tiny).sequences[0]
    blurred = SmallObsDataset(tmp_path / "blur").sequences[0]
    assert len(blurred) == 3
    for a, b in zip(sharp, blurred, strict=True):
        assert np.abs(a.frame.pose[:3, 3] - b.frame.pose[:3, 3]).max() < 1e-3
        assert (a.label == b.label).mean() > 0.99
        assert not np.array_equal(a.frame.rgb, b.frame.rgb)


def test_run_forgets_the_previous_frame_at_each_new_sequence(tiny, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--source", str(tiny), "--out", str(out), "--no-images",
                 "--json"]) == 0
    plans = [json.loads(line) for line in (out / "plans.jsonl").read_text().splitlines()]
    assert [p["name"].split("/")[0] for p in plans] == ["seq000"] * 3 + ["seq001"] * 3
    assert [p["propagated"] for p in plans] == [False, True, True, False, True, True]
    capsys.readouterr()


def test_run_on_ground_truth_reports_the_hausdorff_distance_to_the_true_route(tiny, tmp_path,
                                                                            capsys):
    out = tmp_path / "run"
    assert main(["run", "--source", str(tiny), "--segmenter", "ground-truth", "--out",
                 str(out), "--no-images", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    plans = [json.loads(line) for line in (out / "plans.jsonl").read_text().splitlines()]
    distances = [p["hausdorff_m"] for p in plans if "hausdorff_m" in p]
    assert summary["hausdorff_m"]["frames"] == len(distances) > 0
    assert all(0.0 <= d < 5.0 for d in distances)
