"""The costmap source (geometry/cloud.py, ros2/messages.py): a rendered box on a floor as
PointCloud2 through the rosbags type store, marking its faces and clearing the floor."""

from __future__ import annotations

import numpy as np
import pytest
from rosmsgs import STAMP, typestore
from test_hha import BOX, HEIGHT_M, PITCH_DEG, K, render_floor_and_box

from smallobstacle.geometry.cloud import obstacle_cloud
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.ros2.messages import cloud_message, cloud_points, rosbags_factory

TS = typestore(False)
GROUND = GroundModel(K, HEIGHT_M, PITCH_DEG)
TYPE = "sensor_msgs/msg/PointCloud2"


def _scene():
    depth, surface, _ = render_floor_and_box()
    road = ((surface == 0) & (depth > 0)).astype(np.uint8)  # the floor is road, the box not
    return depth, surface, road


def test_the_box_is_marked_on_its_faces_and_the_floor_cleared():
    depth, surface, road = _scene()
    cloud = obstacle_cloud(road, depth, GROUND, stride=2, free_stride=4)
    x, y, z = cloud.obstacles.T
    rows, cols = np.nonzero((surface[::2, ::2] > 0) & (depth[::2, ::2] > 0))
    face = surface[::2, ::2][rows, cols]
    height = GROUND.pixel_to_robot(2 * rows, 2 * cols, depth[2 * rows, 2 * cols])[2]
    assert len(x) == (height >= 0.025).sum() > 600  # the box's grid pixels but its lowest cm
    assert (height[height < 0.025] >= 0).all() and (face[height < 0.025] == 2).all()
    tol = 1e-3
    assert (x >= BOX["forward"][0] - tol).all() and (x <= BOX["forward"][1] + tol).all()
    assert (np.abs(y) <= BOX["lateral"][1] + tol).all()
    assert (z >= 0.025).all() and z.max() == pytest.approx(BOX["up"][1], abs=tol)
    front = face[height >= 0.025] == 2
    assert front.sum() > 100
    np.testing.assert_allclose(x[front], BOX["forward"][0], atol=1e-4)  # the front face
    fx, fy, fz = cloud.free.T
    assert len(fx) > 1000 and np.abs(fz).max() < 1e-4  # floor points, on the ground
    inside = ((fx > BOX["forward"][0]) & (fx < BOX["forward"][1])
              & (np.abs(fy) < BOX["lateral"][1]))
    assert not inside.any()  # nothing cleared under the box


def test_flat_non_road_is_neither_marked_nor_cleared_and_a_drop_is_marked():
    depth, surface, road = _scene()
    marking = np.zeros_like(road, bool)
    marking[200:220, 40:80] = True  # a patch of floor the segmenter did not call road
    road[marking] = 0
    hole = np.zeros_like(road, bool)
    hole[220:236, 200:240] = True  # floor the segmenter calls road, 24 % farther: a drop
    depth = depth.copy()
    depth[hole] *= 1.2
    cloud = obstacle_cloud(road, depth, GROUND, stride=2, free_stride=2)
    depth0, _, road0 = _scene()
    plain = obstacle_cloud(road0, depth0, GROUND, stride=2, free_stride=2)
    drops = cloud.obstacles[:, 2] < -0.05
    assert drops.sum() == hole[::2, ::2].sum()  # every hole pixel marked, z = -0.24 h
    np.testing.assert_allclose(cloud.obstacles[drops, 2], -0.2 * HEIGHT_M, atol=1e-4)
    np.testing.assert_array_equal(cloud.obstacles[~drops], plain.obstacles)  # patch: unmarked
    assert len(plain.free) - len(cloud.free) == (marking | hole)[::2, ::2].sum()  # uncleared


