"""The network's arguments below the CLI layer (segmenters/from_args.py): the ROS 2 node's
``--backend``, ``--precision fp16`` refused without CUDA wherever it is offered, and
``bench model --no-propagation``."""

import json
import subprocess
import sys

import pytest
import torch
from tinyconfig import tiny_config, tiny_config_file
from tinydata import tiny_dataset

from smallobstacle.cli import main
from smallobstacle.frame import InputError
from smallobstacle.segmenters.network import build_two_stage, save_weights

FP16_CPU = ("--precision fp16: torch's float16 autocast is for a CUDA GPU; on a CPU it is "
            "slower than fp32 (seconds a frame): use ")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny config's file and random weights of its network."""
    from smallobstacle.models.config import model_config

    root = tmp_path_factory.mktemp("net")
    torch.manual_seed(0)
    weights = root / "w.safetensors"
    save_weights(build_two_stage(model_config(tiny_config())), weights)
    return tiny_config_file(root), weights


def test_the_node_imports_no_command_module():
    code = ("import sys, smallobstacle.ros2.node; "
            "print(sorted(m for m in sys.modules if m.startswith('smallobstacle.commands')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"


def test_the_node_runs_the_network_on_onnxruntime_with_backend(tiny, tmp_path):
    from smallobstacle.deployment.export import OrtBackend
    from smallobstacle.ros2.node import _planner, parser
    from smallobstacle.sources import open_source

    config, weights = tiny
    net = ["--config", str(config), "--weights", str(weights)]
    assert parser().parse_args(net).backend == "torch"  # the default, as run's
    planner = _planner(parser().parse_args([*net, "--backend", "onnxruntime", "--onnx-dir",
                                            str(tmp_path / "graphs")]))
    seg = planner.pipeline.segmenter
    assert seg.backend_name == "onnxruntime" and isinstance(seg.backend, OrtBackend)
    assert (tmp_path / "graphs" / "manifest.json").is_file()  # --onnx-dir: the graphs there
    frame = next(iter(open_source(str(tiny_dataset(tmp_path / "d", frames=1)))))
    assert seg.step(frame).road.shape == frame.depth.shape


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the refusal without CUDA")
def test_fp16_without_cuda_is_refused_in_one_line_by_the_node_and_every_command(
        tiny, tmp_path, capsys):
    from smallobstacle.ros2.node import _planner, parser

    config, weights = tiny
    net = ["--config", str(config), "--weights", str(weights)]
    with pytest.raises(InputError) as err:
        _planner(parser().parse_args([*net, "--precision", "fp16"]))
    assert str(err.value) == FP16_CPU + (
        "--precision fp32 (this command runs the torch backend on the CPU)")
    data = tiny_dataset(tmp_path / "d", frames=1)
    for argv, hint in [
            (["eval", *net, "--data", str(data)], "--precision fp32"),
            (["run", *net, "--source", str(data), "--out", str(tmp_path / "r")],
             "--precision fp32"),
            (["simulate", *net, "--scenario", "indoor", "--perception", "ours",
              "--episodes", "1"], "--device cuda on a machine with a CUDA GPU"),
            (["bench", "model", *net, "--precision", "fp32", "fp16", "--runs", "1"],
             "--device cuda on a machine with a CUDA GPU")]:
        if argv[0] != "bench":
            argv = [*argv, "--precision", "fp16"]
        assert main(argv) == 2, argv
        out = capsys.readouterr()
        err_lines = out.err.strip().splitlines()
        assert len(err_lines) == 1 and FP16_CPU + hint in err_lines[0], (argv, out.err)
        assert out.out == ""  # bench: refused before fp32 was timed
    # on onnxruntime fp16 keeps its own message (no float16 autocast there)
    assert main(["eval", *net, "--data", str(data), "--backend", "onnxruntime",
                 "--precision", "fp16"]) == 2
    assert capsys.readouterr().err.strip().endswith("use --backend torch (a GPU: --device cuda)")


def test_bench_model_without_propagation_times_the_loop_without_the_flow(tiny, capsys):
    config, weights = tiny
    base = ["bench", "model", "--config", str(config), "--weights", str(weights), "--runs",
            "2", "--warmup", "0", "--frame-size", "64x48", "--json"]
    reports = {}
    for flag in ([], ["--no-propagation"]):
        assert main([*base, *flag]) == 0
        reports[bool(flag)] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert reports[False]["propagation"] is True and reports[False]["median_ms"]["flow"] > 0
    off = reports[True]
    assert off["propagation"] is False and off["median_ms"]["flow"] == 0.0
    # the loop adds the back half (at 2 decimals its fps may round to the segmenter's)
    assert off["fps"] > 0 and off["back_half_ms"] > 0 and off["loop_fps"] <= off["fps"]


def test_bench_model_with_poses_times_the_flow_from_the_motion(tiny, capsys):
    config, weights = tiny
    base = ["bench", "model", "--config", str(config), "--weights", str(weights), "--runs",
            "2", "--warmup", "0", "--frame-size", "64x48", "--json"]
    sources = {}
    for flag in ([], ["--poses"], ["--poses", "--flow-source", "network"]):
        assert main([*base, *flag]) == 0
        report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert report["propagation"] is True and report["median_ms"]["flow"] > 0
        sources[" ".join(flag)] = report["flow_source"]
    assert sources == {"": "network", "--poses": "motion",
                       "--poses --flow-source network": "network"}
