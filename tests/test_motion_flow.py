"""The flow of Eq. 1 from the camera's motion (issue 35): equal to the simulator's
ground-truth flow at the feature size; the segmenter takes it where frames carry poses
and falls back to the flow network (a jump, a bad pose, other intrinsics, no poses),
saying so; torch and onnxruntime agree with it."""

import logging

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_hha import H, K, W, render_floor_and_box

from smallobstacle.frame import CameraIntrinsics, Frame
from smallobstacle.geometry.motion_flow import flow_grid, motion_flow
from smallobstacle.sim.flow import flow_from_depth

SIZE = (240, 320)          # the compact model's network input (h, w) = the frame here
LOGGER = "smallobstacle.segmenters.network"


def _poses(step_m: float = 0.15, yaw_deg: float = 3.0):
    """The current camera at the world origin (world = its optical frame), the previous
    one ``step_m`` behind it along the floor, turned ``yaw_deg`` about the floor normal."""
    _, _, plane = render_floor_and_box()
    n = plane.normal                                   # up, in the camera frame
    forward = np.array([0.0, 0.0, 1.0]) - n[2] * n
    forward /= np.linalg.norm(forward)
    prev = np.eye(4)
    prev[:3, :3] = Rotation.from_rotvec(np.deg2rad(yaw_deg) * n).as_matrix()
    prev[:3, 3] = -step_m * forward
    return np.eye(4), prev, plane


def _at_grid(flow_full: np.ndarray, valid: np.ndarray, size=SIZE):
    """The full-resolution ground truth read at the grid's pixel centres, in grid pixels."""
    rows, cols = flow_grid(size)
    sx, sy = W / size[1], H / size[0]
    gy, gx = np.mgrid[0:rows, 0:cols]
    u = np.rint((gx + 0.5) * 4 * sx - 0.5).astype(int)
    v = np.rint((gy + 0.5) * 4 * sy - 0.5).astype(int)
    inside = (u < W) & (v < H)
    u, v = np.minimum(u, W - 1), np.minimum(v, H - 1)
    truth = flow_full[v, u].transpose(2, 0, 1) / np.array([4 * sx, 4 * sy])[:, None, None]
    return truth, valid[v, u] & inside


