"""INT8 graphs (smallobstacle.deployment.quantize, ``export --precision int8``) and
``--precision int8``."""

import json

import numpy as np
import pytest
import torch
from tinyconfig import SIZE, tiny_config, tiny_config_file
from tinydata import tiny_dataset

from smallobstacle.cli import main
from smallobstacle.deployment.export import net_fingerprint
from smallobstacle.deployment.quantize import (
    CALIBRATION_FRAMES,
    MAX_FLOAT_GROUPS,
    TARGET_SQNR_DB,
    calibration_pairs,
    module_group,
    node_groups,
    output_sqnr_db,
)
from smallobstacle.frame import InputError
from smallobstacle.labels import OBSTACLE
from smallobstacle.segmenters.network import NetworkSegmenter, build_two_stage, save_weights
from smallobstacle.sources import open_source

# Every graph but the flow in INT8, MinMax ranges, 8-bit weights, a 12 dB bar: the options
# that exercise each graph's quantisation on the tiny random network (the default recipe,
# which keeps stage 1's encoder in float, is tested on its own below).
EVERY_GRAPH = ["--keep-float", "none", "--calibration-method", "minmax", "--no-reduce-range",
               "--min-sqnr-db", "12", "--max-float-groups", "3"]


@pytest.fixture(scope="module")
def int8_export(tmp_path_factory):
    """A tiny trained-shape network's weights, its INT8 export and the report."""
    root = tmp_path_factory.mktemp("int8")
    config = tiny_config_file(root)
    torch.manual_seed(0)
    net = build_two_stage_from(tiny_config())
    weights = root / "w.safetensors"
    save_weights(net, weights)
    data = tiny_dataset(root / "d", frames=6)
    out = root / "int8"
    args = ["export", "--config", str(config), "--weights", str(weights), "--out", str(out),
            "--precision", "int8", "--calibration", str(data), "--calibration-frames", "4",
            "--eval-data", str(data), "--eval-frames", "3", *EVERY_GRAPH, "--json"]
    assert main(args) == 0
    return root, config, weights, data, out


def build_two_stage_from(cfg):
    from smallobstacle.models.config import model_config
    return build_two_stage(model_config(cfg))


def _report(capsys_out: str) -> dict:
    return json.loads(capsys_out.strip().splitlines()[-1])


def test_int8_manifest_keeps_the_float_fingerprint_and_names_what_stayed_float(int8_export):
    root, config, weights, data, out = int8_export
    manifest = json.loads((out / "manifest.json").read_text())
    seg = NetworkSegmenter(tiny_config(), weights=weights)
    assert manifest["precision"] == "int8"
    assert manifest["fingerprint"] == manifest["float_fingerprint"] == net_fingerprint(
        seg.net, SIZE, SIZE)
    assert manifest["float"]["graphs"] == ["flow"]
    assert manifest["calibration_frames"] == 4
    kept = manifest["float"]
    assert set(kept["groups"]) == set(kept["sqnr_db"]) == {"stage1_encoder", "stage1_decoder",
                                                            "stage2"}
    for name, sqnr in kept["sqnr_db"].items():  # good enough, or as many groups as allowed
        assert sqnr >= 12.0 or len(kept["groups"][name]) == 3, name  # EVERY_GRAPH's bar
        assert all(module_group(n) in kept["groups"][name] or module_group(n, fine=True) in
                   kept["groups"][name] or n.split("/")[-1].startswith(("Resize", "GridSample"))
                   for n in kept["nodes"][name]), name
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["stage1_encoder.onnx", "flow.onnx", "stage1_decoder.onnx", "stage2.onnx",
         "manifest.json"])


