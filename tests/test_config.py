import pytest

from smallobstacle.config import load_config, planning_config, postprocess_config
from smallobstacle.frame import InputError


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
