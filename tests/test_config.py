import pytest

from smallobstacle.config import (
    PlanningConfig,
    PostprocessConfig,
    config_section,
    load_config,
    planning_config,
    postprocess_config,
)
from smallobstacle.frame import InputError
from smallobstacle.models.config import model_config
from smallobstacle.models.flow import flow_config


@pytest.mark.parametrize("name", ["paper", "compact"])
def test_bundled_configs_carry_the_papers_back_half_numbers(name):
    cfg = load_config(name)
    post, plan = postprocess_config(cfg), planning_config(cfg)
    assert post.k1 == pytest.approx(1 / 80)
    assert post.k2 == pytest.approx(1 / 48)
    assert post.k3 == pytest.approx(1 / 64)
    assert plan.alpha == pytest.approx(1 / 24)
    assert plan.rotate_deg == 15.0


def test_unknown_config_and_unknown_key_are_clear_errors(tmp_path):
    with pytest.raises(InputError, match="no such config"):
        load_config("nonexistent")
    bad = tmp_path / "bad.yaml"
    bad.write_text("postprocess:\n  k9: 1\n")
    with pytest.raises(InputError, match="unknown keys"):
        postprocess_config(load_config(bad))
    bad.write_text("- a list\n")
    with pytest.raises(InputError, match="mapping"):
        load_config(bad)


@pytest.mark.parametrize("section, key, value", [
    ("postprocess", "k1", -0.01), ("postprocess", "k2", 0), ("postprocess", "k3", 1.0),
    ("postprocess", "k1", "abc"), ("postprocess", "k2", True),
    ("planning", "alpha", 0), ("planning", "alpha", 1.5), ("planning", "alpha", "abc"),
    ("planning", "mu_r", 0), ("planning", "mu_a", -1.0), ("planning", "mu_a", float("inf")),
    ("planning", "step_px", 0), ("planning", "step_px", float("nan")),
    ("planning", "max_iters", 0), ("planning", "max_iters", 2.5), ("planning", "max_iters", True),
    ("planning", "robot_width_m", 0), ("planning", "robot_width_fraction", 0),
    ("planning", "robot_width_fraction", 1), ("planning", "rotate_deg", 0),
    ("planning", "rotate_deg", 181), ("planning", "destination", "nearest"),
    ("planning", "destination", 3),
])
def test_bad_values_are_input_errors_naming_the_key(section, key, value):
    load = {"postprocess": postprocess_config, "planning": planning_config}[section]
    with pytest.raises(InputError, match=rf"^config {section}\.{key}: ") as e:
        load({section: {key: value}})
    assert repr(value) in str(e.value) and "\n" not in str(e.value)


def test_edges_of_the_ranges_are_accepted():
    plan = planning_config({"planning": {"alpha": 1, "rotate_deg": 180, "max_iters": 1,
                                         "mu_a": 1, "robot_width_fraction": 0.99}})
    assert (plan.alpha, plan.rotate_deg, plan.max_iters, plan.mu_a) == (1, 180, 1, 1)
    assert postprocess_config({"postprocess": {"k1": 0.999}}).k1 == 0.999
    assert planning_config({"planning": None}) == PlanningConfig()  # `planning:` left empty


@pytest.mark.parametrize("loader, where", [
    (postprocess_config, "postprocess"), (planning_config, "planning"),
    (lambda cfg: model_config({"model": cfg["model"]}), "model"),
    (lambda cfg: model_config({"model": {"stage1": cfg["model"]}}), "model.stage1"),
    (lambda cfg: flow_config(cfg["model"]), "model.flow"),
])
def test_every_section_must_be_a_mapping_of_known_keys(loader, where):
    key = where.split(".")[0]
    with pytest.raises(InputError, match=rf"^config section '{where}': expected a mapping"):
        loader({key: [1, 2]})
    with pytest.raises(InputError, match=rf"^config section '{where}': unknown keys \['k9'\]"):
        loader({key: {"k9": 1}})


def test_config_section_builds_the_dataclass():
    assert config_section(PostprocessConfig, {"k1": 0.5}, "postprocess") == PostprocessConfig(
        k1=0.5)
    assert config_section(PlanningConfig, None, "planning") == PlanningConfig()


def test_plan_with_a_bad_config_exits_2_with_one_line(tmp_path):
    import subprocess
    import sys

    import cv2
    import numpy as np

    png = tmp_path / "road.png"
    cv2.imwrite(str(png), np.ones((48, 64), np.uint8))
    for text, message in [("planning:\n  step_px: 0\n", "planning.step_px"),
                          ("postprocess:\n  k1: -0.1\n", "postprocess.k1"),
                          ("planning:\n  alpha: abc\n", "planning.alpha"),
                          ("planning: [1, 2]\n", "'planning': expected a mapping")]:
        bad = tmp_path / "bad.yaml"
        bad.write_text(text)
        proc = subprocess.run([sys.executable, "-m", "smallobstacle.cli", "plan", "--road-mask",
                               str(png), "--config", str(bad), "--json"],
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and proc.stdout == "", proc.stderr
        assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
        assert proc.stderr.startswith("smallobstacle plan: error: config ")
        assert message in proc.stderr, proc.stderr


def test_bundled_paper_config_runs_the_papers_destination_rule():
    assert planning_config(load_config("paper")).destination == "paper"
    assert planning_config(load_config("compact")).destination == "reachable"


def test_unknown_top_level_section_is_an_error_naming_it(tmp_path):
    bad = tmp_path / "typo.yaml"
    bad.write_text("planing:\n  alpha: 0.05\n")
    with pytest.raises(InputError, match=r"unknown top-level key 'planing' \(did you mean "
                                         r"'planning'\?\)") as e:
        load_config(bad)
    assert "\n" not in str(e.value)
    bad.write_text("banana: 1\n")
    with pytest.raises(InputError, match=r"unknown top-level key 'banana'; a config has "
                                         r"postprocess, planning, model, augment, train, name$"):
        load_config(bad)


def test_every_known_top_level_section_is_accepted(tmp_path):
    good = tmp_path / "all.yaml"
    good.write_text("name: mine\npostprocess: {}\nplanning: {}\nmodel: {}\naugment: {}\n"
                    "train: {}\n")
    assert sorted(load_config(good)) == ["augment", "model", "name", "planning",
                                         "postprocess", "train"]


def test_a_binary_file_as_config_is_an_input_error(tmp_path):
    bad = tmp_path / "weights.yaml"
    bad.write_bytes(b"\xff\xfe\x00\x81" * 8)
    with pytest.raises(InputError, match="cannot read config"):
        load_config(bad)
