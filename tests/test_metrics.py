import numpy as np
import pytest
from scipy.spatial.distance import directed_hausdorff

from smallobstacle.evaluation.metrics import (
    ConfusionMatrix,
    ObstacleScore,
    hausdorff_m,
    instance_scores,
    obstacle_instances,
    polyline_touches,
    resample_polyline,
    temporal_consistency,
    warp_labels,
)
from smallobstacle.frame import InputError
from smallobstacle.labels import IGNORE, OBSTACLE, OTHERS, ROAD

# ------------------------------------------------------------------------------ mIoU


def test_confusion_matrix_known_counts_iou_miou_and_ignore():
    gt = np.array([[0, 0, 1, 1, 2, IGNORE]])
    pred = np.array([[0, 1, 1, 1, 0, 2]])
    cm = ConfusionMatrix(4).update(pred, gt)
    assert cm.matrix.tolist() == [[1, 1, 0, 0], [0, 2, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0]]
    iou = cm.iou()
    np.testing.assert_allclose(iou[:3], [1 / 3, 2 / 3, 0.0])
    assert np.isnan(iou[3])                      # absent from both
    assert cm.miou() == pytest.approx(1 / 3)
    assert cm.pixel_accuracy() == pytest.approx(3 / 5)


def test_confusion_matrices_merge_by_addition():
    a = ConfusionMatrix(3).update(np.array([0, 1]), np.array([0, 2]))
    b = ConfusionMatrix(3).update(np.array([2, 2]), np.array([2, 2]))
    merged = a + b
    assert merged.matrix[2, 2] == 2 and merged.matrix[2, 1] == 1 and merged.matrix.sum() == 4
    assert a.matrix.sum() == 2                   # operands unchanged


def test_confusion_matrix_rejects_out_of_range_prediction_and_shape_mismatch():
    with pytest.raises(InputError, match="outside"):
        ConfusionMatrix(3).update(np.array([3]), np.array([0]))
    with pytest.raises(InputError, match="shape"):
        ConfusionMatrix(3).update(np.zeros((2, 2), int), np.zeros((2, 3), int))


# ---------------------------------------------------------------------- ODR and NOFP


def _canvas():
    return np.zeros((40, 60), np.uint8)


def _gt_block():
    """GT: one 10x10 obstacle at rows 0..9, cols 0..9 (100 px)."""
    label = np.full((40, 60), ROAD, np.uint8)
    label[0:10, 0:10] = OBSTACLE
    return obstacle_instances(label)


def test_obstacle_instances_are_8_connected_components_of_obstacle_label():
    label = np.full((6, 6), ROAD, np.uint8)
    label[0, 0] = label[1, 1] = OBSTACLE         # diagonal neighbours: one instance
    label[4:6, 4:6] = OBSTACLE
    label[0, 5] = OTHERS                         # not an obstacle
    ids, n = obstacle_instances(label)
    assert n == 2 and ids.dtype == np.int32
    assert ids[0, 0] == ids[1, 1] != ids[5, 5] and ids[0, 5] == 0


def test_obstacle_instances_from_given_map_are_renumbered():
    inst = np.zeros((4, 4), np.uint16)
    inst[0, 0], inst[3, 3], inst[0, 3] = 7, 300, 7
    ids, n = obstacle_instances(None, inst)
    assert n == 2
    assert ids[0, 0] == ids[0, 3] == 1 and ids[3, 3] == 2 and ids[1, 1] == 0


def test_exactly_half_overlap_is_not_a_success_nor_a_false_prediction():
    gt, n = _gt_block()
    pred = _canvas()
    pred[0:10, 5:15] = 1                         # 100 px, 50 on GT
    s = instance_scores(pred, gt)
    assert (s["TI"], s["SPI"], s["FPI"], s["n_pred"]) == (1, 0, 0, 1)


def test_51_percent_overlap_is_a_success():
    gt, _ = _gt_block()
    pred = _canvas()
    pred[0:10, 5:15] = 1
    pred[9, 14] = 0                              # one pixel off GT removed ...
    pred[9, 4] = 1                               # ... one on GT added: 51 of 100
    s = instance_scores(pred, gt)
    assert (s["TI"], s["SPI"], s["FPI"]) == (1, 1, 0)
    assert s["detected"].tolist() == [True] and s["gt_area"].tolist() == [100]


