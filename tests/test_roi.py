import numpy as np

from smallobstacle.roi import road_roi


def test_roi_fills_holes_and_encloses_an_obstacle_cut_by_the_bottom_border():
    road = np.zeros((10, 12), np.uint8)
    road[2:, 1:11] = 1
    road[4:6, 4:6] = 0          # a hole: obstacle inside the road
    road[7:, 8:10] = 0          # an obstacle standing on the bottom border
    roi = road_roi(road)
    expected = np.zeros((10, 12), np.uint8)
    expected[2:, 1:11] = 1
    assert (roi == expected).all()


def test_roi_keeps_the_far_part_of_a_road_cut_in_two_and_is_empty_without_road():
    road = np.zeros((9, 9), np.uint8)
    road[0:3, 2:7] = 1          # far part, not touching the near part
    road[6:, 2:7] = 1
    roi = road_roi(road)
    assert roi[0:3, 2:7].all() and roi[6:, 2:7].all() and roi[3:6].sum() == 0
    assert road_roi(np.zeros((5, 5), np.uint8)).sum() == 0
