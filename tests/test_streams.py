"""Stream readers on fixtures in the real layouts: TUM folders, ROS 2 and ROS 1 bags written
with rosbags, a fake pyrealsense2; timestamp matching, camera geometry, bad input."""

from __future__ import annotations

import logging
import sys
import types

import cv2
import numpy as np
import pytest
from realframes import FR2, T0, TUM_DEFAULT, real_frame, tum_folder
from rosmsgs import (
    CIMG,
    IMG,
    INFO,
    STAMP,
    compressed_msg,
    image_msg,
    info_msg,
    typestore,
    write_bag,
)

from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.geometry.camera import CameraFlags, CameraGeometry, resolve_intrinsics
from smallobstacle.sources import open_source
from smallobstacle.sources.rosbag import RosBag
from smallobstacle.sources.stream import StreamOptions, associate
from smallobstacle.sources.tum import TumFolder


# ----------------------------------------------------------------------------- matching
def test_association_is_nearest_first_one_to_one_within_the_limit():
    a = np.array([0.00, 0.033, 0.066, 0.100, 0.300])
    b = np.array([0.010, 0.040, 0.045, 0.095, 0.250])
    np.testing.assert_array_equal(associate(a, b, 0.02), [0, 1, -1, 3, -1])
    # Two colour stamps wanting one depth stamp: the closer wins, the other goes unmatched.
    np.testing.assert_array_equal(associate([0.0, 0.012], [0.010], 0.02), [-1, 0])
    np.testing.assert_array_equal(associate([0.0, 0.5], [], 0.02), [-1, -1])
    np.testing.assert_array_equal(associate([0.3, 0.1], [0.1, 0.3], 0.02), [1, 0])


# ----------------------------------------------------------------------------- TUM
def test_tum_folder_reads_the_real_frames_in_metres_with_default_intrinsics(tmp_path, caplog):
    root = tum_folder(tmp_path / "seq")
    (root / "groundtruth.txt").write_text(
        "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n"
        f"{T0 + 0.001:.4f} 1.0 2.0 3.0 0 0 0 1\n{T0 + 1 / 30 + 0.3:.4f} 0 0 0 0 0 0 1\n")
    with caplog.at_level(logging.WARNING):
        frames = list(open_source(f"tum:{root}"))
    assert "TUM defaults fx=fy=525.0 cx=319.5 cy=239.5" in caplog.text
    assert len(frames) == 3
    for k, frame in enumerate(frames):
        rgb, raw = real_frame(k)
        np.testing.assert_array_equal(frame.rgb, rgb)
        np.testing.assert_allclose(frame.depth, raw / 5000.0, rtol=1e-6)
        assert frame.depth.dtype == np.float32 and frame.intrinsics == TUM_DEFAULT
        assert frame.timestamp == pytest.approx(T0 + k / 30, abs=1e-6)
        assert frame.extras["sequence"] == "seq"
        assert frame.camera_height_m is None  # the release has no mounting
    assert frames[0].depth.max() == pytest.approx(9.331, abs=1e-3)  # the README's range
    assert frames[0].extras["depth_time_diff_s"] == pytest.approx(0.004, abs=1e-5)
    np.testing.assert_allclose(frames[0].pose[:3, 3], [1, 2, 3])
    assert frames[1].pose is None  # the nearest ground truth is 0.3 s away
    assert frames[0].name == f"seq/{T0:.6f}"
    assert frames[1].extras["stamp_ns"] == 1305031102208637000  # exact, from the text


def test_tum_intrinsics_come_from_the_flags(tmp_path):
    root = tum_folder(tmp_path / "seq", frames=(1,))
    flags = CameraFlags(fx=520.9, fy=521.0, cx=325.1, cy=249.7)
    (frame,) = open_source(f"tum:{root}", stream=StreamOptions(camera=flags))
    assert frame.intrinsics == FR2
    only_fx = CameraFlags(fx=500.0).intrinsics(640, 480)
    assert only_fx == CameraIntrinsics(500.0, 500.0, 319.5, 239.5)


