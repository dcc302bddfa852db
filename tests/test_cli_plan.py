"""``smallobstacle plan``: JSON contract, --meta, --out, and bad input -> one line, exit 2."""

import dataclasses
import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
import yaml

from smallobstacle.cli import main
from smallobstacle.config import PlanningConfig, PostprocessConfig, load_config
from smallobstacle.planning.samples import road_mask

KEYS = ["width", "height", "planned_at", "sizes", "destination", "status", "rotate_deg",
        "path_px", "path_m", "latency_ms"]
META = {"format": "smallobstacle-v1", "width": 640, "height": 480,
        "intrinsics": {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5},
        "camera_height_m": 1.2, "camera_pitch_deg": 15.0}


def write_png(path, image):
    assert cv2.imwrite(str(path), image)
    return str(path)


def plan(capsys, *argv) -> tuple[int, dict | None, str]:
    code = main(["plan", *argv, "--json"])
    out, err = capsys.readouterr()
    lines = out.strip().splitlines()
    return code, (json.loads(lines[-1]) if lines else None), err


def test_json_has_exactly_the_contract_keys(tmp_path, capsys):
    png = write_png(tmp_path / "road.png", np.ones((480, 640), np.uint8) * 255)
    code, result, _ = plan(capsys, "--road-mask", png)
    assert code == 0 and list(result) == KEYS
    # planned at 320x240 (planning.plan_width_px), with that size's elements; the path
    # in the mask's own pixels: the robot's pixel (239, 160) is (478.5, 320.5) here
    assert (result["width"], result["height"], result["planned_at"]) == (640, 480, [320, 240])
    assert result["sizes"] == [3, 5, 3]
    assert result["destination"] == [0, 318] and result["status"] == "reached"
    assert result["rotate_deg"] == 0 and result["path_m"] is None
    assert result["path_px"][0] == [478.5, 320.5] and result["path_px"][-1] == [0.5, 318.5]
    assert list(result["latency_ms"]) == ["morphology", "destination", "apf", "total"]


def test_nonzero_is_road_whatever_the_value(tmp_path, capsys):
    mask = road_mask("scattered", seed=5)
    _, ones, _ = plan(capsys, "--road-mask", write_png(tmp_path / "a.png", mask))
    _, values, _ = plan(capsys, "--road-mask", write_png(tmp_path / "b.png", mask * 77))
    assert ones["destination"] == values["destination"] is not None
    assert ones["path_px"] == values["path_px"]


def test_blocked_mask_gives_null_destination_and_rotation(tmp_path, capsys):
    png = write_png(tmp_path / "blocked.png", road_mask("blocked", seed=0))
    code, result, _ = plan(capsys, "--road-mask", png)
    assert code == 0 and result["destination"] is None and result["status"] == "blocked"
    assert abs(result["rotate_deg"]) == 15 and result["path_px"] == []


def test_meta_gives_a_metric_path_and_out_writes_the_overlay(tmp_path, capsys):
    png = write_png(tmp_path / "road.png", np.ones((480, 640), np.uint8))
    meta = tmp_path / "meta.json"
    meta.write_text(json.dumps(META))
    out = tmp_path / "sub" / "overlay.png"
    code, result, _ = plan(capsys, "--road-mask", png, "--meta", str(meta), "--out", str(out))
    assert code == 0 and len(result["path_m"]) == len(result["path_px"]) > 1
    x0, y0 = result["path_m"][0]
    assert x0 > 0 and abs(y0) < 0.01
    overlay = cv2.imread(str(out))
    assert overlay.shape == (480, 640, 3)
    written = yaml.safe_load((tmp_path / "sub" / "overlay.config.yaml").read_text())
    assert written["name"] == "compact"
    assert written["planning"] == dataclasses.asdict(PlanningConfig()) | {
        "alpha": 0.0416666667}  # the YAML's decimal 1/24
    assert written["postprocess"]["k1"] == 0.0125
    assert written["model"] == load_config("compact")["model"]  # other sections as they are
    assert load_config(tmp_path / "sub" / "overlay.config.yaml")["planning"] == written[
        "planning"]
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["overlay.config.yaml",
                                                                    "overlay.png"]