def test_the_default_recipe_is_the_one_that_held_issue_20s_bounds(int8_export, tmp_path,
                                                                 capsys):
    """Percentile ranges, stage 1's encoder float, 7-bit weights, a 32 dB bar with up to 5
    groups back (quantize.py's comment at TARGET_SQNR_DB says where it was measured)."""
    root, config, weights, data, _ = int8_export
    assert (TARGET_SQNR_DB, MAX_FLOAT_GROUPS, CALIBRATION_FRAMES) == (32.0, 5, 96)
    out = tmp_path / "default"
    assert main(["export", "--config", str(config), "--weights", str(weights), "--out",
                 str(out), "--precision", "int8", "--calibration", str(data),
                 "--calibration-frames", "4", "--json"]) == 0
    report = _report(capsys.readouterr().out)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["float"]["graphs"] == ["stage1_encoder", "flow"]
    assert manifest["reduce_range"] is True and manifest["calibration_method"] == "percentile"
    assert manifest["float"]["target_sqnr_db"] == 32.0
    assert manifest["float"]["max_float_groups"] == 5
    assert set(manifest["float"]["groups"]) == {"stage1_decoder", "stage2"}
    # the random stage 2's gates are too constant for a histogram: minmax there, recorded
    assert report["calibration_methods"] == manifest["calibration_methods"] == {
        "stage1_decoder": "percentile", "stage2": "minmax"}
    assert report["max_abs_diff"]["stage1_encoder"] == 0.0  # copied in float
    seg = NetworkSegmenter(tiny_config(), weights=weights, backend="onnxruntime",
                           onnx_dir=out, precision="int8")
    frame = next(iter(open_source(str(data))))
    assert seg.step(frame).scene.shape == frame.depth.shape


def test_int8_graphs_hold_quantised_convolutions(int8_export):
    import onnx
    out = int8_export[-1]
    for name in ("stage1_encoder", "stage1_decoder", "stage2"):
        ops = {n.op_type for n in onnx.load(str(out / f"{name}.onnx")).graph.node}
        assert {"QuantizeLinear", "DequantizeLinear", "Conv"} <= ops, name
    ops = {n.op_type for n in onnx.load(str(out / "flow.onnx")).graph.node}
    assert "QuantizeLinear" not in ops and "GridSample" in ops


def test_export_report_gives_parity_and_eval_deltas(int8_export, tmp_path, capsys):
    root, config, weights, data, _ = int8_export
    out = tmp_path / "again"
    assert main(["export", "--config", str(config), "--weights", str(weights), "--out",
                 str(out), "--precision", "int8", "--calibration", str(data),
                 "--calibration-frames", "2", "--eval-data", str(data), "--eval-frames", "2",
                 *EVERY_GRAPH, "--json"]) == 0
    report = _report(capsys.readouterr().out)
    assert report["calibration"] == {"data": [str(data)], "frames": 2}
    diffs, magnitude = report["max_abs_diff"], report["compared_magnitude"]
    assert set(diffs) == {"stage1_encoder", "flow", "stage1_decoder", "stage2"}
    assert diffs["flow"] == 0.0  # copied in float
    for name in ("stage1_encoder", "stage1_decoder", "stage2"):
        assert 0.0 < diffs[name] < magnitude[name]  # rounded, not garbage
    (row,) = report["eval"]
    assert row["frames"] == 2 and set(row["delta"]) == {"odr", "nofp", "miou2"}
    assert row["delta"]["miou2"] == pytest.approx(row["int8"]["miou2"] - row["fp32"]["miou2"],
                                                  abs=1e-4)


def test_int8_segmenter_runs_frame_by_frame_close_to_float(int8_export):
    import cv2
    root, config, weights, data, out = int8_export
    fp32 = NetworkSegmenter(tiny_config(), weights=weights, backend="onnxruntime")
    int8 = NetworkSegmenter(tiny_config(), weights=weights, backend="onnxruntime",
                            onnx_dir=out, precision="int8")
    torch.manual_seed(1)  # the control: a network of other weights, what broken graphs give
    other = NetworkSegmenter(tiny_config(), net=build_two_stage_from(tiny_config()),
                             backend="onnxruntime")

    def obstacles(r):  # stage 2's obstacle components
        return cv2.connectedComponents((r.stage2 == OBSTACLE).astype(np.uint8))[0] - 1

    rows = []
    for frame in open_source(str(data)):
        a, b, c = fp32.step(frame), int8.step(frame), other.step(frame)
        assert b.scene.shape == a.scene.shape == frame.depth.shape
        rows.append([(a.scene == b.scene).mean(), (a.road == b.road).mean(),
                     (a.road & b.road).sum() / max(1, (a.road | b.road).sum()),
                     abs(obstacles(a) - obstacles(b)), (a.scene == c.scene).mean(),
                     (a.road == c.road).mean(), a.road.mean()])
    scene, road, road_iou, count_gap, scene_other, road_other, on_road = np.array(rows).T
    assert on_road.min() > 0.02 and on_road.max() < 0.5  # float sees some road (~7 %)
    # Measured on these 6 frames: scene 0.88-0.91 of the pixels, road 0.96-0.99 (IoU
    # 0.64-0.88 of a road of 20-60 pixels); the other weights: scene 0.02-0.04, road 0.92
    # (no road at all), so each bar below fails what broken graphs give.
    assert scene.min() >= 0.85 and scene_other.max() < 0.1
    assert road.min() >= 0.95 and road_other.max() < 0.95
    assert road_iou.mean() >= 0.7
    assert count_gap.max() <= 1  # the same obstacle count within one


