"""ROS 1 ``.bag`` files and ROS 2 bag folders as a :class:`FrameSource`, through ``rosbags``.

Read with ``rosbags.highlevel.AnyReader`` (ROS 1 bags carry their message definitions;
ROS 2 bags without them are read with the Humble type store):

* colour: ``sensor_msgs/Image`` (``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``, ``mono8``) or
  ``sensor_msgs/CompressedImage`` (JPEG / PNG);
* depth: ``sensor_msgs/Image`` (``16UC1`` / ``mono16`` millimetres, ``32FC1`` metres, as
  REP 118) or ``CompressedImage`` (``compressedDepth`` of image_transport, or a 16-bit
  PNG in millimetres); NaN, infinite and non-positive readings become 0 (no reading);
* intrinsics: the first ``sensor_msgs/CameraInfo`` of the chosen info topic (its ``K``),
  scaled when its size differs from the images'; else the flags, else the TUM defaults.

Topics come from ``rgb_topic`` / ``depth_topic`` / ``info_topic`` (``run --rgb-topic
--depth-topic --info-topic``) or are chosen automatically, and the choice is logged: the
depth topic is an image topic with "depth" in its name (registered or aligned to colour
preferred), the colour topic an image topic without (names with "color" / "rgb"
preferred, infrared last), the info topic the ``CameraInfo`` beside the depth topic,
else beside the colour topic, else the only one.

Colour and depth are matched by their header stamps (the bag's receive time where a
stamp is zero), nearest first and one to one, at most ``max_time_diff_s`` apart, while
the bag streams past (no image is kept longer than the match needs). A colour image
without a depth image close enough, an undecodable image or an unsupported encoding is
skipped with a warning and counted (:attr:`RosBag.skip_log`). When colour and depth
differ in size the colour image is resized to the depth image's (notice once).

Odometry and mounting (a robot's recording): the poses of a ``nav_msgs/Odometry`` topic
(``odom_topic``; by default the bag's only one, or of several ``/odom`` else the first by
name, with a warning naming them), else of the ``odom_frame`` → ``robot_frame``
transforms on ``/tf``, are read in a first pass over those topics
(:class:`~smallobstacle.geometry.poses.PoseHistory`); each frame carries the pose nearest
its stamp within :data:`POSE_MAX_AGE_S` as ``extras["odometry"]`` ``[x, y, yaw]`` (absent
without one). The same pass fills the TF tree (``/tf_static`` fixed, ``/tf`` by stamp;
:class:`~smallobstacle.geometry.transforms.TransformTree`), from which
:class:`~smallobstacle.sources.ros_frames.CameraFrames` takes each frame's mounting at
its stamp: ``robot_frame`` → the colour image's optical frame (found from its
``frame_id`` by REP 103's names), the frame's ``camera_height_m`` / ``camera_pitch_deg``
(``mounting`` ``source``) and ``extras["camera_offset"]``, else unknown (flags or the
ground-plane estimate, :mod:`smallobstacle.geometry.camera`, whose flags also win over
the tree's values). Which topics gave them is logged once.

Each frame: ``timestamp`` (seconds), ``extras``: ``stamp_ns`` (the colour stamp,
nanoseconds, to stamp outputs exactly), ``sequence`` (the bag's name), ``rgb_topic``,
``depth_topic``, ``depth_time_diff_s`` and ``odometry`` where known. Spec: a ``.bag``
file or a ROS 2 bag folder (holding ``metadata.yaml``).
"""

from __future__ import annotations

import bisect
import logging
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from itertools import islice
from pathlib import Path

import cv2
import numpy as np

from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.geometry.camera import CameraFlags
from smallobstacle.geometry.poses import PoseHistory
from smallobstacle.geometry.transforms import TransformTree
from smallobstacle.sources.ros_frames import CameraFrames, odometry_pose, tf_poses
from smallobstacle.sources.stream import MAX_TIME_DIFF_S, SkipLog

log = logging.getLogger(__name__)

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"
IMAGE_TYPES = (IMAGE, COMPRESSED)
TRANSPORTS = ("compressed", "compressedDepth")
DEPTH_LAG_S = 1.0  # a colour image waits at most this long for its depth image
POSE_MAX_AGE_S = 0.2  # a frame's odometry pose lies at most this far from its stamp


