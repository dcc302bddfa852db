"""The README's and the docs' Python, run as a user types it: in a fresh interpreter,
with only the inputs the text says the user brings (a frame's ``rgb`` and ``depth_m``)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"```python\n(.*?)```", re.S)
CALL = re.compile(r"`(smallobstacle\.[A-Za-z_.]+\([^`|…]*\))`")
# What the user brings, as the README describes it: uint8 H×W×3 colour, float32 metres;
# and a frame for snippets that take one.
INPUTS = """
import numpy as np
from smallobstacle.frame import CameraIntrinsics, Frame
rgb = np.full((480, 640, 3), 128, np.uint8)
depth_m = np.full((480, 640), 2.0, np.float32)
frame = Frame(rgb, depth_m, CameraIntrinsics(525, 525, 319.5, 239.5),
              camera_height_m=1.2, camera_pitch_deg=15.0)
"""


def _snippets() -> list[tuple[str, str]]:
    found = []
    for page in PAGES:
        text = page.read_text()
        for k, block in enumerate(FENCE.findall(text)):
            try:
                compile(block, str(page), "exec")
            except SyntaxError:  # a signature listing (architecture.md), not a program
                continue
            found.append((f"{page.name}:block{k}", block))
        for call in CALL.findall(text):  # imported as a user would: the function's module
            module = call.split("(")[0].rsplit(".", 1)[0]
            found.append((f"{page.name}:{call}", f"import {module}\nx = {call}\n"))
    return found


SNIPPETS = _snippets()


def test_the_readme_has_its_python_snippet_and_the_documented_calls():
    names = [name for name, _ in SNIPPETS]
    assert "README.md:block0" in names
    assert ('network.md:smallobstacle.models.efficientnet_lite("lite0", pretrained=True)'
            in names)


@pytest.mark.parametrize("name, code", SNIPPETS, ids=[n for n, _ in SNIPPETS])
def test_snippet_runs_in_a_fresh_interpreter(name, code):
    if "make_episode(scenario, seed)" in code:  # names its arguments, as a signature
        code = code.replace("(scenario, seed)", '("indoor", 0)')
    result = subprocess.run([sys.executable, "-c", INPUTS + code], capture_output=True,
                            text=True, timeout=300, cwd=ROOT)
    assert result.returncode == 0, f"{name}:\n{result.stderr[-2000:]}"


def test_the_readme_replay_recipe_runs_as_written(tmp_path):
    """The README's ``simulate --out-bag`` / ``run --source`` recipe, line by line as a user
    types it (``smallobstacle`` = this interpreter's ``-m smallobstacle``), in an empty
    folder: the recording is made and replayed, every frame driven (a command per plan)."""
    import json
    import shlex

    blocks = re.findall(r"```bash\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    recipe = [b for b in blocks if "--out-bag episode" in b and "--source episode" in b]
    assert len(recipe) == 1, "the README's replay recipe (a bash block) is missing"
    lines = [line for line in recipe[0].splitlines() if line.strip()]
    assert [line.split()[:2] for line in lines] == [["smallobstacle", "simulate"],
                                                    ["smallobstacle", "run"]]
    for line in lines:
        result = subprocess.run([sys.executable, "-m", *shlex.split(line)],
                                capture_output=True, text=True, timeout=600, cwd=tmp_path)
        assert result.returncode == 0, f"{line}:\n{result.stderr[-2000:]}"
    plans = [json.loads(r) for r in (tmp_path / "runs/replay/plans.jsonl").read_text()
             .splitlines()]
    assert len(plans) > 5 and all("command" in p for p in plans)
    assert (tmp_path / "replay" / "metadata.yaml").is_file()
