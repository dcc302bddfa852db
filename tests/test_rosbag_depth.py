"""32FC1 ``compressedDepth`` in bags (sources/rosbag.py): messages built the way ROS's
compressed_depth_image_transport encodes float depth, decoded within the inverse-depth
quantisation's error bound, missing readings kept missing."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest
from realframes import real_frame
from rosmsgs import CIMG, IMG, STAMP, compressed_msg, image_msg, typestore, write_bag

from smallobstacle.sources import open_source
from smallobstacle.sources.stream import StreamOptions


def compressed_depth_32f(depth: np.ndarray, depth_quantization: float = 100.0,
                         depth_max: float = 10.0) -> bytes:
    """``depth`` (H, W) float32 metres, NaN = no reading, as compressed_depth_image_transport
    encodes a 32FC1 image (codec.cpp, ``encodeCompressedDepthImage``): the parameters
    ``depth_quantization`` (Z0) and ``depth_max`` give A = Z0 (Z0 + 1) and
    B = 1 - A / depth_max; a reading z < depth_max becomes the unsigned short
    ``A / z + B`` (float arithmetic, truncated), any other (NaN, z >= depth_max) 0; the
    16-bit PNG of that follows a 12-byte ConfigHeader (int32 format INV_DEPTH = 0,
    float32 depthParam[2] = A, B)."""
    a = np.float32(depth_quantization * (depth_quantization + 1.0))
    b = np.float32(1.0 - a / np.float32(depth_max))
    with np.errstate(invalid="ignore", divide="ignore"):
        coded = depth < np.float32(depth_max)  # False for NaN
        inverse = np.zeros(depth.shape, np.uint16)
        inverse[coded] = (a / depth[coded] + b).astype(np.uint16)
    ok, png = cv2.imencode(".png", inverse)
    assert ok
    return struct.pack("<iff", 0, a, b) + png.tobytes()


@pytest.mark.parametrize("ros1", [False, True], ids=["ros2", "ros1"])
@pytest.mark.parametrize("fmt, z0, z_max", [
    ("32FC1; compressedDepth", 100.0, 10.0),      # the transport's defaults (older format)
    ("32FC1; compressedDepth png", 50.0, 6.0),    # newer image_transport names the codec
])
def test_32fc1_compressed_depth_decodes_within_the_quantisation_bound(tmp_path, ros1, fmt,
                                                                      z0, z_max):
    ts = typestore(ros1)
    rgb, raw = real_frame(2)  # tum-fr2-desk: Kinect depth 0.99-10.5 m, a third holes
    depth = raw.astype(np.float32) / np.float32(5000.0)
    depth[raw == 0] = np.nan  # REP 118: a float depth image has NaN where no reading
    depth[0, 100:110] = z_max  # exactly depth_max: not coded either
    msgs = [("/camera/rgb/image_color", IMG, STAMP, image_msg(ts, STAMP, rgb, "rgb8")),
            ("/camera/depth/image/compressedDepth", CIMG, STAMP + 1000,
             compressed_msg(ts, STAMP, compressed_depth_32f(depth, z0, z_max), fmt))]
    path = write_bag(tmp_path / ("d.bag" if ros1 else "d_bag"), msgs, ros1)
    source = open_source(str(path), stream=StreamOptions(
        rgb_topic="/camera/rgb/image_color", depth_topic="/camera/depth/image/compressedDepth"))
    (frame,) = list(source)
    assert dict(source.skip_log.counts) == {}
    got = frame.depth
    assert got.shape == (480, 640) and got.dtype == np.float32

    coded = np.isfinite(depth) & (depth < z_max)
    # Missing stays missing: the holes, and the readings at or past depth_max (which the
    # transport cannot code), are 0 (no reading); every coded reading is a reading.
    assert (~np.isfinite(depth)).sum() > 50_000 and (depth >= z_max).sum() > 100
    np.testing.assert_array_equal(got[~coded], 0.0)
    assert (got[coded] > 0).all()
    # Truncation puts q - B in (A/z - 1, A/z], so the decoded A / (q - B) lies in
    # [z, z A / (A - z)): never nearer, at most z^2 / (A - z) farther (1 mm at 3.2 m,
    # 9.9 mm at 10 m with the defaults), up to float32 rounding.
    a = z0 * (z0 + 1.0)
    z = depth[coded].astype(np.float64)
    error = got[coded].astype(np.float64) - z
    bound = z * z / (a - z)
    assert (error >= -2e-6 * z).all(), error.min()
    assert (error <= bound + 2e-6 * z).all(), (error - bound).max()
    # and the bound is what the quantisation costs: the worst pixels come close to it
    assert (error / bound).max() > 0.95
    assert np.abs(error).max() < (0.01 if z_max == 10.0 else 0.015)