class _Skip(Exception):
    """A message pair that cannot become a frame: skipped and counted under ``reason``."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(reason)
        self.reason, self.detail = reason, detail


def is_bag(path: str | Path) -> bool:
    """Whether ``path`` names a ROS 1 bag file or a ROS 2 bag folder."""
    path = Path(path)
    return (path.is_file() and path.suffix == ".bag") or (path / "metadata.yaml").is_file()


# --------------------------------------------------------------------------- decoding
def _raw_image(msg) -> np.ndarray:
    """A ``sensor_msgs/Image`` as an ``(H, W)`` or ``(H, W, C)`` array of its encoding."""
    layouts = {"rgb8": ("u1", 3), "bgr8": ("u1", 3), "rgba8": ("u1", 4), "bgra8": ("u1", 4),
               "mono8": ("u1", 1), "8uc1": ("u1", 1), "mono16": ("u2", 1), "16uc1": ("u2", 1),
               "32fc1": ("f4", 1)}
    encoding = msg.encoding.lower()
    if encoding not in layouts:
        raise _Skip("unsupported encoding", msg.encoding)
    kind, channels = layouts[encoding]
    dtype = np.dtype(kind).newbyteorder(">" if msg.is_bigendian else "<")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * channels * dtype.itemsize
    data = np.asarray(msg.data, np.uint8)
    if h == 0 or w == 0 or step < row or data.size < h * step:
        raise _Skip("corrupt image", f"{w}x{h} {msg.encoding}, step {step}, "
                    f"{data.size} bytes")
    rows = data[:h * step].reshape(h, step)[:, :row]
    image = np.ascontiguousarray(rows).view(dtype).reshape(h, w, channels)
    return image[..., 0].astype(dtype.newbyteorder("=")) if channels == 1 else image


def decode_colour(msg, msgtype: str) -> np.ndarray:
    """A colour ``Image`` / ``CompressedImage`` → ``(H, W, 3)`` uint8 RGB."""
    if msgtype == COMPRESSED:
        bgr = cv2.imdecode(np.asarray(msg.data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise _Skip("corrupt image", f"undecodable {msg.format!r}")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    image = _raw_image(msg)
    encoding = msg.encoding.lower()
    if image.dtype != np.uint8:
        raise _Skip("unsupported encoding", f"{msg.encoding} is not a colour encoding")
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    code = {"rgb8": None, "bgr8": cv2.COLOR_BGR2RGB, "rgba8": cv2.COLOR_RGBA2RGB,
            "bgra8": cv2.COLOR_BGRA2RGB}[encoding]
    return np.ascontiguousarray(image) if code is None else cv2.cvtColor(image, code)


def _metres(depth: np.ndarray, scale: float) -> np.ndarray:
    d = depth.astype(np.float32) * np.float32(scale)
    d[~np.isfinite(d) | (d < 0)] = 0.0
    return d


def decode_depth(msg, msgtype: str) -> np.ndarray:
    """A depth ``Image`` / ``CompressedImage`` → ``(H, W)`` float32 metres, 0 = no reading."""
    if msgtype == COMPRESSED:
        data = np.asarray(msg.data, np.uint8)
        fmt = msg.format.lower()
        if "compresseddepth" in fmt:  # image_transport: a 12-byte header, then a PNG
            if data.size <= 12:
                raise _Skip("corrupt image", "compressedDepth shorter than its header")
            quant_a, quant_b = np.frombuffer(data[4:12].tobytes(), "<f4")
            raw = cv2.imdecode(data[12:], cv2.IMREAD_UNCHANGED)
            if raw is None or raw.ndim != 2:
                raise _Skip("corrupt image", f"undecodable {msg.format!r}")
            if "32fc1" in fmt:  # inverse depth, quantised: z = A / (q - B)
                q = raw.astype(np.float32)
                with np.errstate(divide="ignore", invalid="ignore"):
                    z = np.where(q > 0, quant_a / (q - quant_b), 0.0)
                return _metres(z, 1.0)
            return _metres(raw, 1e-3)
        raw = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        if raw is None or raw.ndim != 2 or raw.dtype != np.uint16:
            raise _Skip("corrupt image", f"{msg.format!r}: expected a 16-bit PNG")
        return _metres(raw, 1e-3)
    image = _raw_image(msg)
    if image.ndim != 2 or image.dtype.kind not in "uf" or image.dtype == np.uint8:
        raise _Skip("unsupported encoding", f"{msg.encoding} is not a depth encoding")
    return _metres(image, 1.0 if image.dtype.kind == "f" else 1e-3)


def camera_info_intrinsics(msg) -> tuple[CameraIntrinsics, int, int] | None:
    """``(intrinsics, width, height)`` of a ``CameraInfo`` (ROS 1 ``K`` or ROS 2 ``k``),
    None when it is uncalibrated (zero focal lengths)."""
    k = np.asarray(msg.k if hasattr(msg, "k") else msg.K, np.float64)
    if k.size != 9 or not np.isfinite(k).all() or k[0] <= 0 or k[4] <= 0:
        return None
    return CameraIntrinsics(k[0], k[4], k[2], k[5]), int(msg.width), int(msg.height)


def _stamp_ns(msg, bag_time_ns: int) -> int:
    stamp = msg.header.stamp
    ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return ns if ns > 0 else int(bag_time_ns)


# --------------------------------------------------------------------------- topics
def _base(topic: str) -> str:
    """The image topic without an image_transport suffix."""
    head, _, last = topic.rpartition("/")
    return head if last in TRANSPORTS else topic


def _namespace(topic: str) -> str:
    return _base(topic).rpartition("/")[0]


def _depth_rank(topic: str) -> tuple:
    t = topic.lower()
    return ("aligned" not in t and "registered" not in t, "compressed" in t, t)


def _colour_rank(topic: str) -> tuple:
    t = topic.lower()
    return ("infra" in t or "/ir" in t, "color" not in t and "rgb" not in t,
            "compressed" in t, t)


class RosBag:
    """A ROS 1 or ROS 2 bag as a :class:`~smallobstacle.sources.base.FrameSource` (module
    docstring). ``camera``: the user's intrinsics flags, used when the bag has no
    calibrated ``CameraInfo``; ``limit``: at most this many colour images per pass
    (skipped ones included)."""

    ground_truth: frozenset[str] = frozenset()

    def __init__(self, path: str | Path, *, rgb_topic: str | None = None,
                 depth_topic: str | None = None, info_topic: str | None = None,
                 camera: CameraFlags | None = None, max_time_diff_s: float = MAX_TIME_DIFF_S,
                 limit: int | None = None, name: str | None = None,
                 odom_topic: str | None = None, odom_frame: str = "odom",
                 robot_frame: str = "base_link") -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise InputError(f"bag {self.path}: no such file or folder")
        if not is_bag(self.path):
            raise InputError(f"bag {self.path}: not a ROS 1 .bag file or a ROS 2 bag folder "
                             "(with metadata.yaml)")
        if not max_time_diff_s > 0:
            raise InputError(f"max_time_diff_s must be positive, got {max_time_diff_s}")
        self.name = name or str(self.path)
        self.camera, self.limit = camera, limit
        self.max_time_diff_ns = int(round(max_time_diff_s * 1e9))
        self.skip_log = SkipLog(self.name)
        self.odom_frame, self.robot_frame = odom_frame, robot_frame
        with self._reader() as reader:
            self._choose_topics(reader, rgb_topic, depth_topic, info_topic)
            self.info = self._read_info(reader)
            self._read_poses(reader, odom_topic)
        self.camera_frames = CameraFrames(self.name, camera, robot_frame, self.tree)
        self.camera_frames.info = self.info

    @classmethod
    def from_spec(cls, spec: str, limit: int | None = None, **options) -> RosBag:
        return cls(spec, limit=limit, name=spec, **options)

    @contextmanager
    def _reader(self):
        """An open ``AnyReader`` on the bag (broken bags are an :class:`InputError`)."""
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        try:
            reader = AnyReader([self.path],
                               default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            reader.open()
        except Exception as e:  # rosbags raises its own error types for broken bags
            first = next((line.strip() for line in str(e).splitlines() if line.strip()),
                         type(e).__name__)  # a broken metadata.yaml: a YAML error's lines
            raise InputError(f"bag {self.path}: cannot read: {first}") from None
        try:
            yield reader
        finally:
            reader.close()

    def _choose_topics(self, reader, rgb: str | None, depth: str | None,
                       info: str | None) -> None:
        by_topic = {c.topic: c for c in reader.connections}
        images = sorted(t for t, c in by_topic.items() if c.msgtype in IMAGE_TYPES)
        infos = sorted(t for t, c in by_topic.items() if c.msgtype == CAMERA_INFO)
        listing = ", ".join(images) or "none"
        for asked, what, types in ((rgb, "colour", IMAGE_TYPES), (depth, "depth", IMAGE_TYPES),
                                   (info, "camera info", (CAMERA_INFO,))):
            if asked is not None and asked not in by_topic:
                raise InputError(f"bag {self.path}: no {what} topic {asked!r} (image topics: "
                                 f"{listing}; camera info: {', '.join(infos) or 'none'})")
            if asked is not None and by_topic[asked].msgtype not in types:
                raise InputError(f"bag {self.path}: topic {asked!r} is a "
                                 f"{by_topic[asked].msgtype}, not a {' or '.join(types)}")
        chosen = []
        if depth is None:
            candidates = sorted((t for t in images if "depth" in t.lower() and t != rgb),
                                key=_depth_rank)
            if not candidates:
                raise InputError(f"bag {self.path}: no depth image topic found (image topics: "
                                 f"{listing}); name one with --depth-topic")
            depth = candidates[0]
            chosen.append(f"depth {depth}")
        if rgb is None:
            candidates = sorted((t for t in images if "depth" not in t.lower()
                                 and t != depth), key=_colour_rank)
            if not candidates:
                raise InputError(f"bag {self.path}: no colour image topic found (image "
                                 f"topics: {listing}); name one with --rgb-topic")
            rgb = candidates[0]
            chosen.append(f"colour {rgb}")
        if info is None and infos:
            for ns in (_namespace(depth), _namespace(rgb)):
                beside = [t for t in infos if t.rpartition("/")[0] == ns]
                if beside:
                    info = beside[0]
                    break
            else:
                info = infos[0] if len(infos) == 1 else None
            if info is not None:
                chosen.append(f"camera info {info}")
        if chosen:
            log.warning("%s: chose topics: %s", self.name, ", ".join(chosen))
        self.rgb_topic, self.depth_topic, self.info_topic = rgb, depth, info
        self.connections = (by_topic[rgb], by_topic[depth])

    def _read_info(self, reader) -> tuple[CameraIntrinsics, int, int] | None:
        if self.info_topic is None:
            return None
        conns = [c for c in reader.connections if c.topic == self.info_topic]
        for conn, _, raw in reader.messages(connections=conns):
            try:
                info = camera_info_intrinsics(reader.deserialize(raw, conn.msgtype))
            except Exception as e:
                raise InputError(f"bag {self.path}: cannot read {self.info_topic}: {e}") from None
            if info is None:
                log.warning("%s: %s is uncalibrated (zero focal length): ignored", self.name,
                            self.info_topic)
            return info
        log.warning("%s: %s holds no message", self.name, self.info_topic)
        return None

    def _read_poses(self, reader, odom_topic: str | None) -> None:
        """The first pass (module docstring): ``self.poses`` the robot's poses
        (a :class:`PoseHistory` of them all), ``self.tree`` the TF tree,
        ``self.odometry_source`` what gave the poses (None: nothing)."""
        by_topic = {c.topic: c for c in reader.connections}
        odometry = sorted(t for t, c in by_topic.items() if c.msgtype == ODOMETRY)
        if odom_topic is not None and by_topic.get(odom_topic) is None:
            raise InputError(f"bag {self.path}: no odometry topic {odom_topic!r} "
                             f"(nav_msgs/Odometry topics: {', '.join(odometry) or 'none'})")
        if odom_topic is not None and by_topic[odom_topic].msgtype != ODOMETRY:
            raise InputError(f"bag {self.path}: topic {odom_topic!r} is a "
                             f"{by_topic[odom_topic].msgtype}, not a {ODOMETRY}")
        if odom_topic is None and odometry:
            odom_topic = "/odom" if "/odom" in odometry else odometry[0]
            if len(odometry) > 1:
                log.warning("%s: several nav_msgs/Odometry topics (%s): took %s (name one "
                            "with --odom-topic)", self.name, ", ".join(odometry), odom_topic)
        conns = [c for c in reader.connections if c.msgtype == TF
                 or c.topic == odom_topic]
        poses, tf, self.tree = [], [], TransformTree()
        for conn, _, raw in reader.messages(connections=conns) if conns else ():
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as e:
                self.skip_log.add(f"{conn.topic}", "corrupt message", str(e))
                continue
            if conn.topic == odom_topic:
                poses.append(odometry_pose(msg))
            else:
                self.tree.add(msg, static=conn.topic.rpartition("/")[2] == "tf_static")
                tf += tf_poses(msg, self.odom_frame, self.robot_frame)
        self.odometry_source = None
        if poses:
            self.odometry_source = f"odometry {odom_topic}"
        elif tf:
            poses, self.odometry_source = tf, f"tf {self.odom_frame} -> {self.robot_frame}"
        self.poses = PoseHistory.recorded(poses, POSE_MAX_AGE_S)
        if self.tree.skipped:
            log.warning("%s: %d TF transforms skipped (zero or non-finite)", self.name,
                        self.tree.skipped)
        if self.odometry_source:
            log.warning("%s: robot poses from %s (%d)", self.name, self.odometry_source,
                        len(poses))

    # -------------------------------------------------------------------- reading
    def __iter__(self) -> Iterator[Frame]:
        self.skip_log.clear()
        return (f for f in islice(self._pairs(), self.limit) if f is not None)

    def _pairs(self) -> Iterator[Frame | None]:
        """One item per colour image in stamp order: its frame, or None when skipped."""
        rgb_conn, depth_conn = self.connections
        limit = self.max_time_diff_ns
        pending: deque = deque()        # colour (stamp, msg, msgtype) awaiting depth
        depths: list = []               # depth (stamp, serial, msg, msgtype), by stamp
        latest_depth = latest_rgb = -(1 << 62)
        serial = 0
        with self._reader() as reader:
            conns = [c for c in reader.connections if c.topic in (self.rgb_topic,
                                                                   self.depth_topic)]
            for conn, bag_time, raw in reader.messages(connections=conns):
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                    stamp = _stamp_ns(msg, bag_time)
                except Exception as e:  # a corrupt message: its frame cannot be made
                    self.skip_log.add(f"{conn.topic}@{bag_time}", "corrupt message", str(e))
                    if conn.topic == rgb_conn.topic:
                        yield None
                    continue
                if conn.topic == depth_conn.topic:
                    serial += 1
                    bisect.insort(depths, (stamp, serial, msg, conn.msgtype))
                    latest_depth = max(latest_depth, stamp)
                else:
                    pending.append((stamp, msg, conn.msgtype))
                    latest_rgb = max(latest_rgb, stamp)
                while pending and (pending[0][0] + limit <= latest_depth
                                   or pending[0][0] + DEPTH_LAG_S * 1e9 <= latest_rgb):
                    yield self._match(pending.popleft(), depths)
            while pending:
                yield self._match(pending.popleft(), depths)

    def _match(self, colour: tuple, depths: list) -> Frame | None:
        stamp, msg, msgtype = colour
        name = f"{self.path.stem}/{stamp}"
        limit = self.max_time_diff_ns
        # Depth images too old for this colour image are too old for every later one.
        while depths and depths[0][0] < stamp - limit:
            depths.pop(0)
        near = [k for k, d in enumerate(depths) if abs(d[0] - stamp) <= limit]
        if not near:
            self.skip_log.add(name, "unmatched timestamp", f"no depth within "
                              f"{limit / 1e6:.0f} ms on {self.depth_topic}", stamp * 1e-9)
            return None
        k = min(near, key=lambda k: abs(depths[k][0] - stamp))
        depth_stamp, _, depth_msg, depth_type = depths.pop(k)
        try:
            return self._frame(name, stamp, msg, msgtype, depth_stamp, depth_msg, depth_type)
        except _Skip as s:
            self.skip_log.add(name, s.reason, s.detail, stamp * 1e-9)
            return None

    def _frame(self, name: str, stamp: int, msg, msgtype: str, depth_stamp: int, depth_msg,
               depth_type: str) -> Frame:
        extras = {"sequence": self.path.stem, "rgb_topic": self.rgb_topic,
                  "depth_topic": self.depth_topic,
                  "depth_time_diff_s": (depth_stamp - stamp) * 1e-9}
        pose = self.poses.at(stamp)
        if pose is not None:
            extras["odometry"] = [float(v) for v in pose]
        return self.camera_frames.frame(decode_colour(msg, msgtype),
                                        decode_depth(depth_msg, depth_type), stamp,
                                        msg.header.frame_id, name, extras)