def test_tum_skips_unmatched_missing_and_corrupt_frames_and_counts_them(tmp_path, caplog):
    # Frame 1's depth is 50 ms off its colour: unmatched.
    root = tum_folder(tmp_path / "seq", depth_offsets_s=(0.004, 0.05, 0.0))
    t3, t4 = T0 + 3 / 30, T0 + 4 / 30
    (root / "rgb" / f"{t3:.6f}.png").write_bytes(b"\x89PNG not really")  # corrupt colour
    with open(root / "rgb.txt", "a") as f:  # t4's colour file does not exist
        f.write(f"{t3:.6f} rgb/{t3:.6f}.png\n{t4:.6f} rgb/{t4:.6f}.png\n")
    with open(root / "depth.txt", "a") as f:
        f.write(f"{t3:.6f} depth/{T0 + 0.004:.6f}.png\n{t4:.6f} depth/{T0 + 0.004:.6f}.png\n")
    source = TumFolder(root)
    with caplog.at_level(logging.WARNING):
        frames = list(source)
    assert [f.name for f in frames] == [f"seq/{T0:.6f}", f"seq/{T0 + 2 / 30:.6f}"]
    assert [s.reason for s in source.skip_log.skips] == [
        "unmatched timestamp", "unreadable image", "missing file"]
    assert dict(source.skip_log.counts) == {"unmatched timestamp": 1, "unreadable image": 1,
                                            "missing file": 1}
    assert f"skipped seq/{T0 + 1 / 30:.6f}: unmatched timestamp" in caplog.text
    assert len(list(source)) == 2 and len(source.skip_log.skips) == 3  # a new pass, new log


def test_tum_bad_folders_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="no such folder"):
        open_source(f"tum:{tmp_path / 'nowhere'}")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="rgb.txt: missing"):
        open_source(f"tum:{tmp_path / 'empty'}")
    root = tum_folder(tmp_path / "seq", frames=(0,))
    (root / "depth.txt").write_text("# header\n1305031102.1 \n")
    with pytest.raises(InputError, match=r"depth.txt:2: expected 'timestamp filename'"):
        open_source(f"tum:{root}")
    with pytest.raises(InputError, match="expected tum:DIR"):
        open_source("tum:")


# ----------------------------------------------------------------------------- bags


def small_real(k: int, size=(80, 60)):
    """A real frame shrunk to ``size`` (w, h): rgb uint8 and depth in millimetres."""
    rgb, raw = real_frame(k)
    rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    mm = np.rint(cv2.resize(raw, size, interpolation=cv2.INTER_NEAREST) / 5.0).astype(np.uint16)
    return rgb, mm


@pytest.fixture(params=["ros2", "ros1"])
def camera_bag(request, tmp_path):
    """A bag with raw colour (rgb8, padded rows), 16UC1 depth 7 ms later, CameraInfo, and
    a stray colour frame with no depth; plus what it should give."""
    ros1 = request.param == "ros1"
    ts = typestore(ros1)
    k = CameraIntrinsics(100.0, 101.0, 39.5, 29.5)
    msgs = [("/camera/color/camera_info", INFO, STAMP, info_msg(ts, STAMP, k, 80, 60, ros1))]
    truth = []
    for n in range(3):
        rgb, mm = small_real(n)
        t = STAMP + n * 33_000_000
        msgs.append(("/camera/color/image_raw", IMG, t + 1000, image_msg(ts, t, rgb, "rgb8",
                                                                        pad=4)))
        msgs.append(("/camera/depth/image_rect_raw", IMG, t + 2000,
                     image_msg(ts, t + 7_000_000, mm, "16UC1")))
        truth.append((t, rgb, mm))
    t = STAMP + 10 * 33_000_000  # colour only
    msgs.append(("/camera/color/image_raw", IMG, t, image_msg(ts, t, truth[0][1], "rgb8")))
    path = tmp_path / ("cam.bag" if ros1 else "cam_bag")
    return write_bag(path, msgs, ros1), k, truth


