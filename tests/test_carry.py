"""Labels carried back from nearer views (labelling/carry.py): a box labelled near in a
later frame lands on the pixels it projects to in an earlier one, never through a nearer
occluder; conflicts become ignore; a pose jump stops carrying; unposed frames stay."""

import math

import numpy as np
import pytest

from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.geometry.camera_pose import camera_poses
from smallobstacle.labelling.carry import LabelledView, carry_back
from smallobstacle.labels import IGNORE, OBSTACLE, OTHERS, ROAD

H, W = 48, 64
K = CameraIntrinsics(50.0, 50.0, 32.0, 24.0)
BOX = (-0.21, 0.21, -0.21, 0.21, 4.0)      # x0, x1, y0, y1 (m) of a face at world z = 4 m
WALL = (-50.0, 50.0, -50.0, 50.0, 10.0)
# the box seen from z = 0: |u - 32| <= 0.21 * 50 / 4 = 2.6 px -> columns 30..34, rows 22..26
BOX_AT_0 = (slice(22, 27), slice(30, 35))
HOLE = (slice(16, 33), slice(24, 41))      # the far frame's own labels: road round a hole


def render(camera_z: float, surfaces) -> tuple[np.ndarray, np.ndarray]:
    """Exact depth (H, W) of fronto-parallel rectangles seen from (0, 0, camera_z) looking
    along +z, and the index of the surface each pixel shows."""
    rows, cols = np.mgrid[0:H, 0:W].astype(np.float64)
    a, b = (cols - K.cx) / K.fx, (rows - K.cy) / K.fy
    depth, which = np.full((H, W), np.inf), np.full((H, W), -1)
    for s, (x0, x1, y0, y1, z) in enumerate(surfaces):
        dz = z - camera_z
        hit = (dz > 0) & (a * dz >= x0) & (a * dz <= x1) & (b * dz >= y0) & (b * dz <= y1) \
            & (dz < depth)
        depth[hit], which[hit] = dz, s
    return depth.astype(np.float32), which


def pose_z(z: float) -> np.ndarray:
    pose = np.eye(4)
    pose[2, 3] = z
    return pose


def near_view(stamp: float = 1.5, box_label: int = OBSTACLE, z: float = 2.0) -> LabelledView:
    """The box 2 m ahead, labelled ``box_label``, the wall behind it *others*."""
    depth, which = render(z, [BOX, WALL])
    label = np.where(which == 0, box_label, OTHERS).astype(np.uint8)
    return LabelledView(depth, K, pose_z(z), stamp, label)


def far_label() -> np.ndarray:
    """Road all round the box (so that it lies inside the road's ROI), ignore near it."""
    label = np.full((H, W), ROAD, np.uint8)
    label[HOLE] = IGNORE
    return label


def far_view(surfaces=(BOX, WALL)) -> LabelledView:
    """The box 4 m ahead, too far for geometry: ignore round it."""
    depth, _ = render(0.0, list(surfaces))
    return LabelledView(depth, K, pose_z(0.0), 0.0, far_label())


def expected_box() -> np.ndarray:
    out = far_label()
    out[BOX_AT_0] = OBSTACLE
    return out


def test_box_labelled_near_is_carried_to_its_pixels_in_the_earlier_frame():
    labels, stats = carry_back([far_view(), near_view()])
    assert np.array_equal(labels[0], expected_box())       # the 25 pixels of the box, no more
    assert np.array_equal(labels[1], near_view().label)    # the later frame unchanged
    assert stats.carried_obstacle == 25 and stats.carried_road == 0
    assert stats.pairs == 1 and stats.jumps == 0 and stats.runs == 1


def test_a_pixel_without_reading_takes_the_label_when_nothing_nearer_is_around():
    far = far_view()
    far.depth[24, 32] = np.nan               # a dropout in the middle of the box
    labels, _ = carry_back([far, near_view()])
    assert np.array_equal(labels[0], expected_box())


def test_no_reading_at_the_silhouette_is_left_alone():
    # the sensor drops readings at the box's edge: column 30 (inside the box) and 29 (the
    # wall just beside it); the wall's readings two columns on lie 6 m behind the box
    far = far_view()
    far.depth[:, 29:31] = 0.0
    labels, _ = carry_back([far, near_view()])
    want = expected_box()
    want[22:27, 30] = IGNORE
    assert np.array_equal(labels[0], want)


