"""The obstacle memory for the camera's blind zone: projection, forgetting, footprint checks,
and the driver's guard built on it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from smallobstacle.frame import CameraIntrinsics, InputError
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.planning.apf import Plan
from smallobstacle.planning.memory import (
    ObstacleMemory,
    odometry_frame,
    robot_frame,
    thin,
    unread_edges,
)
from smallobstacle.sim.drive import Driver, Robot, arc, sweep_times

K = CameraIntrinsics(262.5, 262.5, 159.5, 119.5)  # 320x240
GROUND = GroundModel(K, 1.2, 15.0)
H, W = 240, 320


def road_with_hole(x: float, y: float, half: float = 0.05) -> np.ndarray:
    """All road except the ground square of side ``2 half`` around ``(x, y)`` (robot frame)."""
    road = np.ones((H, W), np.uint8)
    rows, cols = np.mgrid[0:H, 0:W]
    gx, gy = GROUND.pixel_to_ground(rows, cols)
    road[(np.abs(gx - x) <= half) & (np.abs(gy - y) <= half)] = 0
    return road


def face_depth(x_m: float) -> np.ndarray:
    """``(H, W)`` depth of the vertical plane ``x = x_m`` (robot frame) facing the camera."""
    v = (np.mgrid[0:H, 0:W][0] - K.cy) / K.fy
    phi = math.radians(15.0)
    return (x_m / (math.cos(phi) - v * math.sin(phi))).astype(np.float32)


def test_an_obstacle_seen_ahead_is_remembered_where_it_lies_after_the_robot_moves():
    memory = ObstacleMemory(GROUND, keep_m=2.0, stride=1)
    memory.update(road_with_hole(1.5, 0.2), (10.0, 5.0, math.pi / 2))  # facing +y
    pts = memory.points
    assert len(pts) > 20
    # robot frame (1.5, 0.2) at yaw 90 deg is world (10 - 0.2, 5 + 1.5)
    assert np.abs(pts.mean(axis=0) - (9.8, 6.5)).max() < 0.02
    # 1 m further on the obstacle is 0.5 m ahead: below the bottom row, out of view, kept
    memory.update(np.ones((H, W), np.uint8), (10.0, 6.0, math.pi / 2), t=5.0)
    assert len(memory.points) == len(pts)
    assert memory.hits(np.array([[10.0, 6.3, math.pi / 2]]), 0.5, 0.5)   # front edge on it
    assert not memory.hits(np.array([[10.0, 6.0, math.pi / 2]]), 0.5, 0.5)  # 0.25 m short
    assert memory.hits(np.array([[10.0, 6.0, math.pi / 2]]), 0.5, 0.5, margin_m=0.3)


def test_with_depth_an_obstacle_is_remembered_where_it_stands_not_where_its_ray_lands():
    """Pixels of something 0.2 m nearer than the ground their rays meet (a ball's bulge, a
    table's edge): the depth puts them where they are; the ceiling is not an obstacle."""
    road = road_with_hole(1.5, 0.2)
    rows, cols = np.mgrid[0:H, 0:W]
    v = (rows - K.cy) / K.fy
    phi = math.radians(15.0)
    depth = np.where(road == 0, face_depth(1.3), 0.0).astype(np.float32)  # none elsewhere
    memory = ObstacleMemory(GROUND, behind_m=0.0, stride=1)
    memory.update(road, (0.0, 0.0, 0.0), depth=depth)
    np.testing.assert_allclose(memory.points[:, 0], 1.3, atol=1e-6)
    assert abs(memory.points[:, 1].mean() - 0.2 * 1.3 / 1.5) < 0.02  # same rays, nearer
    without = ObstacleMemory(GROUND, behind_m=0.0, stride=1)
    without.update(road, (0.0, 0.0, 0.0))  # the rays' ground points, 1.45-1.55 m
    assert abs(without.points[:, 0].mean() - 1.5) < 0.02
    road = np.ones((H, W), np.uint8)
    road[:40] = 0  # non-road above the horizon (row 49): a ceiling 2.5 m up, 2-5 m ahead
    depth = np.zeros((H, W), np.float32)
    depth[:40] = (-1.3 / (v * math.cos(phi) + math.sin(phi)))[:40]  # z = 1.2 - d (...) = 2.5
    ceiling = ObstacleMemory(GROUND, behind_m=0.0, stride=1, keep_m=10.0)
    ceiling.update(road, (0.0, 0.0, 0.0), depth=depth)
    assert len(ceiling.points) == 0
    low = ObstacleMemory(GROUND, behind_m=0.0, stride=1, keep_m=10.0, max_height_m=3.0)
    low.update(road, (0.0, 0.0, 0.0), depth=depth)  # a robot 3 m tall would touch it
    assert len(low.points) > 1000 and np.hypot(*low.points.T).max() <= 10.0


def plane_depth(z_m: float) -> np.ndarray:
    """``(H, W)`` depth of the horizontal plane ``z_m`` above the ground (0 where none)."""
    rows = np.mgrid[0:H, 0:W][0]
    phi = math.radians(15.0)
    down = (rows - K.cy) / K.fy * math.cos(phi) + math.sin(phi)
    with np.errstate(divide="ignore"):
        return np.where(down > 0, (1.2 - z_m) / down, 0.0).astype(np.float32)


def test_non_road_the_depth_shows_flat_is_kept_apart_from_the_obstacles():
    """A stain the segmenter took for an obstacle lies at the ground's depth, and so does
    grass beside the walkway: both go to ``flat_points``, which no motion is vetoed by;
    the same pixels 5 cm up (a brick's top) or 10 cm down (the car road below the curb)
    are obstacles, and with ``flat_m=0`` everything is."""
    road = road_with_hole(1.5, 0.2)
    robot = Robot()
    for z, flat in ((0.0, True), (0.05, False), (-0.1, False)):
        memory = ObstacleMemory(GROUND, stride=1)
        memory.update(road, (0.0, 0.0, 0.0), depth=plane_depth(z))
        kept = (memory.flat_points, memory.points)[not flat]  # the hole's 10 x 10 cm
        assert len(kept) >= 20 and len(memory.flat_points) + len(memory.points) == len(kept)
        # 1.4-1.6 m ahead: under the footprint's front edge within 3 s at 0.5 m/s
        states = arc((0.0, 0.0, 0.0), 0.5, 0.0, sweep_times(0.5, 0.0, 3.0))
        assert memory.hits(states, robot.length_m, robot.width_m) != flat
    every = ObstacleMemory(GROUND, stride=1, flat_m=0.0)
    every.update(road, (0.0, 0.0, 0.0), depth=plane_depth(0.0))
    assert len(every.points) > 20 and len(every.flat_points) == 0
    grass = np.ones((H, W), np.uint8)
    grass[:, :40] = 0
    border = ObstacleMemory(GROUND, stride=1)
    border.update(grass, (0.0, 0.0, 0.0), depth=plane_depth(0.0))
    assert len(border.points) == 0 and len(border.flat_points) > 100
    assert len(border.near((0.0, 0.0, 0.0), 2.0, flat=True)) == len(border.flat_points)
    border.update(np.ones((H, W), np.uint8), (0.0, 0.0, 0.0), t=2.0)  # seen as road again
    assert len(border.flat_points) == 0  # the edge pixels' too
    with pytest.raises(InputError):
        ObstacleMemory(GROUND, flat_m=2.0)


def test_what_the_frame_sees_again_replaces_the_memory_and_far_points_are_dropped():
    memory = ObstacleMemory(GROUND, keep_m=2.0, stride=1)
    memory.update(road_with_hole(1.5, 0.0), (0.0, 0.0, 0.0))
    assert len(memory.points) > 0
    before = len(memory.points)
    memory.update(np.ones((H, W), np.uint8), (0.0, 0.0, 0.0), t=0.5)  # road, but held 1 s
    assert len(memory.points) == before
    memory.update(road_with_hole(1.5, 0.0), (0.0, 0.0, 0.0), t=0.75)  # seen again: renewed
    assert len(memory.points) == before
    memory.update(np.ones((H, W), np.uint8), (0.0, 0.0, 0.0), t=1.5)  # road 0.75 s later: held
    assert len(memory.points) == before
    memory.update(np.ones((H, W), np.uint8), (0.0, 0.0, 0.0), t=1.8)  # 1.05 s: forgotten
    assert len(memory.points) == 0
    memory.update(road_with_hole(1.5, 0.0), (0.0, 0.0, 0.0))
    memory.update(np.ones((H, W), np.uint8), (-1.0, 0.0, math.pi), t=0.1)  # 2.5 m behind
    assert len(memory.points) == 0
    memory.update(road_with_hole(3.0, 0.0), (0.0, 0.0, 0.0))  # beyond keep_m: not stored
    assert len(memory.points) == 0


def test_the_road_border_is_remembered_unless_only_obstacles_are_asked_for():
    road = np.ones((H, W), np.uint8)
    road[:, :40] = 0  # grass along the left edge: outside the road's ROI
    memory = ObstacleMemory(GROUND, stride=1)
    memory.update(road, (0.0, 0.0, 0.0))
    assert len(memory.points) > 0
    _, y = GROUND.pixel_to_ground(np.full(1, H - 1), np.full(1, 39))
    assert memory.points[:, 1].min() >= y[0] - 1e-9  # all on the left, beyond column 39
    inside = ObstacleMemory(GROUND, stride=1, borders=False)
    inside.update(road, (0.0, 0.0, 0.0))
    assert len(inside.points) == 0
    with pytest.raises(InputError):
        ObstacleMemory(GROUND, keep_m=0)


def reached(path_m) -> Plan:
    path = np.asarray(path_m, np.float64)
    return Plan("reached", (0, 0), np.zeros((len(path), 2)), path, 0.0, len(path))


def test_the_guard_passes_a_clear_command_and_turns_away_from_a_remembered_obstacle():
    robot = Robot()
    driver = Driver(robot, 0.25, 1.45)
    memory = ObstacleMemory(GROUND, stride=1)
    memory.points = np.array([[0.1, 0.2], [-0.2, -0.2]])  # under the footprint: no motion
    v, w = driver.command(reached([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]))
    assert v == pytest.approx(0.5) and w == pytest.approx(0.0)
    assert driver.guard(v, w, (0.0, 0.0, 0.0), memory) == (v, w)  # avoids them: ignored
    memory.points = np.array([[0.55, 0.1], [0.55, 0.15]])  # ahead, a little to the left
    # Without a plan to rejoin: the recovery turn, away from the points' side.
    gv, gw = driver.guard(v, w, (0.0, 0.0, 0.0), memory)
    assert gv == 0.0 and gw == pytest.approx(-math.radians(15) / 0.25)
    driver.reset()
    # A row of points right across the front: no arc forward is safe, it turns on the
    # spot, away from the side with more points (a tie here: left).
    memory.points = np.array([[0.45, y] for y in np.linspace(-1.0, 1.0, 41)])
    gv, gw = driver.guard(v, w, (0.0, 0.0, 0.0), memory)
    assert gv == 0.0 and gw == pytest.approx(math.radians(15) / 0.25)
    driver.reset()
    memory.points = np.array([[0.45, y] for y in np.linspace(-1.0, 1.0, 41)]
                             + [[0.6, 0.3], [0.6, 0.4]])
    gv, gw = driver.guard(v, w, (0.0, 0.0, 0.0), memory)  # more on the left: turns right
    assert gv == 0.0 and gw == pytest.approx(-math.radians(15) / 0.25)
    # boxed in on the spot, nothing behind: backs up
    memory.points = np.array([[0.3, 0.22], [0.3, -0.22]])  # at both front corners
    assert driver.guard(v, w, (0.0, 0.0, 0.0), memory) == (-0.15, 0.0)


def test_the_detour_takes_the_robot_round_an_obstacle_the_plan_cannot_see():
    """A blind planner (its path always straight ahead, as the image's when the obstacle is
    under the bottom row): the guard's detour drives round a 20 cm box remembered 0.5 m
    ahead of the robot's front without touching it, and rejoins the straight line."""
    robot = Robot()
    driver = Driver(robot, 0.25, 1.45)
    memory = ObstacleMemory(GROUND, stride=1)
    gx, gy = np.meshgrid(np.linspace(0.65, 0.85, 9), np.linspace(-0.05, 0.15, 9))
    memory.points = np.column_stack([gx.ravel(), gy.ravel()])  # the box's ground cells
    straight = reached([[1.45, 0.0], [2.0, 0.0], [3.0, 0.0]])
    state = np.zeros(3)
    detoured = 0
    for _ in range(40):
        v, w = driver.command(straight)
        safe = driver.guard(v, w, state, memory, straight)
        detoured += safe != (v, w)
        states = arc(state, *safe, sweep_times(*safe, 0.25))
        assert not memory.hits(states, robot.length_m, robot.width_m)  # never touches it
        state = states[-1]
        if state[0] > 1.5:
            break
    assert state[0] > 1.5  # past the box (its far side at 0.85 m + the half length)
    assert detoured >= 2 and driver.detour_goal is None  # it detoured, and it is over
    # Held in the odometry frame while under way: a recovery turn does not undo it.
    driver.reset()
    v, w = driver.command(straight)
    driver.guard(v, w, np.zeros(3), memory, straight)
    assert driver.detour_goal is not None
    turn = Plan("blocked", (0, 0), np.zeros((0, 2)), np.zeros((0, 2)), 15.0, 0)
    v, w = driver.command(turn)
    assert v == 0.0 and driver.guard(v, w, np.zeros(3), memory, turn)[0] > 0


def test_a_detour_does_not_turn_the_robot_past_the_heading_limit():
    """Facing 80 deg from the goal's direction, with the plan leading further left: the
    detour may not end facing beyond 90 deg, unless the limit is off."""
    memory = ObstacleMemory(GROUND, stride=1)
    gx, gy = np.meshgrid(np.linspace(0.6, 0.75, 4), np.linspace(-0.3, 0.3, 13))
    memory.points = np.column_stack([gx.ravel(), gy.ravel()])  # a bar right ahead
    left = reached([[1.45, 0.0], [1.0, 1.0], [0.5, 1.5]])
    ends = {}
    for limit in (90.0, None):
        driver = Driver(Robot(), 0.25, 1.45, heading_limit_deg=limit)
        v, w = driver.command(left, heading=math.radians(80.0))
        safe = driver.guard(v, w, np.zeros(3), memory, left)
        assert safe != (v, w)
        ends[limit] = 80.0 + math.degrees(safe[1]) * 0.75  # heading after the horizon
    # Without the limit it turns left on the spot, towards the plan; with it, backs up.
    assert ends[90.0] <= 90.0 + 1e-6 and ends[None] > 90.0


def blocked(rotate_deg: float = 15.0) -> Plan:
    return Plan("blocked", (0, 0), np.zeros((0, 2)), np.zeros((0, 2)), rotate_deg, 0)


def test_a_recovery_turn_the_memory_forbids_becomes_a_detour_towards_the_goal():
    """The pocket of closed-loop indoor seeds 2 and 9: every frame's plan is blocked (the
    view is of the wall), the recovery turns left, towards the goal, and a box just off
    the front-left corner forbids it; turning right only leads to the wall and back. The
    guard drives towards the goal's direction round the box instead, never touching it."""
    robot = Robot()
    driver = Driver(robot, 0.25, 1.45)
    memory = ObstacleMemory(GROUND, stride=1)
    yaw = math.radians(-38.0)  # the goal lies along +x
    bx, by = np.meshgrid(np.linspace(0.15, 0.35, 9), np.linspace(0.30, 0.50, 9))
    memory.points = odometry_frame(np.column_stack([bx.ravel(), by.ravel()]), (0, 0, yaw))
    state = np.array([0.0, 0.0, yaw])
    v, w = driver.command(blocked(), heading=yaw)
    assert v == 0.0 and w > 0  # the recovery: left, towards the goal ...
    states = arc(state, v, w, sweep_times(v, w, 0.75))
    assert memory.hits(states, robot.length_m, robot.width_m, 0.03)  # ... which would touch
    for _ in range(30):
        v, w = driver.command(blocked(), heading=float(state[2]))
        safe = driver.guard(v, w, state, memory, blocked())
        states = arc(state, *safe, sweep_times(*safe, 0.25))
        assert not memory.hits(states, robot.length_m, robot.width_m)
        state = states[-1]
    assert state[0] > 1.0  # it went on towards the goal instead of turning on the spot
    # A frame that could not be segmented stops the robot, detour or not.
    stop = Plan("stop", (0, 0), np.zeros((0, 2)), np.zeros((0, 2)), 0.0, 0)
    driver.detour_goal = tuple(odometry_frame(np.array([[1.0, 0.0]]), state)[0])
    assert driver.guard(0.0, 0.0, state, memory, stop) == (0.0, 0.0)


def test_thinning_keeps_the_newest_point_of_each_2cm_cell_in_order():
    points = np.array([[0.001, 0.001], [0.5, 0.5], [0.019, 0.005], [-0.001, 0.0], [0.5, 0.51]])
    seen = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    kept, kept_s = thin(points, seen)
    # cells (0, 0): rows 0 and 2, newest 2; (25, 25): row 1; (-1, 0): row 3; (25, 25): row 4
    np.testing.assert_array_equal(kept_s, [2.0, 3.0, 4.0])
    np.testing.assert_array_equal(kept, points[[2, 3, 4]])
    empty = thin(np.zeros((0, 2)), np.zeros(0))
    assert empty[0].shape == (0, 2) and empty[1].shape == (0,)


def test_a_pixel_without_a_reading_takes_the_nearest_reading_not_the_ground_behind():
    """A box's face 1.4 m ahead, its pixels marked non-road, every other row of them
    without a stereo reading (outdoor seed 17: the 7 cm mesh's top had none): with the
    neighbours' reading they stand on the face too; projected onto the ground, as with a
    1-pixel window, they land up to 15 cm behind it, where the robot's corner passes."""
    road = road_with_hole(1.5, 0.2)
    depth = np.where(road == 0, face_depth(1.4), 0.0).astype(np.float32)
    depth[::2] = 0.0
    filled = ObstacleMemory(GROUND, behind_m=0.0, stride=1)
    filled.update(road, (0.0, 0.0, 0.0), depth=depth)
    np.testing.assert_allclose(filled.points[:, 0], 1.4, atol=0.005)
    alone = ObstacleMemory(GROUND, behind_m=0.0, stride=1, window_px=1)
    alone.update(road, (0.0, 0.0, 0.0), depth=depth)
    assert alone.points[:, 0].max() > 1.5 and alone.points[:, 0].min() == pytest.approx(1.4)
    with pytest.raises(InputError):
        ObstacleMemory(GROUND, behind_m=0.0, window_px=0)


def band_depth(z_m: float = 0.0, baseline_m: float = 0.055) -> np.ndarray:
    """:func:`plane_depth` with a D415's invalid band: the columns left of ``f b / z``."""
    depth = plane_depth(z_m)
    with np.errstate(divide="ignore"):
        depth[np.arange(W)[None, :] < K.fx * baseline_m / depth] = 0.0
    return depth


def test_the_sensors_blind_band_at_the_left_edge_is_no_obstacle_a_dark_box_inside_is():
    """The floor read everywhere but the D415's invalid band (its ``f b / z`` leftmost
    columns, 9 at the bottom row, 1.72 m away) and a dark box (no reading) 2 m ahead: the range
    detector calls both non-road. The band, unread up to the image's edge, is the
    sensor's, not a thing seen: nothing is stored from it (placed at their rays' ground
    points, or at the floor reading beside them, its pixels drew a wall along the left
    edge of the view) and a point remembered there is not taken as seen again; the box,
    unread but enclosed by readings, is stored at its rays' ground points."""
    depth = band_depth()
    band = (depth == 0) & (plane_depth(0.0) > 0)
    assert band[-1].sum() == 9 and band[-1, :9].all()
    box = road_with_hole(2.0, 0.0) == 0
    depth[box] = 0.0
    road = (depth > 0).astype(np.uint8)
    blind = unread_edges(depth, road == 0, K.fx)
    assert blind[band].all()
    assert not blind[box].any() and not blind[depth > 0].any()
    memory = ObstacleMemory(GROUND, behind_m=0.0, stride=1, keep_m=3.0)
    memory.update(road, (0.0, 0.0, 0.0), depth=depth)
    assert len(memory.points) > 20
    assert np.abs(memory.points - (2.0, 0.0)).max() < 0.1  # the box alone
    box_points = memory.points.copy()
    # turned right until the box's right end lies at column 6, its left end out of view
    yaws = np.radians(np.linspace(-60.0, 0.0, 6001))
    along, across = robot_frame(box_points, np.column_stack([0 * yaws, 0 * yaws, yaws]))
    rows, cols = GROUND.ground_to_pixel(along, across)  # (yaws, points)
    at = int(np.argmin(np.abs(cols.max(axis=1) - 6.0)))
    ri, ci, view = rows[at].round().astype(int), cols[at].round().astype(int), cols[at] > -0.5
    assert 5 <= view.sum() < len(box_points) and band[ri[view], ci[view]].all()
    floor = band_depth()
    memory.update((floor > 0).astype(np.uint8), (0.0, 0.0, float(yaws[at])), t=5.0,
                  depth=floor)
    np.testing.assert_array_equal(memory.points, box_points)  # unseen: kept, nothing added
    memory.update(np.ones((H, W), np.uint8), (0.0, 0.0, 0.0), t=5.0, depth=plane_depth(0.0))
    assert len(memory.points) == 0  # seen as road at t = 5 s: forgotten
    none, nothing = np.zeros((4, 6), np.float32), np.ones((4, 6), bool)
    assert unread_edges(none, nothing, K.fx).all()  # no reading at all: nothing bounds it
    assert not unread_edges(none, ~nothing, K.fx).any()
    assert not unread_edges(np.ones((4, 6), np.float32), nothing, K.fx).any()
    road_between = nothing.copy()
    road_between[:, [1, 4]] = False  # unread road between the edges and the middle
    np.testing.assert_array_equal(unread_edges(none, road_between, K.fx)[0],
                                  [1, 0, 0, 0, 0, 1])


def test_a_thing_nearer_than_the_minimum_range_at_the_edge_is_no_blind_band():
    """A lamp post 0.3 m from the camera, nearer than a stereo camera's minimum range,
    reads nothing over the left 100 columns of the lower rows and the floor is read behind
    it: a band as wide as that would need a baseline of metres. Only the columns a 10 cm
    baseline's band could cover next to the floor's depth (plus 8) are taken for the band;
    the rest of the post stays an obstacle and is remembered."""
    depth = band_depth()
    post = np.zeros((H, W), bool)
    post[140:, :100] = True
    depth[post] = 0.0
    road = (depth > 0).astype(np.uint8)
    blind = unread_edges(depth, road == 0, K.fx)
    z = plane_depth(0.0)[:, 100]  # the floor read beside the post, rows 140 on
    with np.errstate(divide="ignore"):
        width = K.fx * 0.1 / z + 8.0  # the rule's bound, row by row
    cols = np.arange(W)[None, :]
    np.testing.assert_array_equal(blind[140:, :100], (cols < width[:, None])[140:, :100])
    assert blind[-1, :24].all() and not blind[-1, 24:].any()  # 262.5 * 0.1 / 1.72 + 8 = 23.3
    assert not blind[140:, :100].all() and blind[:140][band_depth()[:140] == 0].all()
    memory = ObstacleMemory(GROUND, behind_m=0.0, stride=1, keep_m=3.0)
    memory.update(road, (0.0, 0.0, 0.0), depth=depth)
    assert len(memory.points) > 100  # the post's columns beyond the band


def test_flat_non_road_beside_a_raised_pixel_stays_an_obstacle():
    """A 30 cm patch of non-road the depth shows flat but for a few pixels 5 cm up in its
    middle (an obstacle's top over the stereo noise of its low rim): within the window of
    those the patch is an obstacle, farther out flat."""
    road = road_with_hole(1.5, 0.0, half=0.15)
    rows, cols = np.mgrid[0:H, 0:W]
    gx, gy = GROUND.pixel_to_ground(rows, cols)
    top = (np.abs(gx - 1.5) < 0.01) & (np.abs(gy) < 0.01)
    depth = np.where(top, plane_depth(0.05), plane_depth(0.0)).astype(np.float32)
    counts = {}
    for window in (1, 9):
        memory = ObstacleMemory(GROUND, behind_m=0.0, stride=1, window_px=window)
        memory.update(road, (0.0, 0.0, 0.0), depth=depth)
        counts[window] = len(memory.points), len(memory.flat_points)
        d = np.hypot(memory.points[:, 0] - 1.5, memory.points[:, 1])
        assert d.max() < (0.08 if window == 1 else 0.15)
    assert counts[9][0] > 5 * counts[1][0] and counts[9][1] > 4 * counts[9][0]


def test_road_the_depth_shows_below_the_ground_is_a_drop():
    """All road to the segmenter, but right of y = -0.5 m the depth shows the car road 8 cm
    below the kerb (outdoor seed 1, which drove off the kerb into a building): those
    pixels are obstacles; 3 cm down (within the noise) they are not."""
    road = np.ones((H, W), np.uint8)
    rows, cols = np.mgrid[0:H, 0:W]
    _, gy = GROUND.pixel_to_ground(rows, cols)
    for z, dropped in ((-0.08, True), (-0.03, False)):
        memory = ObstacleMemory(GROUND, stride=2)
        memory.update(road, (0.0, 0.0, 0.0), depth=np.where(gy < -0.5, plane_depth(z),
                                                            plane_depth(0.0)))
        assert len(memory.flat_points) == 0
        if dropped:
            assert len(memory.points) > 100 and memory.points[:, 1].max() < -0.45
        else:
            assert len(memory.points) == 0
    with pytest.raises(InputError):
        ObstacleMemory(GROUND, drop_m=0.0)


def test_a_plan_into_what_the_memory_holds_gives_way_to_a_detour_towards_the_goal():
    """The kerb of outdoor seed 4: the segmenter calls the car road right of y = -1.5 m
    road, so every plan heads straight on, 40 deg right of the goal (+x), down the kerb.
    The memory holds the drop; its plan point closed off, the guard drives towards the
    goal's direction instead, and keeps to it while the plan still leads there, never
    touching the drop (the previous guard backed up and drove on in turn, on the spot)."""
    robot = Robot()
    driver = Driver(robot, 0.25, 1.45)
    memory = ObstacleMemory(GROUND, stride=1)
    cx, cy = np.meshgrid(np.arange(0.0, 8.0, 0.02), np.arange(-2.5, -1.5, 0.02))
    memory.points = np.column_stack([cx.ravel(), cy.ravel()])
    straight = reached([[1.45, 0.0], [2.0, 0.0], [3.0, 0.0]])
    state = np.array([1.0, -0.9, math.radians(-40.0)])
    for _ in range(40):
        v, w = driver.command(straight, heading=float(state[2]))
        safe = driver.guard(v, w, state, memory, straight)
        states = arc(state, *safe, sweep_times(*safe, 0.25))
        assert not memory.hits(states, robot.length_m, robot.width_m)
        state = states[-1]
    assert state[0] > 3.0 and abs(math.degrees(state[2])) < 30.0


def test_a_detour_turning_on_the_spot_keeps_turning_the_same_way():
    """Rows of points right across the front and the back, the plan's point straight
    beyond the front one: only turns on the spot are clear and both ways score alike;
    the way the detour last turned wins (two nearly equal turns otherwise alternate for
    ever, outdoor seed 17)."""
    memory = ObstacleMemory(GROUND, stride=1)
    memory.points = np.array([[x, y] for x in (0.45, -0.45) for y in np.linspace(-1, 1, 41)])
    straight = reached([[1.45, 0.0], [2.0, 0.0], [3.0, 0.0]])
    for spin in (1.0, -1.0):
        driver = Driver(Robot(), 0.25, 1.45)
        v, w = driver.command(straight)
        driver.detour_spin = spin
        gv, gw = driver.guard(v, w, np.zeros(3), memory, straight)
        assert gv == 0.0 and np.sign(gw) == spin and driver.detour_spin == spin


def test_a_remembered_face_blocks_the_volume_behind_it_so_a_detour_cannot_cut_in():
    """A box's front face 1.3 m ahead, 0.4 m wide: the memory blocks 0.3 m behind it along
    the rays, so a motion into the box's unseen side (beside and behind the face) hits;
    with ``behind_m=0`` only the face is remembered and the same motion passes."""
    road = road_with_hole(1.5, 0.0, half=0.2)
    depth = np.where(road == 0, face_depth(1.3), 0.0).astype(np.float32)
    faces = ObstacleMemory(GROUND, stride=1, behind_m=0.0)
    volume = ObstacleMemory(GROUND, stride=1)
    for m in (faces, volume):
        m.update(road, (0.0, 0.0, 0.0), depth=depth)
    np.testing.assert_allclose(faces.points[:, 0], 1.3, atol=1e-6)
    along = np.hypot(*volume.points.T)
    face_r = np.hypot(*faces.points.T)
    assert along.max() == pytest.approx(face_r.max() + 0.3, abs=0.02)
    assert len(volume.points) > 5 * len(faces.points)  # 15 cells deep, thinned
    # a 0.2 m wide footprint sliding in sideways 1.45 m ahead: behind the face, unseen
    states = np.array([[1.45, y, 0.0] for y in np.linspace(0.6, 0.0, 13)])
    assert volume.hits(states, 0.1, 0.2) and not faces.hits(states, 0.1, 0.2)
    # seen again as road, the volume goes like any point: only what lies in the blind
    # zone below the bottom row (the face itself, 1.3 m ahead, and the first cells) stays
    before = len(volume.points)
    volume.update(np.ones((H, W), np.uint8), (0.0, 0.0, 0.0), t=5.0)
    rows, _ = GROUND.ground_to_pixel(*volume.points.T)
    assert 0 < len(volume.points) < before and (rows > H - 0.5).all()
    with pytest.raises(InputError, match="behind_m >= 0"):
        ObstacleMemory(GROUND, behind_m=-0.1)


def test_after_eight_recovery_turns_in_a_row_the_guard_detours_towards_the_goal():
    """A robot whose every view is blocked (the image planner's ``blocked``) turns on the
    spot; from the 8th turn in a row the guard takes a detour towards the goal's
    direction instead, round the remembered wall, and holds it."""
    memory = ObstacleMemory(GROUND)
    ys = np.arange(-0.6, 0.3, 0.02)
    memory.points = np.column_stack([np.full(len(ys), 0.8), ys])  # a wall ahead, open left
    memory.seen_s = np.zeros(len(ys))
    driver = Driver(Robot(), 0.2, 1.5)
    blocked = Plan("blocked", None, np.zeros((0, 2)), None, 15.0, 0)
    state = (0.0, 0.0, 0.0)
    for turn in range(1, 9):
        v, w = driver.command(blocked, heading=0.0)
        assert (v, w) != (0.0, 0.0) and v == 0.0
        guarded = driver.guard(v, w, state, memory, blocked)
        if turn < 8:
            assert guarded == (v, w) and driver.detour_goal is None  # the recovery turn
    assert driver.spins == 8 and driver.detour_goal is not None  # a detour, held
    assert driver.detour_goal[0] == pytest.approx(2.0)  # 2 m towards the goal
    reached = Plan("reached", (10, 20), np.zeros((2, 2)), np.array([[0.5, 0.0], [1.0, 0.0]]),
                   0.0, 3)
    driver.command(reached, heading=0.0)
    assert driver.spins == 0


def test_a_detour_under_way_ends_only_when_the_plan_is_clear_for_longer():
    """Outdoor seed 23 (the oracle): the detour backs off a gap the
    plan heads into, the plan's command is clear again one step later over the guard's
    horizon, the robot drives back in, and the two alternate until the time-out. A
    detour under way therefore ends only when the plan's command is clear for
    ``DETOUR_RELEASE_S`` more; with no detour under way the guard's own horizon decides."""
    from smallobstacle.planning.control import DETOUR_RELEASE_S, GUARD_HORIZON_S

    robot = Robot()
    straight = reached([[1.45, 0.0], [2.0, 0.0], [3.0, 0.0]])
    # The footprint's front (0.25 m + the 3 cm margin) reaches 0.655 m over the step and
    # the guard's horizon at 0.5 m/s, and 0.655 + 0.5 DETOUR_RELEASE_S m over the longer one.
    reach = robot.length_m / 2 + 0.03 + robot.max_speed_mps * (0.25 + GUARD_HORIZON_S)
    for wall_x, ends in ((reach + 0.1, False), (reach + 0.5 * DETOUR_RELEASE_S + 0.05, True)):
        memory = ObstacleMemory(GROUND, stride=1)
        memory.points = np.array([[wall_x, y] for y in np.linspace(-1.0, 1.0, 101)])
        driver = Driver(robot, 0.25, 1.45)
        v, w = driver.command(straight)
        assert driver.guard(v, w, np.zeros(3), memory, straight) == (v, w)  # none under way
        driver.detour_goal = (2.0, 1.0)  # a detour under way, round the wall's end
        guarded = driver.guard(v, w, np.zeros(3), memory, straight)
        assert (guarded == (v, w)) == ends
        assert (driver.detour_goal is None) == ends


def test_a_robot_wedged_against_a_kerb_is_guarded_without_the_margin_until_it_moves():
    """Outdoor seed 20 (``ours``): beside a kerb that closes in ahead, within the 3 cm
    margin of it, every forward motion sweeps the grown footprint into the kerb, and the
    detour crept forward and backed up in turn until the time-out. After ``STUCK_S`` of
    guarded steps within ``STUCK_M`` of one place the footprint alone is checked, and
    the plan's straight command, which keeps 0.5-3.5 cm off the kerb, passes."""
    from smallobstacle.planning.control import STUCK_S

    robot = Robot()
    straight = reached([[1.45, 0.0], [2.0, 0.0], [3.0, 0.0]])
    memory = ObstacleMemory(GROUND, stride=1)
    x = np.linspace(-0.6, 1.0, 81)
    memory.points = np.column_stack([x, -0.285 + 0.03 * np.clip(x, 0.0, None)])  # 1 cm cells
    driver = Driver(robot, 0.25, 1.45)
    v, w = driver.command(straight)
    steps = round(STUCK_S / 0.25)
    for step in range(steps - 1):  # the robot has not moved: blocked by the margin alone
        assert driver.guard(v, w, np.zeros(3), memory, straight) != (v, w), step
    assert driver.guard(v, w, np.zeros(3), memory, straight) == (v, w)  # wedged: passes
    assert driver.guard(v, w, np.array([0.2, 0.0, 0.0]), memory, straight) != (v, w)  # moved
    driver.reset()
    assert driver.guard(v, w, np.zeros(3), memory, straight) != (v, w)  # a new episode


def box_view(x_m: float, half_width_m: float, height_m: float):
    """``(road, depth)`` of a box whose front face stands ``x_m`` ahead, ``2 half_width_m``
    wide and ``height_m`` high, on a floor the segmenter calls road (the face not)."""
    rows, cols = np.mgrid[0:H, 0:W]
    face = face_depth(x_m)
    _, y, z = GROUND.pixel_to_robot(rows, cols, face)
    box = (z >= 0.0) & (z <= height_m) & (np.abs(y) <= half_width_m) & (face > 0)
    return (~box).astype(np.uint8), np.where(box, face, plane_depth(0.0)).astype(np.float32)


def test_a_point_a_nearer_obstacle_hides_is_kept_until_seen_at_its_own_range():
    """A box remembered 2 m ahead, then a taller one 1.55 m ahead hides the ground under
    it (its pixels now read the nearer face, 27 cm up where the far box's foot was): the
    far box was not seen again and stays. Seen again at its own range it is renewed; the
    floor read at the expected range there forgets it, as before."""
    far_road, far_depth = box_view(2.0, 0.1, 0.3)
    near_road, near_depth = box_view(1.55, 0.3, 1.0)
    memory = ObstacleMemory(GROUND, stride=1, behind_m=0.0, keep_m=3.0)
    memory.update(far_road, (0.0, 0.0, 0.0), t=0.0, depth=far_depth)
    far = memory.points.copy()
    assert len(far) > 10
    np.testing.assert_allclose(far[:, 0], 2.0, atol=1e-6)
    memory.update(near_road, (0.0, 0.0, 0.0), t=5.0, depth=near_depth)  # hold_s long past
    hidden = memory.points[np.abs(memory.points[:, 0] - 2.0) < 1e-6]
    assert len(hidden) == len(far)  # hidden, not seen again: kept
    assert np.abs(memory.points[:, 0] - 1.55).min() < 1e-6  # and the near box is added
    memory.update(far_road, (0.0, 0.0, 0.0), t=6.5, depth=far_depth)  # near box gone
    np.testing.assert_array_equal(np.sort(memory.points, axis=0), np.sort(far, axis=0))
    assert (memory.seen_s == 6.5).all()  # seen again at its own range: replaced
    memory.update(np.ones((H, W), np.uint8), (0.0, 0.0, 0.0), t=8.0,
                  depth=plane_depth(0.0))  # the floor at the expected range: gone
    assert len(memory.points) == 0


def test_a_reading_below_the_floor_beyond_the_drop_range_is_not_remembered_as_a_drop():
    """One rule with the costmap cloud: a floor reading 10 % too long lies 12 cm below the
    ground, a drop up to ``drop_range_m`` (3 m) of depth, the sensor's noise beyond."""
    depth = plane_depth(0.0)
    noisy = (depth * 1.1).astype(np.float32)
    gated = ObstacleMemory(GROUND, stride=2, keep_m=8.0, behind_m=0.0)
    gated.update(np.ones((H, W), np.uint8), (0.0, 0.0, 0.0), depth=noisy)
    ungated = ObstacleMemory(GROUND, stride=2, keep_m=8.0, behind_m=0.0,
                             drop_range_m=np.inf)
    ungated.update(np.ones((H, W), np.uint8), (0.0, 0.0, 0.0), depth=noisy)
    rows = np.arange(0, H, 2)
    reading = noisy[rows, 0]
    assert (reading[reading > 0] > 3.0).sum() > 10  # rows with readings beyond 3 m
    assert len(gated.points) > 100
    assert len(ungated.points) > len(gated.points) + 100
    x_far = GROUND.pixel_to_robot(np.array([0]), np.array([W // 2]), np.array([3.0]))[0]
    assert gated.points[:, 0].max() <= float(x_far[0]) + 0.05
    with pytest.raises(InputError, match="drop_range_m > 0"):
        ObstacleMemory(GROUND, drop_range_m=0.0)


def test_the_wedged_test_counts_seconds_not_calls():
    """The kerb of outdoor seed 20 guarded at a camera's 30 Hz (and at 1 Hz) with a 0.25 s
    driver step: the margin goes after STUCK_S seconds of guarded steps (the last step's
    dt included: the steps from t - 4.75 s to t), not after STUCK_S / dt = 20 calls; a
    time stamp earlier than the last starts the history again."""
    from smallobstacle.planning.control import STUCK_S

    robot = Robot()
    straight = reached([[1.45, 0.0], [2.0, 0.0], [3.0, 0.0]])
    memory = ObstacleMemory(GROUND, stride=1)
    x = np.linspace(-0.6, 1.0, 81)
    memory.points = np.column_stack([x, -0.285 + 0.03 * np.clip(x, 0.0, None)])
    for hz in (30.0, 1.0):
        driver = Driver(robot, 0.25, 1.45)
        v, w = driver.command(straight)
        passed = [driver.guard(v, w, np.zeros(3), memory, straight, t=k / hz) == (v, w)
                  for k in range(int(STUCK_S * hz) + 2)]
        first = passed.index(True)
        assert first == math.ceil((STUCK_S - 0.25) * hz - 1e-9), hz
        assert not any(passed[:first]) and all(passed[first:])
        assert driver.guard(v, w, np.zeros(3), memory, straight, t=0.0) != (v, w)  # back


def test_a_wedged_robot_held_by_points_it_cannot_see_backs_up_until_they_are_in_view():
    """Shift world seed 13: a false detection remembered from afar, 0.05-0.35 m ahead of
    the robot's front, where the camera (here 1.2 m up, pitched 15 deg: the ground from
    1.45 m on) cannot see it again; the robot turned on the spot until the time-out. Once
    wedged (``STUCK_S`` of guarded steps in one place) with no forward motion clear, the
    guard backs up straight at ``GUARD_REVERSE_MPS`` until the points are in view (the
    next frame then shows them again or as road), 1.15 m here (the detour alone backs off
    until the plan is clear over its horizon, about 0.85 m, and drives back in), and not
    into a remembered obstacle behind it."""
    from smallobstacle.planning.control import GUARD_REVERSE_MPS, STUCK_S

    robot = Robot()
    straight = reached([[1.45, 0.0], [2.0, 0.0], [3.0, 0.0]])
    grid = np.mgrid[0.3:0.61:0.02, -0.2:0.21:0.02]  # 5 cm ahead of the front, 0.4 m wide
    bar = np.column_stack([grid[0].ravel(), grid[1].ravel()])
    for wall_behind in (False, True):
        memory = ObstacleMemory(GROUND, stride=1)
        memory.update(np.ones((H, W), np.uint8), (0.0, 0.0, 0.0))  # a frame: its size
        memory.points = bar.copy()
        if wall_behind:
            memory.points = np.concatenate([bar, bar * [-1.0, 1.0] + [0.03, 0.0]])  # 2 cm
        memory.seen_s = np.zeros(len(memory.points))
        assert not memory.in_view(bar, (0.0, 0.0, 0.0)).any()
        driver = Driver(robot, 0.25, 1.45)
        v, w = driver.command(straight)
        commands = [driver.guard(v, w, np.zeros(3), memory, straight)
                    for _ in range(round(STUCK_S / 0.25))]
        back = (-GUARD_REVERSE_MPS, 0.0)
        if wall_behind:  # 2 cm behind its back: no room
            assert commands[-1] != back and commands[-1][0] >= 0.0
            continue
        assert commands[-1] == back  # wedged: backs up to look
        x, path = 0.0, []
        while (command := driver.guard(v, w, np.array([x, 0.0, 0.0]), memory, straight)) == back:
            x -= GUARD_REVERSE_MPS * 0.25
            path.append(x)
        assert memory.in_view(bar, (x, 0.0, 0.0)).all()  # all of it in view: done
        assert not memory.in_view(bar, (x + 0.0375, 0.0, 0.0)).all()
        assert -1.2 < x < -1.1 and command == (v, w)  # 1.45 - 0.3: the plan is clear again
