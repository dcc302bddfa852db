"""One rule for every reader: a bad frame is skipped, counted and reported; what a
reader assumes (a scenario's range, a depth scale) it says or takes as a flag."""

import json

import numpy as np
import pytest
from realframes import real_frame, tum_folder
from tinydata import tiny_dataset

from smallobstacle.cli import main
from smallobstacle.sources import open_source
from smallobstacle.sources.stream import StreamOptions

H, W = 24, 32


def _dataset(root, frames: int = 4, scenario: str | None = "indoor"):
    return tiny_dataset(root, frames, scenario)


def _truncate(root, index: int):
    png = root / "seq000" / "rgb" / f"{index:06d}.png"
    png.write_bytes(png.read_bytes()[:60])
    return png


def test_run_on_a_dataset_skips_a_truncated_png_and_goes_on(tmp_path, capsys):
    data = _dataset(tmp_path / "data")
    png = _truncate(data, 1)
    out = tmp_path / "run"
    assert main(["run", "--source", str(data), "--segmenter", "ground-truth", "--out",
                 str(out), "--no-images", "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["frames"] == 3
    assert report["skipped"] == {"count": 1, "reasons": {"unreadable frame": 1}}
    plans = [json.loads(line) for line in (out / "plans.jsonl").read_text().splitlines()]
    assert [p["frame"] for p in plans] == [0, 1, 2, 3]
    assert plans[1]["status"] == "stop" and plans[1]["reason"] == "unreadable frame"
    assert plans[1]["name"] == "seq000/000001" and str(png) in plans[1]["detail"]


def test_eval_on_a_dataset_skips_and_reports_the_bad_frame(tmp_path, capsys):
    data = _dataset(tmp_path / "data")
    _truncate(data, 2)
    assert main(["eval", "--data", str(data), "--segmenter", "ground-truth", "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["frames"] == 3 and report["skipped"]["count"] == 1
    assert report["skipped"]["frames"][0].startswith("seq000/000002: ")


def test_the_dataset_source_records_skips_per_pass_and_marks_the_gap(tmp_path):
    data = _dataset(tmp_path / "data")
    _truncate(data, 1)
    source = open_source(str(data))
    for _ in range(2):  # a second pass starts a fresh log
        frames = list(source)
        assert [f.name for f in frames] == ["seq000/000000", "seq000/000002", "seq000/000003"]
        assert [f.extras["after_skip"] for f in frames] == [False, True, False]
        assert len(source.skip_log.skips) == 1
    assert source.count == 4


def test_eval_says_when_meta_json_names_no_scenario(tmp_path, capsys):
    data = _dataset(tmp_path / "data", frames=1, scenario=None)
    assert main(["eval", "--data", str(data), "--segmenter", "ground-truth"]) == 0
    err = capsys.readouterr().err
    assert (f"eval: {data} names no scenario (meta.json 'scenario'): the headline ODR counts "
            "obstacles within 5 m, the indoor range; give --range-m to choose") in err
    assert main(["eval", "--data", str(data), "--segmenter", "ground-truth",
                 "--range-m", "5"]) == 0
    assert "names no scenario" not in capsys.readouterr().err


def test_tum_depth_scale_flag_reads_millimetre_recordings(tmp_path, capsys):
    root = tum_folder(tmp_path / "seq", frames=(0,))
    _, raw = real_frame(0)
    (frame,) = open_source(f"tum:{root}", stream=StreamOptions(tum_depth_scale=1000.0))
    np.testing.assert_allclose(frame.depth, raw / 1000.0, rtol=1e-6)
    (frame,) = open_source(f"tum:{root}")
    np.testing.assert_allclose(frame.depth, raw / 5000.0, rtol=1e-6)
    assert main(["run", "--source", f"tum:{root}", "--segmenter", "ground-truth",
                 "--tum-depth-scale", "0", "--out", str(tmp_path / "o")]) == 2
    assert "--tum-depth-scale must be a positive number, got 0.0" in capsys.readouterr().err


def test_run_help_names_the_depth_scale(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    assert "--tum-depth-scale UNITS" in capsys.readouterr().out
