"""Ground-truth walking routes: five annotators on the true obstacle map and their mean."""

from __future__ import annotations

import numpy as np

from smallobstacle.planning.destination import local_destination
from smallobstacle.sim.routes import majority_mean, resample, walking_route

H, W = 120, 160


def _corridor() -> np.ndarray:
    """Road corridor with walls ("others") left, right and far, and two obstacles."""
    label = np.zeros((H, W), np.uint8)
    label[:20] = 2
    label[:, :20] = 2
    label[:, 140:] = 2
    label[70:85, 70:95] = 1
    label[40:50, 100:112] = 1
    return label


def _dense_pixels(route: np.ndarray) -> np.ndarray:
    rc = np.rint(resample(route, 2000)).astype(int)
    return rc


def test_every_annotator_avoids_obstacles_and_spans_robot_to_destination():
    label = _corridor()
    dest = local_destination((label == 0).view(np.uint8), 1 / 24, rule="reachable")
    result = walking_route(label, seed=3, n_points=32)
    assert result is not None and len(result["annotators"]) == 5
    for route in result["annotators"]:
        route = np.asarray(route)
        assert route.shape == (32, 2)
        assert route[0].tolist() == [H - 1, W // 2]
        assert route[-1].tolist() == list(dest)
        rc = _dense_pixels(route)
        assert (label[rc[:, 0], rc[:, 1]] == 0).all()  # on road along the whole polyline
    mean = np.asarray(result["mean"])
    rc = _dense_pixels(mean)
    assert (label[rc[:, 0], rc[:, 1]] == 0).all()


def test_annotators_differ_and_clearance_preference_keeps_wider_margins():
    label = _corridor()
    routes = [np.asarray(r) for r in walking_route(label, seed=1)["annotators"]]
    assert len({tuple(map(tuple, r)) for r in routes}) == 5
    import cv2
    clearance = cv2.distanceTransform((label == 0).view(np.uint8), cv2.DIST_L2, 5)
    # the margin at the closest approach (middle of the route, away from both ends)
    margins = [clearance[tuple(np.rint(r[4:-4]).astype(int).T)].min() for r in routes]
    assert margins[-1] > margins[0]


def test_mean_is_the_pointwise_mean_of_the_five_in_open_space():
    label = np.zeros((H, W), np.uint8)
    label[:10] = 2
    result = walking_route(label, seed=0, n_points=16)
    routes = np.asarray(result["annotators"])
    np.testing.assert_allclose(result["mean"], routes.mean(axis=0), atol=0.011)
    assert result["mean"][0] == [H - 1, W // 2]
    assert result["mean"][-1] == [10, (W - 1) // 2]  # centre of the full-width row 10


def test_same_seed_same_routes_other_seed_other_routes():
    label = _corridor()
    assert walking_route(label, seed=5) == walking_route(label, seed=5)
    assert walking_route(label, seed=5) != walking_route(label, seed=6)


def test_no_destination_means_no_route():
    label = np.full((H, W), 2, np.uint8)  # no road at all
    assert walking_route(label) is None
    label = np.zeros((H, W), np.uint8)
    label[:, W // 2 - 1:W // 2 + 2] = 2  # the bottom row is too narrow around the robot ...
    label[H - 1, :] = 2
    assert walking_route(label) is None


def test_unreachable_given_destination_means_no_route():
    label = np.zeros((H, W), np.uint8)
    label[50, :] = 2  # a wall across the image
    assert walking_route(label, destination=(10, 80)) is None


def test_majority_mean_drops_the_minority_side():
    road = np.ones((50, 50), np.uint8)
    road[20:30, 14:36] = 0
    left = np.stack([np.linspace(49, 0, 11), [25, 20, 15, 8, 8, 8, 8, 15, 20, 25, 25]], 1)
    right = left.copy()
    right[:, 1] = 50 - left[:, 1]
    mean = majority_mean([left, left + [0, -1], left + [0, -2], right, right], road)
    np.testing.assert_allclose(mean, left + [0, -1])
    assert resample(np.array([[0.0, 0.0], [10.0, 0.0]]), 3).tolist() == [[0, 0], [5, 0],
                                                                         [10, 0]]