def test_out_config_fills_in_defaults_the_config_file_leaves_out(tmp_path, capsys):
    png = write_png(tmp_path / "road.png", np.ones((240, 320), np.uint8))
    cfg = tmp_path / "short.yaml"
    cfg.write_text("planning:\n  step_px: 5.0\n")
    out = tmp_path / "overlay.png"
    code, result, _ = plan(capsys, "--road-mask", png, "--config", str(cfg), "--out", str(out))
    assert code == 0 and result["status"] == "reached"
    written = yaml.safe_load((tmp_path / "overlay.config.yaml").read_text())
    assert written["planning"]["step_px"] == 5.0
    assert written["planning"]["robot_width_fraction"] == 1 / 32
    assert written["postprocess"] == dataclasses.asdict(PostprocessConfig())


def test_config_option_selects_the_paper_rule(tmp_path, capsys):
    raw = np.zeros((480, 640), np.uint8)
    raw[300:, 280:360] = 1
    raw[50:, 20:120] = 1
    png = write_png(tmp_path / "road.png", raw)
    cfg = tmp_path / "paper_rule.yaml"
    cfg.write_text("planning:\n  destination: paper\n")
    _, reachable, _ = plan(capsys, "--road-mask", png)
    _, paper, _ = plan(capsys, "--road-mask", png, "--config", str(cfg))
    assert reachable["destination"] == [302, 318] and paper["destination"][0] < 100


def bad_inputs(tmp_path):
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    text = tmp_path / "notes.png"
    text.write_text("not an image")
    rgb = write_png(tmp_path / "rgb.png", np.ones((48, 64, 3), np.uint8) * 255)
    deep = write_png(tmp_path / "depth.png", np.ones((48, 64), np.uint16) * 1000)
    return [(str(tmp_path / "missing.png"), "no such file"), (str(empty), "empty"),
            (str(text), "cannot be read"), (rgb, "2-D"), (deep, "uint16"),
            (str(tmp_path), "not a file")]


def test_bad_masks_print_one_line_naming_the_file_and_exit_2(tmp_path, capsys):
    for path, problem in bad_inputs(tmp_path):
        code, result, err = plan(capsys, "--road-mask", path)
        assert code == 2 and result is None, path
        assert err.count("\n") == 1 and path in err and problem in err, err


def test_bad_meta_is_an_input_error(tmp_path, capsys):
    png = write_png(tmp_path / "road.png", np.ones((240, 320), np.uint8))
    meta = tmp_path / "meta.json"
    meta.write_text(json.dumps(META))  # 640x480 meta for a 320x240 mask
    code, _, err = plan(capsys, "--road-mask", png, "--meta", str(meta))
    assert code == 2 and "640x480" in err and str(meta) in err
    meta.write_text("{not json")
    code, _, err = plan(capsys, "--road-mask", png, "--meta", str(meta))
    assert code == 2 and str(meta) in err
    meta.write_text(json.dumps({"width": 320, "height": 240}))
    code, _, err = plan(capsys, "--road-mask", png, "--meta", str(meta))
    assert code == 2 and "intrinsics" in err