def test_int8_refuses_the_torch_backend_another_model_and_a_float_folder(int8_export, tmp_path,
                                                                         capsys):
    root, config, weights, data, out = int8_export
    base = ["eval", "--config", str(config), "--data", str(data), "--max-frames", "1"]
    assert main([*base, "--weights", str(weights), "--precision", "int8",
                 "--onnx-dir", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("--precision int8 runs on onnxruntime's INT8 kernels: add --backend "
                        "onnxruntime") and "\n" not in err
    torch.manual_seed(1)
    other = tmp_path / "other.safetensors"
    save_weights(build_two_stage_from(tiny_config()), other)
    assert main([*base, "--weights", str(other), "--backend", "onnxruntime", "--precision",
                 "int8", "--onnx-dir", str(out)]) == 2
    assert capsys.readouterr().err.strip().endswith(
        f"{out}: INT8 graphs of another model; export again or choose another directory")
    assert main([*base, "--weights", str(weights), "--backend", "onnxruntime",
                 "--onnx-dir", str(out)]) == 2
    assert f"{out}: holds int8 graphs, fp32 asked" in capsys.readouterr().err
    assert main([*base, "--weights", str(weights), "--backend", "onnxruntime", "--precision",
                 "int8"]) == 2
    assert "no INT8 graphs; write them with smallobstacle export --precision int8" in (
        capsys.readouterr().err)


def test_int8_export_bad_calibration_is_one_line(int8_export, tmp_path, capsys):
    root, config, weights, data, _ = int8_export
    base = ["export", "--config", str(config), "--weights", str(weights), "--out",
            str(tmp_path / "o"), "--precision", "int8"]
    for extra, message in [
            ([], "--precision int8 needs --calibration DATA (frames to calibrate on)"),
            (["--calibration", str(tmp_path / "missing")], str(tmp_path / "missing")),
            (["--calibration", str(data), "--calibration-frames", "50"],
             "--calibration: 6 frames in all, fewer than the 50 asked (--calibration-frames)")]:
        assert main([*base, *extra]) == 2
        err = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
        assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "o").exists()  # checked before anything was written


def test_int8_export_checks_every_argument_before_the_first_graph(int8_export, tmp_path,
                                                                   capsys):
    import shutil
    root, config, weights, data, done = int8_export
    unlabelled = tmp_path / "unlabelled"
    shutil.copytree(data, unlabelled)
    shutil.rmtree(unlabelled / "seq000" / "label")
    a_file = tmp_path / "a-file"
    a_file.write_text("mine")
    out = tmp_path / "o"
    base = ["export", "--config", str(config), "--weights", str(weights), "--precision",
            "int8", "--calibration", str(data), "--calibration-frames", "2"]
    for extra, message in [
            (["--out", str(out), "--eval-data", str(data), str(unlabelled)],
             f"{unlabelled / 'seq000' / 'label'}: missing"),
            (["--out", str(a_file)],
             f"{a_file}: is an existing file; the export needs a folder"),
            (["--out", str(a_file / "below")],
             f"{a_file / 'below'}: cannot write the export folder: Not a directory"),
            (["--out", str(done)],
             f"{done}: holds an export already; name a new or empty folder"),
            (["--out", str(out), "--one-stage"], "--one-stage: stage 2 would not run, so it "
             "would have no calibration inputs")]:
        assert main([*base, *extra]) == 2, extra
        err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
        assert len(err) == 1 and message in err[0], (extra, err)
        assert not out.exists() and a_file.read_text() == "mine"  # nothing was written
    # what --one-stage would have run: the INT8 graphs' stage 1 alone
    one_stage = {**tiny_config(), "model": {**tiny_config()["model"], "stages": 1}}
    seg = NetworkSegmenter(one_stage, weights=weights, backend="onnxruntime", onnx_dir=done,
                           precision="int8")
    frame = next(iter(open_source(str(data))))
    assert seg.step(frame).road.shape == frame.depth.shape


def test_a_failed_int8_export_leaves_a_marked_folder_a_rerun_completes(int8_export, tmp_path,
                                                                        monkeypatch, capsys):
    import smallobstacle.commands.eval as eval_command
    from smallobstacle.deployment.export import PARTIAL
    root, config, weights, data, _ = int8_export
    out = tmp_path / "o"
    out.mkdir()
    (out / "notes.txt").write_text("mine")  # the user's: never removed
    argv = ["export", "--config", str(config), "--weights", str(weights), "--out", str(out),
            "--precision", "int8", "--calibration", str(data), "--calibration-frames", "2",
            "--max-float-groups", "0", "--eval-data", str(data), "--eval-frames", "1", "--json"]

    def stopped(*args, **kwargs):  # a failure after the graphs were written
        raise InputError("stopped")

    monkeypatch.setattr(eval_command, "evaluate", stopped)
    assert main(argv) == 2
    assert (out / "manifest.json").is_file() and (out / PARTIAL).is_file()
    monkeypatch.undo()
    capsys.readouterr()
    assert main(argv) == 0  # the rerun takes the unfinished folder as ours
    assert _report(capsys.readouterr().out)["eval"][0]["frames"] == 1
    assert not (out / PARTIAL).exists() and (out / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["stage1_encoder.onnx", "flow.onnx", "stage1_decoder.onnx", "stage2.onnx",
         "manifest.json", "notes.txt"])
    assert main(argv) == 2  # finished now: refused, as any finished export
    assert "holds an export already" in capsys.readouterr().err


def test_calibration_frames_are_the_asked_number_from_uneven_sources(tmp_path):
    from smallobstacle.deployment.quantize import calibration_frames, calibration_shares
    assert calibration_shares([6, 100], 64) == [6, 58]  # the short one all it has
    assert calibration_shares([10, 10, 10], 7) == [2, 2, 3]
    assert calibration_shares([None, 3], 8) == [5, 3]  # a stream of unknown length
    assert calibration_shares([2, 3], 9) == [2, 3]  # they hold fewer: all of them
    short = tiny_dataset(tmp_path / "short", frames=2)
    long = tiny_dataset(tmp_path / "long", frames=8)
    frames = calibration_frames([open_source(str(short)), open_source(str(long))], 7)
    # 2 frames of the short one, 5 of the long one: pairs at 0, 3 and (alone) 6
    assert [f.name[-2:] for f in frames] == ["00", "01", "00", "01", "03", "04", "06"]
    sequences = [f.extras["sequence"] for f in frames]
    assert [sequences.index(s) for s in sequences] == [0, 0, 2, 2, 4, 4, 6]  # 4 starts


def test_calibration_pairs_are_consecutive_and_spread(tmp_path):
    data = tiny_dataset(tmp_path / "d", frames=10)
    frames = calibration_pairs(open_source(str(data)), 4, 10)
    names = [f.name for f in frames]
    seqs = [f.extras["sequence"] for f in frames]
    assert len(frames) == 4 and seqs[0] == seqs[1] != seqs[2] == seqs[3]
    assert names[0].endswith("000000") and names[-1].endswith("000009"), names
    with pytest.raises(InputError, match="fewer than the 12 asked"):
        calibration_pairs(open_source(str(data)), 12, 10)


def test_bench_model_times_float_and_int8_in_one_run(int8_export, capsys):
    root, config, weights, data, out = int8_export
    assert main(["bench", "model", "--config", str(config), "--weights", str(weights),
                 "--backend", "onnxruntime", "--precision", "fp32", "int8", "--onnx-dir",
                 str(out), "--runs", "2", "--warmup", "0", "--frame-size", "64x48",
                 "--json"]) == 0
    report = _report(capsys.readouterr().out)
    assert report["precision"] == "fp32" and set(report["by_precision"]) == {"fp32", "int8"}
    assert report["median_ms"] == report["by_precision"]["fp32"]["median_ms"]
    for run in report["by_precision"].values():
        assert run["fps"] > 0 and run["loop_fps"] < run["fps"]
    assert main(["bench", "model", "--config", str(config), "--weights", str(weights),
                 "--precision", "int8", "--onnx-dir", str(out), "--runs", "1"]) == 2
    assert "add --backend onnxruntime" in capsys.readouterr().err


def test_module_groups_and_the_output_sqnr():
    assert module_group("/agant.3/agant.3.0/Conv") == "agant"
    assert module_group("/blocks.10_1/depthwise/Conv") == "blocks"
    assert module_group("/final_up/ConvTranspose") == "final_up"
    assert module_group("Add_2") == "Add"
    assert module_group("/blocks.10_1/depthwise/Conv", fine=True) == "blocks.10"
    assert module_group("/features.3/Add", fine=True) == "features.3"
    # a group of more than a quarter of the nodes is split into its layers
    names = [f"/blocks.{i}/conv/Conv" for i in range(3)] + ["/blocks.1_1/conv/Conv",
                                                            "/stem/Conv", "/up/Conv", "Mul_7"]
    assert node_groups(names) == {
        "/blocks.0/conv/Conv": "blocks.0", "/blocks.1/conv/Conv": "blocks.1",
        "/blocks.2/conv/Conv": "blocks.2", "/blocks.1_1/conv/Conv": "blocks.1",
        "/stem/Conv": "stem", "/up/Conv": "up", "Mul_7": "Mul"}

    class Fixed:  # an onnxruntime session stand-in: the same outputs for every feed
        def __init__(self, *outputs):
            self.outputs = [np.asarray(o, np.float32) for o in outputs]

        def run(self, names, feed):
            return self.outputs

    x = np.ones(100)
    # 10 log10(100 / (100 * 0.1^2)) = 20 dB; the worse of two outputs counts
    assert output_sqnr_db(Fixed(x), Fixed(x + 0.1), [{}, {}]) == pytest.approx(20.0, abs=1e-4)
    assert output_sqnr_db(Fixed(x, x), Fixed(x + 0.1, x + 1.0), [{}]) == pytest.approx(
        0.0, abs=1e-4)
    assert output_sqnr_db(Fixed(x), Fixed(x), [{}]) == float("inf")


def test_int8_export_bar_and_float_budget_are_options(int8_export, tmp_path, capsys):
    root, config, weights, data, _ = int8_export
    base = ["export", "--config", str(config), "--weights", str(weights), "--precision",
            "int8", "--calibration", str(data), "--calibration-frames", "2", *EVERY_GRAPH]
    out = tmp_path / "none-float"
    assert main([*base, "--out", str(out), "--min-sqnr-db", "1000", "--max-float-groups",
                 "0"]) == 0
    kept = json.loads((out / "manifest.json").read_text())["float"]
    assert kept["target_sqnr_db"] == 1000.0 and kept["max_float_groups"] == 0
    assert kept["groups"] == {"stage1_encoder": [], "stage1_decoder": [], "stage2": []}
    for name, sqnr in kept["sqnr_db"].items():  # a bar no graph reaches: nothing to give
        assert sqnr < 1000.0, name
    capsys.readouterr()
    assert main([*base, "--out", str(tmp_path / "o"), "--max-float-groups", "-1"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert len(err) == 1 and "--max-float-groups must be at least 0, got -1" in err[0], err
    assert not (tmp_path / "o").exists()


def test_int8_reduce_range_writes_seven_bit_weights(int8_export, tmp_path):
    import onnx
    from onnx import numpy_helper
    root, config, weights, data, full = int8_export
    out = tmp_path / "rr"
    assert main(["export", "--config", str(config), "--weights", str(weights), "--out",
                 str(out), "--precision", "int8", "--calibration", str(data),
                 "--calibration-frames", "2", *EVERY_GRAPH, "--max-float-groups", "0",
                 "--reduce-range"]) == 0
    assert json.loads((out / "manifest.json").read_text())["reduce_range"] is True
    assert json.loads((full / "manifest.json").read_text())["reduce_range"] is False

    def widest(folder):  # the largest |INT8 weight| over the quantised stage 2
        model = onnx.load(str(folder / "stage2.onnx"))
        return max(int(np.abs(numpy_helper.to_array(t).astype(np.int32)).max())
                   for t in model.graph.initializer if t.data_type == onnx.TensorProto.INT8)

    assert widest(out) <= 64 < widest(full)


def test_int8_keep_float_copies_the_named_graph(int8_export, tmp_path, capsys):
    import onnx
    root, config, weights, data, _ = int8_export
    out = tmp_path / "kf"
    assert main(["export", "--config", str(config), "--weights", str(weights), "--out",
                 str(out), "--precision", "int8", "--calibration", str(data),
                 "--calibration-frames", "2", "--keep-float", "stage1_encoder"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["float"]["graphs"] == ["stage1_encoder", "flow"]
    assert set(manifest["float"]["sqnr_db"]) == {"stage1_decoder", "stage2"}
    ops = {n.op_type for n in onnx.load(str(out / "stage1_encoder.onnx")).graph.node}
    assert "QuantizeLinear" not in ops
    seg = NetworkSegmenter(tiny_config(), weights=weights, backend="onnxruntime",
                           onnx_dir=out, precision="int8")
    frame = next(iter(open_source(str(data))))
    assert seg.step(frame).road.shape == frame.depth.shape  # runs with a float encoder
    with pytest.raises(SystemExit) as exit_info:  # argparse's usage error
        main(["export", "--config", str(config), "--weights", str(weights), "--out",
              str(tmp_path / "bad"), "--precision", "int8", "--calibration", str(data),
              "--keep-float", "stage3"])
    assert exit_info.value.code == 2
    assert "invalid choice: 'stage3'" in capsys.readouterr().err


def test_int8_calibration_method_is_an_option_recorded_in_the_manifest(int8_export, tmp_path,
                                                                      caplog):
    import onnx
    from onnx import numpy_helper

    from smallobstacle.deployment.quantize import quantize_graph
    root, config, weights, data, full = int8_export

    def activation_scales(folder):  # each QuantizeLinear's scalar scale, by tensor
        model = onnx.load(str(folder / "stage1_decoder.onnx"))
        init = {t.name: numpy_helper.to_array(t) for t in model.graph.initializer}
        return {n.input[0]: float(init[n.input[1]]) for n in model.graph.node
                if n.op_type == "QuantizeLinear" and init[n.input[1]].size == 1}

    # The decoder alone: the random network's squeeze-excitation gates (in the encoder and
    # stage 2) are too constant for onnxruntime's histograms, said in one line below.
    outs = {}
    for method in ("minmax", "percentile"):
        outs[method] = out = tmp_path / method
        assert main(["export", "--config", str(config), "--weights", str(weights), "--out",
                     str(out), "--precision", "int8", "--calibration", str(data),
                     "--calibration-frames", "4", "--max-float-groups", "0",
                     "--no-reduce-range", "--calibration-method", method, "--keep-float",
                     "stage1_encoder", "stage2"]) == 0
        assert json.loads((out / "manifest.json").read_text())["calibration_method"] == method
    minmax, percentile = activation_scales(outs["minmax"]), activation_scales(outs["percentile"])
    assert minmax.keys() == percentile.keys() and len(minmax) > 10
    assert sum(abs(minmax[k] - percentile[k]) > 1e-3 * minmax[k] for k in minmax) > 0
    int8 = NetworkSegmenter(tiny_config(), weights=weights, backend="onnxruntime",
                            onnx_dir=outs["percentile"], precision="int8")
    frame = next(iter(open_source(str(data))))
    assert int8.step(frame).scene.shape == frame.depth.shape
    caplog.clear()
    # the gates: a histogram cannot range them, so that graph falls back to minmax, said
    assert main(["export", "--config", str(config), "--weights", str(weights), "--out",
                 str(tmp_path / "gates"), "--precision", "int8", "--calibration", str(data),
                 "--calibration-frames", "4", "--calibration-method", "percentile",
                 "--keep-float", "none", "--max-float-groups", "0"]) == 0
    err = caplog.text
    assert "stage1_encoder: percentile calibration failed on a tensor of nearly constant " \
        "value" in err and "calibrating this graph with minmax" in err, err
    used = json.loads((tmp_path / "gates" / "manifest.json").read_text())
    assert used["calibration_method"] == "percentile"
    assert used["calibration_methods"] == {"stage1_encoder": "minmax",
                                           "stage1_decoder": "percentile", "stage2": "minmax"}
    with pytest.raises(InputError, match="calibration method 'kl'"):
        quantize_graph(full / "stage2.onnx", tmp_path / "x.onnx", [{}], calibration_method="kl")


def test_the_float_groups_search_calibrates_each_graph_once(int8_export, tmp_path, monkeypatch):
    import importlib
    import inspect

    from smallobstacle.deployment.quantize import quantize_graph, record_feeds
    # the module, not onnxruntime.quantization's function of the same name
    ort_quantize = importlib.import_module("onnxruntime.quantization.quantize")
    if "calibration_cache_path" not in inspect.signature(ort_quantize.quantize_static).parameters:
        pytest.skip("this onnxruntime has no calibration cache: each trial calibrates")
    root, config, weights, data, _ = int8_export
    seg = NetworkSegmenter(tiny_config(), weights=weights, backend="onnxruntime",
                           onnx_dir=tmp_path / "fp32")
    feeds = record_feeds(seg, list(open_source(str(data)))[:2])["stage1_decoder"]
    calls = []
    real = ort_quantize.create_calibrator
    monkeypatch.setattr(ort_quantize, "create_calibrator",
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    src = seg.backend.dir / seg.backend.manifest["graphs"]["stage1_decoder"]["file"]
    kept = quantize_graph(src, tmp_path / "d.onnx", feeds, min_sqnr_db=99.0, max_float_groups=1)
    assert len(kept["tried"]) >= 2 and len(kept["groups"]) == 1  # a search of several trials
    assert len(calls) == 1  # ... on the ranges of one calibration


def test_calibration_runs_in_equal_strides_and_minmax_over_strides_is_minmax_over_all(
        int8_export, tmp_path, monkeypatch):
    import smallobstacle.deployment.quantize as quantize
    from smallobstacle.deployment.quantize import calibration_stride, quantize_graph, record_feeds
    # the fewest strides of at most 16, as equal as can be: 47 = 16 + 16 + 15, 33 = 3 x 11
    # (a prime count used to fall to strides of one feed)
    assert [calibration_stride(n, 16) for n in (96, 48, 4, 47, 18, 1, 33, 17)] == [
        16, 16, 4, 16, 9, 1, 11, 9]
    root, config, weights, data, _ = int8_export
    seg = NetworkSegmenter(tiny_config(), weights=weights, backend="onnxruntime",
                           onnx_dir=tmp_path / "fp32")
    feeds = record_feeds(seg, list(open_source(str(data))))["stage1_decoder"]
    assert len(feeds) == 6
    src = seg.backend.dir / seg.backend.manifest["graphs"]["stage1_decoder"]["file"]
    written, ranges = {}, []
    real = quantize._Reader.set_range
    monkeypatch.setattr(quantize._Reader, "set_range",
                        lambda self, start_index, end_index: ranges.append(
                            (start_index, end_index)) or real(self, start_index, end_index))
    for stride in (6, 2):  # one pass, three strides of two
        monkeypatch.setattr(quantize, "CALIBRATION_STRIDE", stride)
        quantize_graph(src, tmp_path / f"{stride}.onnx", feeds, max_float_groups=0,
                       calibration_method="minmax")
        written[stride] = (tmp_path / f"{stride}.onnx").read_bytes()
    assert ranges == [(0, 6), (0, 2), (2, 4), (4, 6)]
    assert written[6] == written[2]
    ranges.clear()  # five feeds in strides of two: a shorter last one, the same ranges
    for stride in (5, 2):
        monkeypatch.setattr(quantize, "CALIBRATION_STRIDE", stride)
        quantize_graph(src, tmp_path / f"5-{stride}.onnx", feeds[:5], max_float_groups=0,
                       calibration_method="minmax")
    assert ranges == [(0, 5), (0, 2), (2, 4), (4, 6)]
    assert (tmp_path / "5-5.onnx").read_bytes() == (tmp_path / "5-2.onnx").read_bytes()
    assert (tmp_path / "5-5.onnx").read_bytes() != written[6]  # the sixth feed counted


def test_the_ros2_node_runs_the_int8_graphs_with_backend_onnxruntime(int8_export):
    from smallobstacle.ros2.node import _planner, parser
    root, config, weights, data, out = int8_export
    net = ["--config", str(config), "--weights", str(weights), "--precision", "int8",
           "--onnx-dir", str(out)]
    seg = _planner(parser().parse_args([*net, "--backend", "onnxruntime"])).pipeline.segmenter
    assert (seg.backend_name, seg.precision) == ("onnxruntime", "int8")
    frame = next(iter(open_source(str(data))))
    assert seg.step(frame).road.shape == frame.depth.shape
    with pytest.raises(InputError, match="add --backend onnxruntime"):
        _planner(parser().parse_args(net))