def test_zero_overlap_is_a_false_prediction_and_partial_overlap_is_neither():
    gt, _ = _gt_block()
    pred = _canvas()
    pred[30:33, 40:43] = 1                       # nowhere near GT: false prediction
    pred[0:10, 7:17] = 1                         # 30 of 100 on GT: neither
    s = instance_scores(pred, gt)
    assert (s["TI"], s["SPI"], s["FPI"], s["n_pred"]) == (1, 0, 1, 2)


def test_several_predictions_on_one_obstacle_count_once_so_odr_stays_at_most_one():
    gt, _ = _gt_block()
    pred = _canvas()
    pred[0:3, 0:3] = 1
    pred[6:9, 6:9] = 1
    s = instance_scores(pred, gt)
    assert (s["TI"], s["SPI"], s["n_pred"]) == (1, 1, 2)


def test_one_blob_split_evenly_over_two_touching_obstacles_detects_neither():
    inst = np.zeros((10, 20), np.uint16)
    inst[0:10, 0:10], inst[0:10, 10:20] = 1, 2   # touching: only an instance map separates
    ids, n = obstacle_instances(None, inst)
    pred = np.zeros((10, 20), bool)
    pred[0:4, 5:15] = True                       # 20 px on each
    s = instance_scores(pred, ids)
    assert (s["TI"], s["SPI"], s["FPI"]) == (2, 0, 0)
    pred[0:4, 5:16] = True                       # 24 of 44 on instance 2: strict majority
    assert instance_scores(pred, ids)["detected"].tolist() == [False, True]


def test_ignored_pixels_count_for_nothing():
    gt, _ = _gt_block()
    pred = _canvas()
    pred[0:10, 5:15] = 1                         # 50 %: not a success ...
    ignore = np.zeros(pred.shape, bool)
    ignore[0:10, 14] = True                      # ... but with 10 off-GT pixels ignored, 50/90
    assert instance_scores(pred, gt, ignore)["SPI"] == 1
    pred2 = _canvas()
    pred2[30:33, 40:43] = 1
    ignore2 = pred2.astype(bool)                 # a prediction wholly in ignore
    s = instance_scores(pred2, gt, ignore2)
    assert (s["FPI"], s["n_pred"]) == (0, 0)


def test_obstacle_score_accumulates_odr_nofp_and_size_bins():
    score = ObstacleScore()
    # Frame 1: a 100-px obstacle detected, a 4-px obstacle missed, one false prediction.
    label = np.full((40, 60), ROAD, np.uint8)
    label[0:10, 0:10] = OBSTACLE
    label[20:22, 50:52] = OBSTACLE
    gt, n = obstacle_instances(label)
    pred = _canvas()
    pred[2:8, 2:8] = 1
    pred[35:38, 30:33] = 1
    score.update(pred, gt)
    # Frame 2: no obstacle, nothing predicted.
    score.update(_canvas(), obstacle_instances(np.zeros((40, 60), np.uint8))[0])
    assert (score.TI, score.SPI, score.FPI, score.TF) == (2, 1, 1, 2)
    assert score.odr() == pytest.approx(0.5)     # Eq. 16
    assert score.nofp() == pytest.approx(0.5)    # Eq. 17
    bins = score.odr_by_size()
    assert [(b["lo"], b["hi"], b["TI"], b["SPI"]) for b in bins] == [
        (0, 100, 1, 0), (100, 400, 1, 1), (400, 1600, 0, 0), (1600, np.inf, 0, 0)]
    assert np.isnan(bins[2]["ODR"])
    both = score + score
    assert (both.TI, both.SPI, both.TF) == (4, 2, 4) and both.bin_total.tolist() == [2, 2, 0, 0]
    assert score.summary()["ODR"] == pytest.approx(0.5)


def test_obstacle_score_bins_by_physical_size_when_given():
    score = ObstacleScore(unit="m")
    gt, _ = _gt_block()
    pred = _canvas()
    pred[0:10, 0:10] = 1
    score.update(pred, gt, sizes_m=[0.07])
    assert [b["SPI"] for b in score.odr_by_size()] == [0, 1, 0, 0]
    with pytest.raises(InputError, match="sizes_m"):
        score.update(pred, gt)


# ------------------------------------------------------------------------- Hausdorff


def test_resampled_polyline_keeps_vertices_and_gaps_at_most_spacing():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.35]])
    dense = resample_polyline(path, 0.1)
    gaps = np.hypot(*np.diff(dense, axis=0).T)
    assert gaps.max() <= 0.1 + 1e-12
    assert len(dense) == 10 + 4 + 1
    for v in path:
        assert np.isclose(dense, v).all(1).any()