def test_a_reading_below_the_floor_beyond_the_drop_range_is_noise_not_a_drop():
    """A far reading 10 % too long lies 12 cm below the floor: within ``drop_range_m``
    (3 m) a drop, beyond it the sensor's noise (3 sigma of a structured-light sensor
    exceeds 5 cm past about 3.25 m), no phantom drop for the costmap."""
    depth, surface, road = _scene()
    floor = (surface == 0) & (depth > 0)
    near, far = floor & (depth > 1.5) & (depth < 2.5), floor & (depth > 3.5) & (depth < 6.0)
    assert near[::2, ::2].sum() > 200 and far[::2, ::2].sum() > 200
    noisy = depth.copy()
    noisy[near | far] *= 1.1
    cloud = obstacle_cloud(road, noisy, GROUND, stride=2)
    drops = cloud.obstacles[cloud.obstacles[:, 2] < -0.05]
    assert len(drops) == near[::2, ::2].sum()
    assert np.hypot(drops[:, 0], drops[:, 1]).max() < 3.0
    ungated = obstacle_cloud(road, noisy, GROUND, stride=2, drop_range_m=np.inf)
    assert (ungated.obstacles[:, 2] < -0.05).sum() == (near | far)[::2, ::2].sum()
    gated = obstacle_cloud(road, noisy, GROUND, stride=2, drop_range_m=2.0)
    assert 0 < (gated.obstacles[:, 2] < -0.05).sum() < len(drops)


def test_cloud_message_follows_the_pointcloud2_definition_read_with_plain_numpy():
    depth, _, road = _scene()
    cloud = obstacle_cloud(road, depth, GROUND)
    msg = cloud_message(cloud.obstacles, STAMP, rosbags_factory(TS), "base_link")
    back = TS.deserialize_cdr(TS.serialize_cdr(msg, TYPE), TYPE)
    n = len(cloud.obstacles)
    assert n > 100
    # sensor_msgs/PointField: FLOAT32 = 7; x, y, z packed from offset 0, one count each.
    assert [(f.name, f.offset, f.datatype, f.count) for f in back.fields] == [
        ("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1)]
    assert (back.height, back.width, back.point_step, back.row_step) == (1, n, 12, 12 * n)
    assert back.is_bigendian is False and back.is_dense is True
    assert len(back.data) == back.row_step * back.height
    assert back.header.frame_id == "base_link"
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (STAMP // 10**9, STAMP % 10**9)
    xyz = np.frombuffer(bytes(back.data), dtype="<f4").reshape(n, 3)  # not the project's
    np.testing.assert_array_equal(xyz, cloud.obstacles)
    np.testing.assert_array_equal(cloud_points(back), cloud.obstacles)
    empty = cloud_message(np.zeros((0, 3)), STAMP, rosbags_factory(TS))
    empty = TS.deserialize_cdr(TS.serialize_cdr(empty, TYPE), TYPE)
    assert (empty.width, empty.row_step, len(empty.data)) == (0, 0, 0)
    assert cloud_points(empty).shape == (0, 3)


def _foreign_cloud(xyz: np.ndarray, bigendian: bool, pad: int):
    """A PointCloud2 as another driver writes one: ``xyz`` ``(H, W, 3)`` with an
    ``intensity`` field between y and z, 20 bytes a point and ``pad`` bytes after each
    row (row_step > width * point_step)."""
    t = TS.types
    h, w = xyz.shape[:2]
    order = ">" if bigendian else "<"
    point = np.dtype({"names": ["x", "y", "intensity", "z"], "formats": [order + "f4"] * 4,
                      "offsets": [0, 4, 8, 16], "itemsize": 20})
    rows = np.zeros((h, w * 20 + pad), np.uint8)
    packed = np.zeros((h, w), point)
    packed["x"], packed["y"], packed["z"] = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    packed["intensity"] = 99.0
    rows[:, :w * 20] = packed.view(np.uint8).reshape(h, w * 20)
    rows[:, w * 20:] = 0xFF  # padding: NaN if read as a point
    fields = [t["sensor_msgs/msg/PointField"](name=name, offset=off, datatype=7, count=1)
              for name, off in (("x", 0), ("y", 4), ("intensity", 8), ("z", 16))]
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                      frame_id="camera")
    return t[TYPE](header=header, height=h, width=w, fields=fields, is_bigendian=bigendian,
                   point_step=20, row_step=w * 20 + pad, data=rows.reshape(-1), is_dense=True)


def test_cloud_points_reads_each_row_at_its_row_step_in_either_byte_order():
    xyz = np.arange(2 * 3 * 3, dtype=np.float32).reshape(2, 3, 3) / 4
    for bigendian in (False, True):
        for pad in (0, 8):
            msg = _foreign_cloud(xyz, bigendian, pad)
            np.testing.assert_array_equal(cloud_points(msg), xyz.reshape(-1, 3))