def test_never_labelled_through_a_nearer_occluder():
    # a post 1 m ahead covers columns 26..32 of the far frame; the near frame (at z = 2 m)
    # has passed it and does not see it
    post = (-0.12, 0.0, -0.3, 0.3, 1.0)
    far = far_view([BOX, WALL, post])
    far.depth[:, 33] = 0.0                   # no reading at the post's edge (column 33)
    labels, stats = carry_back([far, near_view()])
    want = far_label()
    want[22:27, 34] = OBSTACLE               # only the column the post hides nowhere
    assert np.array_equal(labels[0], want)
    assert stats.carried_obstacle == 5


def test_road_against_obstacle_from_two_views_becomes_ignore():
    views = [far_view(), near_view(1.5, OBSTACLE), near_view(1.6, ROAD)]
    labels, stats = carry_back(views)
    assert np.array_equal(labels[0], far_label())
    assert stats.conflicts == 25 and stats.carried_obstacle == 0 and stats.carried_road == 0


def test_carried_label_against_the_frames_own_becomes_ignore():
    far = far_view()
    far.label[BOX_AT_0] = ROAD               # the frame's own (wrong) confident label
    far.label[22, 30] = OBSTACLE             # and one that agrees
    labels, stats = carry_back([far, near_view()])
    want = far_label()
    want[22, 30] = OBSTACLE
    assert np.array_equal(labels[0], want)
    assert stats.contradicted == 24 and stats.confirmed == 1


def test_an_obstacle_outside_the_roads_roi_is_not_carried():
    # seen from afar the road does not close round the box: no stage-2 obstacle there
    far = far_view()
    far.label[:] = IGNORE
    far.label[40:, :] = ROAD                 # road only at the bottom, below the box
    labels, stats = carry_back([far, near_view()])
    assert np.array_equal(labels[0], far.label)
    assert stats.outside_roi == 25 and stats.carried_obstacle == 0


def test_a_pose_jump_stops_carrying_and_is_counted():
    # the same 2 m forward in 0.5 s: faster than 0.5 m + 2 m/s * 0.5 s
    labels, stats = carry_back([far_view(), near_view(stamp=0.5)])
    assert np.array_equal(labels[0], far_label())
    assert stats.jumps == 1 and stats.runs == 2 and stats.pairs == 0


def test_only_within_the_horizon_and_the_sequence():
    labels, stats = carry_back([far_view(), near_view(stamp=1.5)], horizon_s=1.0)
    assert np.array_equal(labels[0], far_label()) and stats.pairs == 0
    near = near_view()
    near.sequence = "other"
    labels, stats = carry_back([far_view(), near])
    assert np.array_equal(labels[0], far_label()) and stats.runs == 2


def test_a_view_without_a_pose_is_left_as_it_was():
    far = far_view()
    far.pose = None
    far.label[0, 0] = OTHERS
    labels, stats = carry_back([far, near_view()])
    assert np.array_equal(labels[0], far.label) and labels[0] is not far.label
    assert stats.unposed == 1 and stats.pairs == 0
    bad = near_view()
    bad.pose = np.full((4, 4), np.nan)       # not a rigid transform: taken as none
    labels, stats = carry_back([far_view(), bad])
    assert np.array_equal(labels[0], far_label()) and stats.bad_poses == 1


def test_bad_arguments_are_one_line_errors():
    with pytest.raises(InputError, match="horizon_s > 0"):
        carry_back([far_view()], horizon_s=0)
    view = far_view()
    view.label = view.label.astype(np.int32)
    with pytest.raises(InputError, match="uint8"):
        carry_back([view])


def test_camera_poses_from_what_frames_carry():
    rgb, depth = np.zeros((H, W, 3), np.uint8), np.ones((H, W), np.float32)
    posed = Frame(rgb, depth, K, pose=pose_z(3.0))
    robot = Frame(rgb, depth, K, camera_height_m=1.0, camera_pitch_deg=10.0,
                  extras={"odometry": [1.0, 2.0, math.pi / 2], "camera_offset": [0.3, 0, 0]})
    no_mounting = Frame(rgb, depth, K, extras={"odometry": [1.0, 2.0, 0.0]})
    bare = Frame(rgb, depth, K)
    poses = camera_poses([posed, robot, no_mounting, bare])
    assert np.array_equal(poses[0], pose_z(3.0))
    assert poses[2] is None and poses[3] is None
    c, s = math.cos(math.radians(10)), math.sin(math.radians(10))
    # base_link at (1, 2) facing +y; the camera 0.3 m ahead of it, 1 m up, 10 deg down
    want = np.array([[1, 0, 0, 1.0], [0, -s, c, 2.3], [0, -c, -s, 1.0], [0, 0, 0, 1]])
    np.testing.assert_allclose(poses[1], want, atol=1e-12)