def _smooth(depth: np.ndarray) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood has no depth edge (the grid's centres sit half a
    pixel from the pixel they read)."""
    import cv2

    d = np.where(depth > 0, depth, 100.0).astype(np.float32)
    box = np.ones((5, 5), np.uint8)
    return (cv2.dilate(d, box) - cv2.erode(d, box)) < 0.05 * d


def test_motion_flow_equals_the_ground_truth_flow_at_the_feature_size():
    depth, _, _ = render_floor_and_box()
    cur, prev, _ = _poses()
    truth_full, valid = flow_from_depth(depth, cur, prev, K)
    flow = motion_flow(depth, K, cur, prev, SIZE)
    assert flow.shape == (1, 2, 64, 80) and flow.dtype == np.float32
    truth, keep = _at_grid(truth_full, valid & _smooth(depth))
    assert keep.sum() > 2000
    err = np.abs(flow[0] - truth)[:, keep]
    assert np.abs(truth[:, keep]).max() > 3.0           # the motion moves the floor
    assert err.max() < 0.05                             # grid pixels (0.2 frame pixels)


def test_a_network_input_smaller_than_the_frame():
    depth, _, _ = render_floor_and_box()
    cur, prev, _ = _poses()
    truth_full, valid = flow_from_depth(depth, cur, prev, K)
    size = (120, 160)                                   # the frame at half size
    flow = motion_flow(depth, K, cur, prev, size)
    assert flow.shape == (1, 2, 32, 40)
    truth, keep = _at_grid(truth_full, valid & _smooth(depth), size)
    assert np.abs(flow[0] - truth)[:, keep].max() < 0.05


def test_the_far_floor_without_readings_moves_as_the_ground_plane():
    depth, surface, plane = render_floor_and_box()
    cur, prev, _ = _poses()
    truth_full, valid = flow_from_depth(depth, cur, prev, K)
    holes = depth.copy()
    holes[(depth > 3.0) & (surface == 0)] = 0.0        # stereo's bare far floor
    flow = motion_flow(holes, K, cur, prev, SIZE, plane=plane)
    truth, keep = _at_grid(truth_full, valid & _smooth(depth) & (holes == 0))
    assert keep.sum() > 100
    assert np.abs(flow[0] - truth)[:, keep].max() < 0.05
    # without the plane the same pixels are at infinity: the rotation's flow alone
    at_infinity = motion_flow(holes, K, cur, prev, SIZE)
    assert np.abs(at_infinity[0] - truth)[:, keep].max() > 0.2


def test_points_at_infinity_move_with_the_rotation_alone():
    empty = np.zeros((H, W), np.float32)
    cur = np.eye(4)
    moved = np.eye(4)
    moved[:3, 3] = (0.3, 0.0, -0.5)                     # a translation: nothing moves
    assert np.abs(motion_flow(empty, K, cur, moved, SIZE)).max() == 0.0
    turned = np.eye(4)
    turned[:3, :3] = Rotation.from_euler("y", 2.0, degrees=True).as_matrix()
    flow = motion_flow(empty, K, cur, turned, SIZE)
    # a turn about the optical y axis shifts the image centre by fx tan(2 deg) frame px
    centre = flow[0, 0, 30, 40] * 4
    assert centre == pytest.approx(-K.fx * np.tan(np.deg2rad(2.0)), rel=0.02)


# ------------------------------------------------------------------ the segmenter


def _config(source: str = "auto"):
    from test_segmenter import tiny_config

    cfg = tiny_config()
    cfg["model"]["flow"]["source"] = source
    cfg["model"]["flow"]["scene_cut"] = 1.0             # a random net: propagate anyway
    return cfg


def _frames(n: int = 3, pose=True, jump_at=None, size=(90, 120)):
    from test_segmenter import frame

    out = []
    for i in range(n):
        f = frame(0, shift=i, size=size)
        p = None
        if pose:
            p = np.eye(4)
            p[2, 3] = 0.05 * i + (5.0 if jump_at is not None and i >= jump_at else 0.0)
        out.append(Frame(f.rgb, f.depth, f.intrinsics, timestamp=i / 15.0, pose=p))
    return out


def test_the_segmenter_takes_the_motion_flow_where_frames_carry_poses():
    from smallobstacle.segmenters.network import NetworkSegmenter

    seg = NetworkSegmenter(_config("auto"))
    sources = [seg.step(f).flow_source for f in _frames(3)]
    assert sources == [None, "motion", "motion"]
    assert seg.flow_sources == {"network": 0, "motion": 2}
    seg.reset()
    assert [seg.step(f).flow_source for f in _frames(3, pose=False)] == [None, "network",
                                                                         "network"]
    assert seg.motion_fallbacks["no_pose"] == 2
    net_only = NetworkSegmenter(_config("network"), net=seg.net)
    assert [net_only.step(f).flow_source for f in _frames(2)] == [None, "network"]


def test_a_jump_bad_poses_and_other_intrinsics_fall_back_to_the_network(caplog):
    from smallobstacle.segmenters.network import NetworkSegmenter

    seg = NetworkSegmenter(_config("motion"))
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        assert [seg.step(f).flow_source for f in _frames(4, jump_at=2)] == [
            None, "motion", "network", "motion"]
    assert seg.motion_fallbacks["jump"] == 1
    assert sum("pose jumps" in r.getMessage() for r in caplog.records) == 1
    seg.reset()
    frames = _frames(3)
    sheared = frames[1].pose.copy()
    sheared[0, 1] = 0.3                                 # not a rotation
    frames[1] = Frame(frames[1].rgb, frames[1].depth, frames[1].intrinsics,
                      timestamp=frames[1].timestamp, pose=sheared)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        # frame 1: no usable pose; frame 2: its predecessor had none
        assert [seg.step(f).flow_source for f in frames] == [None, "network", "network"]
    assert seg.motion_fallbacks["bad_pose"] == 1
    assert sum("not a rigid transform" in r.getMessage() for r in caplog.records) == 1
    seg.reset()
    frames = _frames(2)
    k = frames[1].intrinsics
    frames[1] = Frame(frames[1].rgb, frames[1].depth,
                      CameraIntrinsics(k.fx * 1.1, k.fy * 1.1, k.cx, k.cy),
                      timestamp=frames[1].timestamp, pose=frames[1].pose)
    assert [seg.step(f).flow_source for f in frames] == [None, "network"]
    assert seg.motion_fallbacks["intrinsics"] == 1


def test_motion_on_a_stream_without_poses_says_so_once(caplog):
    from smallobstacle.segmenters.network import NetworkSegmenter

    seg = NetworkSegmenter(_config("motion"))
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        results = [seg.step(f) for f in _frames(4, pose=False)]
    assert [r.flow_source for r in results] == [None, "network", "network", "network"]
    assert sum("carry no camera pose" in r.getMessage() for r in caplog.records) == 1
    auto = NetworkSegmenter(_config("auto"), net=seg.net)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        for f in _frames(3, pose=False):
            auto.step(f)
    assert not any("carry no camera pose" in r.getMessage() for r in caplog.records)


def test_a_bad_flow_source_is_refused():
    from smallobstacle.frame import InputError
    from smallobstacle.segmenters.network import NetworkSegmenter

    with pytest.raises(InputError, match="model.flow.source"):
        NetworkSegmenter(_config("odometry"))


def test_torch_and_onnxruntime_agree_with_the_motion_flow(tmp_path):
    from smallobstacle.segmenters.network import NetworkSegmenter

    by_torch = NetworkSegmenter(_config("motion"))
    by_ort = NetworkSegmenter(_config("motion"), net=by_torch.net, backend="onnxruntime",
                              onnx_dir=tmp_path / "onnx")
    for f in _frames(3):
        a, b = by_torch.step(f), by_ort.step(f)
        assert a.flow_source == b.flow_source
        assert (a.scene != b.scene).mean() < 1e-3 and (a.stage2 != b.stage2).mean() < 1e-3
    assert by_ort.flow_sources == {"network": 0, "motion": 2}


# ------------------------------------------------------------ the drifting odometry


def test_odometry_drift_scales_each_step_and_turns_it_about_the_vertical():
    from smallobstacle.geometry.odometry_drift import OdometryDrift

    pitch = Rotation.from_euler("x", -105.0, degrees=True).as_matrix()  # optical z ahead
    true = []
    for k in range(11):                     # 1 m ahead in 0.1 m steps, world y forward
        p = np.eye(4)
        p[:3, :3] = pitch
        p[:3, 3] = (0.0, 0.1 * k, 0.8)
        true.append(p)
    drift = OdometryDrift(0.01, 0.5, seed=3)
    out = [drift.perturb(p) for p in true]
    assert np.array_equal(out[0], true[0])
    for k in range(1, 11):
        step = np.linalg.inv(out[k - 1]) @ out[k]
        assert np.linalg.norm(step[:3, 3]) == pytest.approx(0.1 * (1 + drift.s), rel=1e-9)
    # the heading turned by 0.5 degrees per metre about the world's z, the height kept
    yaw = Rotation.from_matrix(out[10][:3, :3] @ pitch.T).as_rotvec()
    assert np.abs(yaw[:2]).max() < 1e-9
    assert abs(np.rad2deg(yaw[2])) == pytest.approx(0.5 * 1.0 * (1 + drift.s), rel=0.02)
    assert abs(out[10][2, 3] - 0.8) < 1e-9
    assert abs(drift.s) == 0.01
    # signs drawn per sequence, the same for the same seed
    again = OdometryDrift(0.01, 0.5, seed=3)
    assert (again.s, again.rate) == (OdometryDrift(0.01, 0.5, seed=3).s, drift.rate)


def test_the_drift_is_parsed_and_checked():
    from smallobstacle.frame import InputError
    from smallobstacle.geometry.odometry_drift import parse_drift

    assert parse_drift("0.01,0.5") == (0.01, 0.5)
    for bad in ("1", "0.01,-1", "2,0.5", "a,b"):
        with pytest.raises(InputError, match="odometry drift"):
            parse_drift(bad)


def test_eval_takes_the_motion_flow_and_the_drift_and_says_so(tmp_path, capsys):
    import json

    from tinyconfig import tiny_config
    from tinydata import generated_dataset

    from smallobstacle.cli import main
    from smallobstacle.models.config import model_config
    from smallobstacle.segmenters.network import build_two_stage, save_model

    data = generated_dataset(tmp_path / "data")          # 2 sequences x 3 frames, poses
    model = tmp_path / "tiny.safetensors"
    save_model(build_two_stage(model_config(tiny_config())), tiny_config(), model)
    runs = {}
    for flags in ([], ["--odometry-drift"], ["--flow-source", "network"]):
        assert main(["eval", "--data", str(data), "--model", str(model), "--json",
                     *flags]) == 0
        runs[" ".join(flags)] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert runs[""]["network"]["flow_sources"] == {"network": 0, "motion": 4}
    assert runs[""]["odometry_drift"] is None
    assert runs["--odometry-drift"]["odometry_drift"] == {"scale": 0.01, "deg_per_m": 0.5}
    assert runs["--odometry-drift"]["network"]["flow_sources"]["motion"] == 4
    assert runs["--flow-source network"]["network"]["flow_sources"] == {"network": 4,
                                                                        "motion": 0}
    assert main(["eval", "--data", str(data), "--model", str(model),
                 "--odometry-drift", "2,0"]) == 2
    assert "odometry drift" in capsys.readouterr().err