@pytest.mark.parametrize("name", ["missing.png", "rgb.png"])
def test_console_exit_code_2_without_traceback(tmp_path, name):
    write_png(tmp_path / "rgb.png", np.ones((48, 64, 3), np.uint8))
    proc = subprocess.run([sys.executable, "-m", "smallobstacle.cli", "plan", "--road-mask",
                           str(tmp_path / name), "--json"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert proc.stderr.startswith("smallobstacle plan: error: ") and name in proc.stderr


def test_out_never_overwrites_the_users_config_yaml(tmp_path, capsys):
    png = write_png(tmp_path / "road.png", np.ones((240, 320), np.uint8))
    users = tmp_path / "config.yaml"
    text = "# my settings\nplanning:\n  step_px: 5.0\n"
    users.write_text(text)
    code, result, _ = plan(capsys, "--road-mask", png, "--config", str(users), "--out",
                           str(tmp_path / "overlay.png"))
    assert code == 0 and result["status"] == "reached"
    assert users.read_text() == text
    written = yaml.safe_load((tmp_path / "overlay.config.yaml").read_text())
    assert written["planning"]["step_px"] == 5.0 and written["name"] == "config"


def test_out_refuses_to_write_the_resolved_config_over_the_config_it_read(tmp_path, capsys):
    png = write_png(tmp_path / "road.png", np.ones((240, 320), np.uint8))
    users = tmp_path / "overlay.config.yaml"
    users.write_text("planning:\n  step_px: 5.0\n")
    code, result, err = plan(capsys, "--road-mask", png, "--config", str(users), "--out",
                             str(tmp_path / "overlay.png"))
    assert code == 2 and result is None and "is the --config file" in err
    assert users.read_text() == "planning:\n  step_px: 5.0\n"
    assert not (tmp_path / "overlay.png").exists()


def test_lossy_masks_are_refused_naming_the_format(tmp_path, capsys):
    mask = road_mask("scattered", seed=5) * 255
    jpg = tmp_path / "mask.jpg"
    assert cv2.imwrite(str(jpg), mask)
    disguised = tmp_path / "jpeg_named.png"  # the header decides, not the name
    disguised.write_bytes(jpg.read_bytes())
    lossy = tmp_path / "lossy.webp"
    assert cv2.imwrite(str(lossy), mask, [cv2.IMWRITE_WEBP_QUALITY, 90])
    for path, kind in [(jpg, "a JPEG image"), (disguised, "a JPEG image"),
                       (lossy, "a lossy WebP image")]:
        code, result, err = plan(capsys, "--road-mask", str(path))
        assert code == 2 and result is None
        assert err == (f"smallobstacle plan: error: {path}: {kind} is lossy (its compression "
                       f"artefacts change the road): save the mask as PNG\n")


def test_palette_png_is_refused_as_a_palette_image(tmp_path, capsys):
    import struct
    import zlib

    def chunk(kind, data):
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data)))

    index = road_mask("corridor", seed=1)  # palette entry 0 black, 1 white
    rows = b"".join(b"\0" + row.tobytes() for row in index)  # filter 0 per row
    path = tmp_path / "indexed.png"
    path.write_bytes(b"\x89PNG\r\n\x1a\n"
                     + chunk(b"IHDR", struct.pack(">IIBBBBB", 640, 480, 8, 3, 0, 0, 0))
                     + chunk(b"PLTE", bytes([0, 0, 0, 255, 255, 255]))
                     + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))
    assert cv2.imread(str(path), cv2.IMREAD_UNCHANGED).shape == (480, 640, 3)  # what cv2 sees
    code, result, err = plan(capsys, "--road-mask", str(path))
    assert code == 2 and result is None
    assert "a palette (indexed-colour) PNG" in err and "3-channel" not in err
    assert err.count("\n") == 1 and str(path) in err


def test_sample_plans_the_bundled_mask(tmp_path, capsys):
    code, sample, _ = plan(capsys, "--sample", "scattered", "--seed", "5")
    _, from_png, _ = plan(capsys, "--road-mask",
                          write_png(tmp_path / "m.png", road_mask("scattered", seed=5)))
    assert code == 0 and sample == from_png | {"latency_ms": sample["latency_ms"]}
    code, blocked, _ = plan(capsys, "--sample", "blocked")
    assert code == 0 and blocked["status"] == "blocked"
    code, _, err = plan(capsys, "--sample", "scattered", "--seed", "-1")
    assert code == 2 and "--seed must be >= 0" in err


def test_sample_and_road_mask_exclude_each_other_and_one_is_required(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["plan", "--json"])
    assert e.value.code == 2 and "one of the arguments --road-mask --sample" in (
        capsys.readouterr().err)
    with pytest.raises(SystemExit) as e:
        main(["plan", "--sample", "corridor", "--road-mask", "x.png"])
    assert e.value.code == 2 and "not allowed with" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["plan", "--sample", "banana"])
    assert "invalid choice: 'banana'" in capsys.readouterr().err
