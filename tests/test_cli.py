import subprocess
import sys

from smallobstacle import __version__
from smallobstacle.cli import COMMANDS, main


def test_no_command_prints_help_and_exits_2(capsys):
    assert main([]) == 2
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert name in out


def test_console_script_reports_version():
    r = subprocess.run([sys.executable, "-m", "smallobstacle.cli", "--version"],
                       capture_output=True, text=True, check=True)
    assert r.stdout.strip() == f"smallobstacle {__version__}"


def test_backbone_weights_flag_initialises_both_stages_from_a_folder(tmp_path):
    import argparse

    import torch
    import torchvision

    from smallobstacle.commands._common import add_network_arguments, network_config
    from smallobstacle.models.config import model_config
    from smallobstacle.segmenters.network import build_two_stage

    torch.manual_seed(0)
    states = {}  # the compact config's two encoders, under torchvision's own file names
    for encoder, name in [("mobilenet_v3_small", "mobilenet_v3_small-047dcff4.pth"),
                          ("mobilenet_v3_large", "mobilenet_v3_large-8738ca79.pth")]:
        states[encoder] = getattr(torchvision.models, encoder)(weights=None).state_dict()
        torch.save(states[encoder], tmp_path / name)
    import yaml

    from smallobstacle.config import load_config

    mobilenets = load_config("compact")  # both stages MobileNetV3, no per-stage weights
    mobilenets["model"]["stage2"].update(encoder="mobilenet_v3_large", backbone_weights=None)
    config = tmp_path / "mobilenets.yaml"
    config.write_text(yaml.safe_dump(mobilenets))
    parser = argparse.ArgumentParser()
    add_network_arguments(parser)
    cfg = network_config(parser.parse_args(["--config", str(config),
                                            "--backbone-weights", str(tmp_path)]))
    assert cfg["model"]["backbone_weights"] == str(tmp_path)
    net = build_two_stage(model_config(cfg))
    assert {net.stage1.encoder_name, net.stage2.encoder_name} == set(states)
    for stage in (net.stage1, net.stage2):
        state = states[stage.encoder_name]
        for key, value in stage.encoder_rgb.state_dict().items():
            assert torch.equal(value, state[key]), key


def test_help_is_plain_text_not_restructured_text(capsys):
    import pytest

    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "``" not in out and ":func:" not in out and ":class:" not in out
    assert "Small obstacle avoidance from RGB-D semantic segmentation" in out