def test_hausdorff_between_curves_not_vertices_hand_computed():
    straight = np.array([[0.0, 0.0], [4.0, 0.0]])
    bent = np.array([[0.0, 0.0], [2.0, 0.5], [4.0, 0.0]])
    # Vertices alone would give |(2, 0.5) - (0, 0)| = 2.06 m; the curves are 0.5 m apart.
    assert hausdorff_m(straight, bent) == pytest.approx(0.5, abs=1e-9)
    parallel = straight + [0.0, 0.3]
    assert hausdorff_m(straight, parallel) == pytest.approx(0.3, abs=1e-9)
    assert hausdorff_m(straight, straight[:1]) == pytest.approx(4.0)


def test_hausdorff_matches_scipy_directed_hausdorff_on_resampled_paths():
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = np.cumsum(rng.normal(0, 0.3, (6, 2)), axis=0)
        b = np.cumsum(rng.normal(0, 0.3, (4, 2)), axis=0)
        da, db = resample_polyline(a, 0.01), resample_polyline(b, 0.01)
        expected = max(directed_hausdorff(da, db)[0], directed_hausdorff(db, da)[0])
        assert hausdorff_m(a, b) == pytest.approx(expected, rel=1e-12)
        assert hausdorff_m(a, b) == pytest.approx(hausdorff_m(b, a), rel=1e-12)


def test_polyline_touches_every_pixel_along_a_segment_not_only_its_vertices():
    mask = np.zeros((20, 100), bool)
    mask[5, 50] = True
    assert polyline_touches(mask, np.array([[5.0, 0.0], [5.0, 99.0]]))  # one long segment
    assert polyline_touches(mask, np.array([[0.0, 45.0], [10.0, 55.0]]))  # the diagonal
    assert not polyline_touches(mask, np.array([[6.0, 0.0], [6.0, 99.0]]))  # a row below
    assert not polyline_touches(mask, np.array([[0.0, 44.0], [10.0, 54.0]]))  # beside it
    assert polyline_touches(mask, np.array([[5.2, 49.7]]))  # one point: its own pixel
    assert not polyline_touches(mask, np.zeros((0, 2)))
    assert polyline_touches(mask, np.array([[5.0, 50.0], [-3.0, 50.0]]))  # clipped, no error


def test_hausdorff_rejects_bad_paths():
    with pytest.raises(InputError, match="path_a"):
        hausdorff_m(np.zeros((0, 2)), np.zeros((2, 2)))
    with pytest.raises(InputError, match="non-finite"):
        hausdorff_m(np.array([[0.0, np.nan]]), np.zeros((2, 2)))


# --------------------------------------------------------------- temporal consistency


def _square(col0):
    m = np.zeros((40, 40), np.uint8)
    m[10:30, col0:col0 + 20] = 1
    return m


def test_identical_predictions_with_zero_flow_are_fully_consistent():
    pred = _square(10)
    assert temporal_consistency(pred, pred, np.zeros((40, 40, 2), np.float32)) == 1.0


def test_shifted_prediction_is_consistent_with_matching_flow_not_with_zero_flow():
    prev, cur = _square(10), _square(13)         # the scene moved 3 px right
    flow = np.zeros((40, 40, 2), np.float32)
    flow[..., 0] = -3.0                          # current (x, y) was previous (x - 3, y)
    assert temporal_consistency(prev, cur, flow) == pytest.approx(1.0)
    _, inside = warp_labels(prev, flow)
    assert not inside[:, :3].any() and inside[:, 3:].all()  # mapped outside: excluded
    still = temporal_consistency(prev, cur, np.zeros_like(flow))
    # obstacle-class IoU 20*17 / (20*23); background (1600-460) / (1600-340)
    assert still == pytest.approx((340 / 460 + 1140 / 1260) / 2)
    assert temporal_consistency(prev, cur, np.zeros_like(flow), class_id=1) == pytest.approx(
        340 / 460)


def test_temporal_consistency_respects_valid_mask_and_rejects_bad_flow():
    prev, cur = _square(10), _square(13)
    valid = np.zeros((40, 40), bool)
    valid[:, 33:] = True                         # only pixels where both are background
    assert temporal_consistency(prev, cur, np.zeros((40, 40, 2)), valid=valid) == 1.0
    with pytest.raises(InputError, match="flow"):
        temporal_consistency(prev, cur, np.zeros((40, 40)))
