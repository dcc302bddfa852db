import numpy as np
import pytest
import torch

from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.models.preprocess import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    labels_to_tensor,
    labels_to_tensor_batch,
    to_tensors,
    to_tensors_batch,
)


def rgbd(h=4, w=6):
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[0, 0] = (255, 0, 128)
    depth = np.full((h, w), 5.0, np.float32)
    depth[0, 1] = np.nan  # no reading
    depth[0, 2] = 0.0     # no reading
    depth[0, 3] = 15.0    # beyond max_depth
    return rgb, depth


def test_rgb_is_imagenet_normalised_and_depth_is_metres_over_max_depth():
    rgb, depth = rgbd()
    r, d = to_tensors((rgb, depth), max_depth=10.0)
    assert r.shape == (1, 3, 4, 6) and r.dtype == torch.float32
    assert d.shape == (1, 1, 4, 6) and d.dtype == torch.float32
    expected = (np.array([1.0, 0.0, 128 / 255], np.float32) - IMAGENET_MEAN) / IMAGENET_STD
    np.testing.assert_allclose(r[0, :, 0, 0].numpy(), expected, rtol=1e-6)
    np.testing.assert_allclose(r[0, :, 1, 1].numpy(), -IMAGENET_MEAN / IMAGENET_STD, rtol=1e-6)
    assert d[0, 0, 0, :5].tolist() == [0.5, 0.0, 0.0, 1.0, 0.5]


def test_image_tensor_gives_the_normalising_arithmetic_s_very_numbers_for_every_byte():
    from smallobstacle.models.preprocess import image_tensor

    rng = np.random.default_rng(3)
    every_byte = np.arange(256, dtype=np.uint8).reshape(16, 16, 1)
    images = [np.concatenate([every_byte, every_byte[::-1], every_byte.transpose(1, 0, 2)], axis=2),
              rng.integers(0, 256, (30, 50, 3), dtype=np.uint8)[::2, 7:40]]  # a strided view
    for image in images:
        x = (image.astype(np.float32) * np.float32(1 / 255) - IMAGENET_MEAN) / IMAGENET_STD
        tensor = image_tensor(image)
        assert tensor.shape == (1, 3, *image.shape[:2]) and tensor.dtype == torch.float32
        assert tensor.is_contiguous()
        np.testing.assert_array_equal(tensor[0].numpy(), x.transpose(2, 0, 1))


def test_frame_and_pair_give_the_same_tensors():
    rgb, depth = rgbd()
    frame = Frame(rgb, depth, CameraIntrinsics.default(6, 4))
    for a, b in zip(to_tensors(frame, (8, 12)), to_tensors((rgb, depth), (8, 12)), strict=True):
        torch.testing.assert_close(a, b)


def test_resize_is_linear_for_rgb_and_nearest_for_depth():
    rgb = np.zeros((2, 2, 3), np.uint8)
    rgb[:, 1] = 200
    depth = np.array([[1.0, 3.0], [np.nan, 7.0]], np.float32)
    r, d = to_tensors((rgb, depth), size=(4, 8), max_depth=10.0)
    assert r.shape == (1, 3, 4, 8) and d.shape == (1, 1, 4, 8)
    assert sorted(set(np.round(d.numpy().ravel(), 6))) == [0.0, 0.1, 0.3, 0.7]
    assert d[0, 0, 3, 0] == 0.0 and d[0, 0, 0, 7] == pytest.approx(0.3)
    red = r[0, 0, 0].numpy() * IMAGENET_STD[0] + IMAGENET_MEAN[0]
    assert len(set(np.round(red * 255).astype(int))) > 2  # blended, not nearest


def test_labels_resize_nearest_to_int64():
    label = np.array([[0, 1], [255, 5]], np.uint8)
    t = labels_to_tensor(label, size=(4, 4))
    assert t.dtype == torch.int64 and t.shape == (1, 4, 4)
    assert t[0].tolist() == [[0, 0, 1, 1], [0, 0, 1, 1], [255, 255, 5, 5], [255, 255, 5, 5]]
    assert labels_to_tensor(label.astype(np.int64))[0].tolist() == [[0, 1], [255, 5]]


def test_batch_variants_stack_frames():
    rgb, depth = rgbd()
    r, d = to_tensors_batch([(rgb, depth), (rgb[:2, :3], depth[:2, :3])], size=(8, 16))
    assert r.shape == (2, 3, 8, 16) and d.shape == (2, 1, 8, 16)
    lab = labels_to_tensor_batch([np.zeros((4, 6), np.uint8), np.ones((2, 3), np.uint8)], (4, 6))
    assert lab.shape == (2, 4, 6) and lab[1].unique().tolist() == [1]
    with pytest.raises(InputError, match="differ in size"):
        to_tensors_batch([(rgb, depth), (rgb[:2, :3], depth[:2, :3])])


@pytest.mark.parametrize(("rgb", "depth", "message"), [
    (np.zeros((4, 6, 3), np.uint8), np.ones((4, 5), np.float32), "differ in size"),
    (np.zeros((4, 6, 4), np.uint8), np.ones((4, 6), np.float32), "expected shape"),
    (np.zeros((4, 6), np.uint8), np.ones((4, 6), np.float32), "expected shape"),
    (np.zeros((4, 6, 3), np.float32), np.ones((4, 6), np.float32), "uint8"),
    (np.zeros((4, 6, 3), np.uint8), np.full((4, 6), np.inf, np.float32), "infinite"),
    (np.zeros((4, 6, 3), np.uint8), np.full((4, 6), -1.0, np.float32), "negative"),
    (np.zeros((4, 6, 3), np.uint8), np.ones((4, 6), np.uint16), "float metres"),
    (np.zeros((4, 6, 3), np.uint8), np.ones((4, 6, 2), np.float32), "expected shape"),
])
def test_bad_inputs_are_input_errors_before_tensor_work(rgb, depth, message):
    with pytest.raises(InputError, match=message):
        to_tensors((rgb, depth))


def test_bad_arguments_are_input_errors():
    rgb, depth = rgbd()
    with pytest.raises(InputError, match="Frame or an"):
        to_tensors(rgb)
    with pytest.raises(InputError, match="size"):
        to_tensors((rgb, depth), size=(0, 4))
    with pytest.raises(InputError, match="max_depth"):
        to_tensors((rgb, depth), max_depth=0)
    with pytest.raises(InputError, match="integer"):
        labels_to_tensor(np.zeros((2, 2), np.float32))
    with pytest.raises(InputError, match="label"):
        labels_to_tensor(np.zeros((2, 2, 3), np.uint8))
