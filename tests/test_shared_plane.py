"""One ground plane per frame (geometry/camera.py): the mounting estimate, the network's
HHA plane and 2 cm rule, the range detector and the fused segmenter share one fit per
frame, with the same outputs as each tracking its own; and the 2 cm rule runs only
against a tracked or given plane, never the assumed default."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from test_hha import HEIGHT_M, PITCH_DEG, H, K, W, render_floor_and_box
from tinyconfig import tiny_config

from smallobstacle import labels
from smallobstacle.frame import CameraIntrinsics, Frame
from smallobstacle.geometry.camera import STREAM_PLANE, CameraGeometry
from smallobstacle.geometry.hha import DEFAULT_MOUNTING
from smallobstacle.geometry.plane import GroundPlane, GroundPlaneTracker
from smallobstacle.segmenters.fused import FusedSegmenter
from smallobstacle.segmenters.network import NetworkSegmenter
from smallobstacle.segmenters.range import RangeSegmenter


def _frames(n: int = 4) -> list[Frame]:
    """A floor with a box, its depth with a little noise per frame (so each fit differs)."""
    depth, _, _ = render_floor_and_box()
    rng = np.random.default_rng(3)
    out = []
    for k in range(n):
        noisy = np.where(depth > 0, depth + rng.normal(0, 0.01, depth.shape), 0)
        out.append(Frame(np.full((H, W, 3), 100 + k, np.uint8), noisy.astype(np.float32), K,
                         name=str(k)))
    return out


@pytest.fixture
def fits(monkeypatch) -> list[int]:
    """Counts the plane fits (GroundPlaneTracker.update calls), every tracker together."""
    calls = []
    update = GroundPlaneTracker.update

    def counted(self, depth, intrinsics):
        calls.append(id(self))
        return update(self, depth, intrinsics)

    monkeypatch.setattr(GroundPlaneTracker, "update", counted)
    return calls


def _hha_network() -> NetworkSegmenter:
    cfg = tiny_config()
    cfg["model"].update(depth_encoding="hha", obstacle_min_height_m=0.02)
    return NetworkSegmenter(cfg)


def test_one_fit_per_frame_for_the_mounting_the_network_and_the_range_detector(fits):
    """With an unknown mounting, run's loop (CameraGeometry.mount, then the fused segmenter:
    the network's HHA plane and 2 cm rule, the range detector) fits once per frame (it
    fitted three times); each output equals that of its part run alone on its own
    tracker: the plans cannot change."""
    import torch

    torch.manual_seed(0)
    network = _hha_network()
    alone_net = copy.deepcopy(network)
    geometry, fused = CameraGeometry(), FusedSegmenter(network, RangeSegmenter())
    alone_geometry, alone_range = CameraGeometry(), RangeSegmenter()
    for frame, plain, alone in zip(_frames(), _frames(), _frames(), strict=True):
        shared = fused.step(geometry.mount(frame))
        assert len(fits) == 1 and frame.extras["mounting"] == "estimated"
        fits.clear()
        net, ranged = alone_net.step(plain), alone_range.step(plain)  # their own trackers
        alone_geometry.mount(alone)
        assert len(fits) == 3 and alone.extras["mounting"] == "estimated"
        fits.clear()
        assert (frame.camera_height_m, frame.camera_pitch_deg) == (
            alone.camera_height_m, alone.camera_pitch_deg)
        assert frame.extras["ground_plane"] == alone.extras["ground_plane"]
        np.testing.assert_array_equal(fused.geometric.plane.normal, alone_range.plane.normal)
        assert fused.geometric.plane.offset == alone_range.plane.offset
        assert shared.plane_source == net.plane_source == "tracked"
        expected = net.stage2.copy()
        added = fused.confident(plain) & (net.road != 0)
        expected[added] = labels.OBSTACLE
        np.testing.assert_array_equal(shared.stage2, expected)
        np.testing.assert_array_equal(shared.road, np.where(added, 0, net.road))
        np.testing.assert_array_equal(ranged.road, fused.geometric.road(plain,
                                                                        fused.geometric.plane))
    assert frame.camera_height_m == pytest.approx(HEIGHT_M, abs=0.02)
    assert frame.camera_pitch_deg == pytest.approx(PITCH_DEG, abs=0.5)


def test_the_fused_segmenter_alone_fits_once_and_leaves_the_callers_frame_as_it_was(fits):
    """Without a stream plane on the frame (eval's loop), the fused segmenter fits once per
    frame with the range detector's tracker for both parts (it fitted twice), on a copy:
    the caller's frame gets no plane."""
    fused = FusedSegmenter(_hha_network(), RangeSegmenter())
    for frame in _frames(2):
        seg = fused.step(frame)
        assert fits == [id(fused.geometric.tracker)] and STREAM_PLANE not in frame.extras
        assert seg.road.shape == (H, W)
        fits.clear()


def test_a_known_mounting_fits_nothing_until_a_segmenter_asks(fits):
    """A source's mounting: mount fits no plane, the segmenter's request fits it (once)
    with the stream's tracker; a segmenter whose frame has no stream plane tracks its
    own."""
    geometry, ranged = CameraGeometry(), RangeSegmenter()
    frame = _frames(1)[0]
    frame.camera_height_m, frame.camera_pitch_deg = HEIGHT_M, PITCH_DEG
    geometry.mount(frame)
    assert fits == [] and frame.extras["mounting"] == "source"
    assert "ground_plane" not in frame.extras
    ranged.step(frame)
    ranged.step(frame)  # the same frame again: its plane was fitted already
    assert fits == [id(geometry.tracker)]
    ranged.step(_frames(1)[0])
    assert fits == [id(geometry.tracker), id(ranged.tracker)]


def _floor_depth(rows: slice, cols: slice, size=(48, 64)) -> tuple[np.ndarray,
                                                                   CameraIntrinsics]:
    """``(h, w)`` depth with readings only at ``rows, cols``: the floor seen from the
    default HHA mounting (too few readings for a plane to be found), and the intrinsics."""
    h, w = size
    k = CameraIntrinsics.default(w, h)
    n = GroundPlane.from_mounting(*DEFAULT_MOUNTING).normal
    v, u = np.mgrid[0:h, 0:w]
    along = n[0] * (u - k.cx) / k.fx + n[1] * (v - k.cy) / k.fy + n[2]
    depth = np.zeros((h, w), np.float32)
    depth[rows, cols] = (-DEFAULT_MOUNTING[0] / along[rows, cols]).astype(np.float32)
    return depth, k


def test_the_2cm_rule_leaves_obstacles_alone_on_the_assumed_default_plane():
    """No plane found and no mounting known: HHA falls back to ``model.hha_mounting``, but
    the 2 cm rule does not erase the obstacles lying on that assumed plane (it did); given
    the same plane as the frame's mounting, it makes them road."""
    cfg = tiny_config()
    cfg["model"].update(stages=1, obstacle_min_height_m=0.02)
    hole = (slice(36, 40), slice(30, 34))  # 16 readings: too few for a plane
    depth, k = _floor_depth(*hole)
    results = {}
    for mounting in ((None, None), DEFAULT_MOUNTING):
        seg = NetworkSegmenter(cfg)
        road_id = int(seg.net.road_class_ids[0])
        h, w = seg.size
        logits = np.zeros((1, seg.net.stage1.num_classes, h, w), np.float32)
        logits[0, road_id, h // 2:] = 2.0  # road on the lower half...
        logits[0, road_id, hole[0], hole[1]] = -1.0  # ...with a hole: an obstacle
        seg.backend.decode = lambda features, skips, lg=logits: lg
        frame = Frame(np.full((h, w, 3), 128, np.uint8), depth, k,
                      camera_height_m=mounting[0], camera_pitch_deg=mounting[1])
        results[mounting[0]] = seg.step(frame)
    assumed, given = results[None], results[DEFAULT_MOUNTING[0]]
    assert assumed.plane_source == "default" and given.plane_source == "mounting"
    assert (assumed.stage2[hole] == labels.OBSTACLE).all()
    assert (given.stage2[hole] == labels.ROAD).all()
