"""ROS messages and bags for the tests, built with rosbags' type stores and writers
(helpers, not a test module)."""

from __future__ import annotations

import numpy as np

from smallobstacle.frame import CameraIntrinsics

IMG, CIMG, INFO = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage",
                   "sensor_msgs/msg/CameraInfo")
STAMP = 1_700_000_000_000_000_000


def typestore(ros1: bool):
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)


def _header(ts, stamp_ns: int, frame_id: str = "camera"):
    t = ts.types
    stamp = t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    fields = {"stamp": stamp, "frame_id": frame_id}
    if "seq" in t["std_msgs/msg/Header"].__dataclass_fields__:
        fields["seq"] = 0
    return t["std_msgs/msg/Header"](**fields)


def image_msg(ts, stamp_ns: int, array: np.ndarray, encoding: str, pad: int = 0,
              bigendian: bool = False):
    h, w = array.shape[:2]
    a = array.astype(array.dtype.newbyteorder(">" if bigendian else "<"))
    rows = a.reshape(h, -1).view(np.uint8)
    step = rows.shape[1] + pad
    data = np.zeros((h, step), np.uint8)
    data[:, :rows.shape[1]] = rows
    return ts.types["sensor_msgs/msg/Image"](
        header=_header(ts, stamp_ns), height=h, width=w, encoding=encoding,
        is_bigendian=int(bigendian), step=step, data=data.reshape(-1))


def compressed_msg(ts, stamp_ns: int, data: bytes, fmt: str):
    return ts.types["sensor_msgs/msg/CompressedImage"](
        header=_header(ts, stamp_ns), format=fmt, data=np.frombuffer(data, np.uint8).copy())


def info_msg(ts, stamp_ns: int, k: CameraIntrinsics, w: int, h: int, ros1: bool):
    t = ts.types
    K = np.array([k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1], np.float64)
    roi = t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                do_rectify=False)
    mats = {"D": np.zeros(5), "K": K, "R": np.eye(3).reshape(-1),
            "P": np.concatenate([K.reshape(3, 3), np.zeros((3, 1))], 1).reshape(-1)}
    if not ros1:
        mats = {key.lower(): v for key, v in mats.items()}
    return t["sensor_msgs/msg/CameraInfo"](header=_header(ts, stamp_ns), height=h, width=w,
                                           distortion_model="plumb_bob", **mats, binning_x=0,
                                           binning_y=0, roi=roi)


def write_bag(path, messages, ros1: bool = False):
    """``messages``: (topic, msgtype, bag time ns, message) in order."""
    ts = typestore(ros1)
    if ros1:
        from rosbags.rosbag1 import Writer
        writer, serialize = Writer(path), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import Writer
        writer, serialize = Writer(path, version=9), ts.serialize_cdr
    conns = {}
    with writer:
        for topic, msgtype, t, msg in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(conns[topic], t, serialize(msg, msgtype))
    return path