def test_bag_frames_match_colour_depth_and_camera_info(camera_bag, caplog):
    path, k, truth = camera_bag
    with caplog.at_level(logging.WARNING):
        source = open_source(str(path))
        frames = list(source)
    assert "chose topics: depth /camera/depth/image_rect_raw, colour /camera/color/image_raw" \
        ", camera info /camera/color/camera_info" in caplog.text
    assert len(frames) == 3
    for frame, (t, rgb, mm) in zip(frames, truth, strict=True):
        np.testing.assert_array_equal(frame.rgb, rgb)
        np.testing.assert_allclose(frame.depth, mm * 1e-3, rtol=1e-6)
        assert frame.intrinsics == k
        assert frame.extras["stamp_ns"] == t and frame.timestamp == pytest.approx(t * 1e-9)
        assert frame.extras["depth_time_diff_s"] == pytest.approx(0.007)
    assert dict(source.skip_log.counts) == {"unmatched timestamp": 1}
    # A tighter limit than the 7 ms offset leaves nothing matched.
    tight = open_source(str(path), stream=StreamOptions(max_time_diff_s=0.005))
    assert list(tight) == [] and tight.skip_log.counts["unmatched timestamp"] == 4


def test_bag_encodings_compressed_and_float_depth(tmp_path):
    ts = typestore(False)
    rgb, mm = small_real(0)
    metres = (mm * 1e-3).astype(np.float32)
    metres[0, :5] = np.nan
    metres[1, :5] = np.inf
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, 98])
    ok, png16 = cv2.imencode(".png", mm)
    header = np.array([0], "<i4").tobytes() + np.array([0.0, 0.0], "<f4").tobytes()
    t1, t2, t3, t4 = (STAMP + i * 50_000_000 for i in range(4))
    msgs = [
        ("/cam/rgb/image_color", IMG, t1, image_msg(ts, t1, rgb[..., ::-1].copy(), "bgr8")),
        ("/cam/depth/image", IMG, t1, image_msg(ts, t1, metres, "32FC1", bigendian=True)),
        ("/cam/rgb/image_color/compressed", CIMG, t2, compressed_msg(ts, t2, jpeg.tobytes(),
                                                                     "rgb8; jpeg compressed bgr8")),
        ("/cam/depth/image/compressedDepth", CIMG, t2,
         compressed_msg(ts, t2, header + png16.tobytes(), "16UC1; compressedDepth")),
        ("/cam/rgb/image_mono", IMG, t3, image_msg(ts, t3, rgb[..., 0].copy(), "mono8")),
        ("/cam/depth/image_mm", IMG, t3, image_msg(ts, t3, mm, "mono16")),
        ("/cam/rgb/image_color/compressed", CIMG, t4, compressed_msg(ts, t4, b"junk", "jpeg")),
        ("/cam/depth/image/compressedDepth", CIMG, t4,
         compressed_msg(ts, t4, header + png16.tobytes(), "16UC1; compressedDepth")),
    ]
    path = write_bag(tmp_path / "enc", msgs)
    (a,) = open_source(str(path), stream=StreamOptions(rgb_topic="/cam/rgb/image_color",
                                                         depth_topic="/cam/depth/image"))
    np.testing.assert_array_equal(a.rgb, rgb)
    assert a.depth[0, :5].tolist() == [0.0] * 5 and a.depth[1, :5].tolist() == [0.0] * 5
    np.testing.assert_allclose(a.depth[2:], metres[2:], rtol=1e-6)
    assert a.intrinsics == CameraIntrinsics.default(80, 60)  # no CameraInfo: the defaults
    source = open_source(str(path), stream=StreamOptions(
        rgb_topic="/cam/rgb/image_color/compressed",
        depth_topic="/cam/depth/image/compressedDepth"))
    (b,) = list(source)
    decoded = cv2.cvtColor(cv2.imdecode(jpeg, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(b.rgb, decoded)  # the JPEG, BGR on the wire
    assert np.abs(b.rgb.astype(int) - rgb).mean() < 5
    np.testing.assert_allclose(b.depth, mm * 1e-3, rtol=1e-6)
    assert dict(source.skip_log.counts) == {"corrupt image": 1}
    (c,) = open_source(str(path), stream=StreamOptions(rgb_topic="/cam/rgb/image_mono",
                                                         depth_topic="/cam/depth/image_mm"))
    np.testing.assert_array_equal(c.rgb, np.repeat(rgb[..., :1], 3, axis=2))
    np.testing.assert_allclose(c.depth, mm * 1e-3, rtol=1e-6)
    # A colour topic given as depth: an unsupported depth encoding, skipped and counted.
    bad = open_source(str(path), stream=StreamOptions(rgb_topic="/cam/rgb/image_color",
                                                        depth_topic="/cam/rgb/image_mono",
                                                        max_time_diff_s=0.2))
    assert list(bad) == [] and bad.skip_log.counts["unsupported encoding"] == 1


def test_bag_without_the_asked_topics_is_an_input_error(camera_bag, tmp_path):
    path = camera_bag[0]
    with pytest.raises(InputError, match=r"no depth topic '/nope'.*image topics: "
                                         r"/camera/color/image_raw, /camera/depth/image_rect_raw"):
        RosBag(path, depth_topic="/nope")
    with pytest.raises(InputError, match="is a sensor_msgs/msg/CameraInfo, not a"):
        RosBag(path, rgb_topic="/camera/color/camera_info")
    ts = typestore(False)
    rgb, _ = small_real(0)
    colour_only = write_bag(tmp_path / "colour_only",
                            [("/cam/image", IMG, STAMP, image_msg(ts, STAMP, rgb, "rgb8"))])
    with pytest.raises(InputError, match="no depth image topic found.*--depth-topic"):
        open_source(str(colour_only))
    broken = tmp_path / "broken.bag"
    broken.write_bytes(b"#ROSBAG V2.0\n garbage")
    with pytest.raises(InputError, match="broken.bag: cannot read"):
        open_source(str(broken))


# ----------------------------------------------------------------------------- RealSense
def fake_pyrealsense2(n_frames: int = 2, timeouts: int = 1):
    """A stand-in for pyrealsense2: a device whose colour and depth come already aligned."""
    rs = types.ModuleType("pyrealsense2")
    rs.stream = types.SimpleNamespace(depth="depth", color="color")
    rs.format = types.SimpleNamespace(z16="z16", rgb8="rgb8")
    calls = {"enabled": [], "aligned_to": None, "stopped": False}

    class Data:
        def __init__(self, array):
            self.array = array

        def get_data(self):
            return self.array

        def __bool__(self):
            return True

    class FrameSet:
        def __init__(self, n):
            self.n = n
            rgb = np.full((4, 6, 3), 10 * n, np.uint8)
            depth = np.full((4, 6), 1000 + n, np.uint16)
            depth[0, 0] = 0
            self.colour, self.depth = Data(rgb), Data(depth)

        def get_depth_frame(self):
            return self.depth

        def get_color_frame(self):
            return self.colour

        def get_timestamp(self):
            return 1000.0 + 33.3 * self.n

        def get_frame_number(self):
            return 7 + self.n

    class Pipeline:
        def __init__(self):
            self.n, self.timeouts = 0, timeouts

        def start(self, config):
            intr = types.SimpleNamespace(fx=615.0, fy=616.0, ppx=3.0, ppy=2.0, width=6, height=4)
            stream = types.SimpleNamespace(as_video_stream_profile=lambda: types.SimpleNamespace(
                get_intrinsics=lambda: intr))
            sensor = types.SimpleNamespace(get_depth_scale=lambda: 0.001)
            return types.SimpleNamespace(
                get_device=lambda: types.SimpleNamespace(first_depth_sensor=lambda: sensor),
                get_stream=lambda s: stream)

        def wait_for_frames(self, timeout_ms):
            if self.timeouts:
                self.timeouts -= 1
                raise RuntimeError("Frame didn't arrive within 5000")
            if self.n >= n_frames:
                raise RuntimeError("no more frames")
            self.n += 1
            return FrameSet(self.n - 1)

        def stop(self):
            calls["stopped"] = True

    class Config:
        def enable_stream(self, *args):
            calls["enabled"].append(args)

    class Align:
        def __init__(self, to):
            calls["aligned_to"] = to

        def process(self, frames):
            return frames

    rs.pipeline, rs.config, rs.align = Pipeline, Config, Align
    return rs, calls


def test_realsense_frames_from_a_fake_device(monkeypatch):
    rs, calls = fake_pyrealsense2(n_frames=2, timeouts=1)
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    source = open_source("realsense:6x4@15", limit=None)
    frames = list(source)  # two frames, then max_failures timeouts end the stream
    assert len(frames) == 2
    assert calls["enabled"] == [("depth", 6, 4, "z16", 15), ("color", 6, 4, "rgb8", 15)]
    assert calls["aligned_to"] == "color" and calls["stopped"]
    f = frames[1]
    assert f.intrinsics == CameraIntrinsics(615.0, 616.0, 3.0, 2.0)
    assert f.rgb.shape == (4, 6, 3) and (f.rgb == 10).all()
    assert f.depth[0, 0] == 0 and f.depth[1, 1] == pytest.approx(1.001)
    assert f.timestamp == pytest.approx(1.0333) and f.extras["frame_number"] == 8
    assert f.extras["stamp_ns"] == 1_033_300_000
    assert source.skip_log.counts["no frame"] == 1 + 5
    rs, _ = fake_pyrealsense2(n_frames=5, timeouts=0)
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    assert len(list(open_source("realsense", limit=3))) == 3


def test_realsense_without_pyrealsense2_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import fails
    with pytest.raises(InputError, match=r"pip install smallobstacle\[realsense\]"):
        open_source("realsense")
    with pytest.raises(InputError, match="expected realsense"):
        open_source("realsense:big")


# ----------------------------------------------------------------------------- geometry
def test_intrinsics_precedence_source_then_flags_then_defaults():
    own = CameraIntrinsics(600.0, 600.0, 320.0, 240.0)
    flags = CameraFlags(fx=500.0)
    assert resolve_intrinsics(own, flags, 640, 480) == (own, "source")
    assert resolve_intrinsics(None, flags, 640, 480) == (
        CameraIntrinsics(500.0, 500.0, 319.5, 239.5), "flags")
    assert resolve_intrinsics(None, None, 320, 240) == (CameraIntrinsics.default(320, 240),
                                                        "default")
    with pytest.raises(InputError, match="need --fx"):
        CameraFlags(cx=3.0)
    with pytest.raises(InputError, match="--camera-pitch-deg must lie"):
        CameraFlags(camera_pitch_deg=95.0)


def test_mounting_from_flags_source_or_the_ground_plane_estimate():
    rgb, raw = real_frame(0)
    depth = raw.astype(np.float32) / 5000.0

    def frame(**kw):
        return Frame(rgb, depth, TUM_DEFAULT, **kw)

    f = CameraGeometry().mount(frame())
    assert f.extras["mounting"] == "estimated"
    assert f.camera_height_m == pytest.approx(1.777, abs=0.02)
    assert f.camera_pitch_deg == pytest.approx(29.0, abs=0.5)
    assert f.extras["ground_plane"]["confidence"] == pytest.approx(1.0)
    f = CameraGeometry(CameraFlags(camera_height_m=1.5, camera_pitch_deg=20.0)).mount(frame())
    assert (f.camera_height_m, f.camera_pitch_deg, f.extras["mounting"]) == (1.5, 20.0, "flags")
    assert "ground_plane" not in f.extras
    f = CameraGeometry(CameraFlags(camera_height_m=1.5)).mount(frame())
    assert f.camera_height_m == 1.5 and f.camera_pitch_deg == pytest.approx(29.0, abs=0.5)
    assert f.extras["mounting"] == "flags+estimated"
    f = CameraGeometry().mount(frame(camera_height_m=1.2, camera_pitch_deg=15.0))
    assert (f.camera_height_m, f.camera_pitch_deg, f.extras["mounting"]) == (1.2, 15.0, "source")
    # No floor in view and nothing else known: no mounting (no metric path).
    f = CameraGeometry().mount(Frame(rgb, np.zeros_like(depth), TUM_DEFAULT))
    assert f.camera_height_m is None and f.extras["mounting"] == "unknown"
    assert f.extras["ground_plane"] is None
    strict = CameraGeometry(min_confidence=1.01).mount(frame())
    assert strict.camera_height_m is None and strict.extras["ground_plane"] is not None
