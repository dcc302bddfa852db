from dataclasses import dataclass, field

import cv2
import imageio_ffmpeg
import numpy as np
import pytest

from smallobstacle.frame import InputError
from smallobstacle.viz import (
    BLUE,
    GREEN,
    PINK,
    RED,
    STAGE2_PALETTE,
    VideoWriter,
    colorize,
    draw_overlay,
    obstacle_boxes,
    panel,
    road_mask_image,
    save_png,
    status_text,
)


@dataclass
class FakePlan:  # duck-typed like planning.apf.Plan
    status: str = "reached"
    destination: tuple | None = (30, 60)
    path_px: np.ndarray = field(default_factory=lambda: np.array(
        [[95.0 - 8 * i, 30.0] for i in range(8)]))
    rotate_deg: float = 0.0


def _scene():
    """100x120 grey image; road rows 20..99, cols 10..109, with one hole (obstacle)."""
    rgb = np.full((100, 120, 3), 128, np.uint8)
    road = np.zeros((100, 120), np.uint8)
    road[20:100, 10:110] = 1
    road[50:60, 50:65] = 0
    return rgb, road


def _is(image, row, col, colour):
    return tuple(int(v) for v in image[row, col]) == colour


def test_obstacle_boxes_are_holes_inside_the_road_contour_only():
    _, road = _scene()
    assert obstacle_boxes(road).tolist() == [[50, 50, 15, 10]]  # the area outside: no box


def test_obstacle_boxes_from_an_instance_map():
    _, road = _scene()
    inst = np.zeros(road.shape, np.uint16)
    inst[5:8, 3:4] = 9
    inst[70:72, 80:90] = 2
    assert obstacle_boxes(road, inst).tolist() == [[80, 70, 10, 2], [3, 5, 1, 3]]


def test_overlay_colours_contour_box_destination_and_path():
    rgb, road = _scene()
    out = draw_overlay(rgb, road, FakePlan())
    assert out.shape == rgb.shape and out.dtype == np.uint8
    assert _is(out, 20, 100, GREEN)              # top edge of the road
    assert _is(out, 80, 10, GREEN)               # left edge
    assert _is(out, 50, 57, RED) and _is(out, 55, 64, RED)  # box top and right sides
    assert _is(out, 53, 53, (128, 128, 128))     # box inside untouched
    assert _is(out, 30, 60, PINK)                # destination centre
    assert _is(out, 87, 33, BLUE)                # first step's circle, radius 3
    assert _is(out, 95, 33, (128, 128, 128))     # the robot's own position is not drawn
    assert _is(out, 40, 40, (128, 128, 128))     # plain road untouched
    assert (rgb == 128).all()                    # input not modified


def test_first_five_path_circles_are_thick_and_the_rest_thin():
    rgb = np.full((200, 200, 3), 128, np.uint8)
    road = np.ones((200, 200), np.uint8)
    path = np.array([[180.0 - 20 * i, 100.0] for i in range(8)])
    out = draw_overlay(rgb, road, FakePlan(destination=None, path_px=path))
    blue = (out == BLUE).all(axis=2)

    def ring(i):
        r = int(path[i, 0])
        return int(blue[r - 9:r + 10, 91:110].sum())

    thick, thin = [ring(i) for i in range(1, 6)], [ring(i) for i in range(6, 8)]
    assert ring(0) == 0                          # the start is the robot, not a step
    assert len(set(thick)) == 1 and len(set(thin)) == 1
    assert thick[0] > 1.5 * thin[0]


def test_status_text_names_the_rotation_and_is_drawn():
    assert status_text(FakePlan(status="blocked", rotate_deg=15.0)) == "blocked: rotate +15 deg"
    assert status_text(FakePlan(status="blocked", rotate_deg=-15.0)) == "blocked: rotate -15 deg"
    assert status_text(FakePlan()) == "reached"
    rgb, road = _scene()
    with_text = draw_overlay(rgb, road, FakePlan(status="blocked", rotate_deg=15.0))
    without = draw_overlay(rgb, road, FakePlan(status=""))
    assert (with_text[:15, :60] != without[:15, :60]).any()


def test_overlay_rejects_mismatched_mask():
    rgb, road = _scene()
    with pytest.raises(InputError, match="does not match"):
        draw_overlay(rgb, road[:50])


def test_road_mask_image_colorize_and_panel():
    _, road = _scene()
    img = road_mask_image(road)
    assert img.shape == (100, 120, 3) and _is(img, 30, 30, (255, 255, 255))
    assert _is(img, 5, 5, (0, 0, 0))
    classes = np.array([[0, 1], [2, 255]], np.uint8)
    col = colorize(classes)
    assert col[0, 0].tolist() == STAGE2_PALETTE[0].tolist()
    assert col[1, 0].tolist() == STAGE2_PALETTE[2].tolist() and col[1, 1].tolist() == [0, 0, 0]
    with pytest.raises(InputError, match="palette"):
        colorize(np.array([[3]]))
    strip = panel([img, road * 255, cv2.resize(img, (60, 50))], ["image", "mask", "half"])
    assert strip.shape == (100, 120 * 3 + 2 * 4, 3)


def test_save_png_writes_rgb_as_bgr_on_disk(tmp_path):
    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[..., 0] = 200                            # red
    path = save_png(tmp_path / "sub" / "x.png", rgb)
    bgr = cv2.imread(str(path))
    assert bgr.shape == (4, 6, 3) and (bgr[..., 2] == 200).all() and (bgr[..., 0] == 0).all()


@pytest.mark.parametrize("size", [(48, 64), (47, 63)])
def test_mp4_of_five_frames_reads_back_with_even_size_and_frame_count(tmp_path, size):
    h, w = size
    path = tmp_path / "video.mp4"
    with VideoWriter(path, fps=5) as video:
        for k in range(5):
            video.write(np.full((h, w, 3), 40 * k, np.uint8))
    assert video.frames == 5
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    frames = [np.frombuffer(f, np.uint8) for f in reader]
    assert tuple(meta["size"]) == (w + w % 2, h + h % 2)
    assert meta["codec"].startswith("h264")
    assert len(frames) == 5
    last = frames[-1].reshape(h + h % 2, w + w % 2, 3)
    assert abs(int(last.mean()) - 160) <= 3
    with pytest.raises(InputError, match="differs"), VideoWriter(tmp_path / "b.mp4") as v:
        v.write(np.zeros((h, w, 3), np.uint8))
        v.write(np.zeros((h + 2, w, 3), np.uint8))


def test_save_png_refuses_other_suffixes_and_folders(tmp_path):
    import pytest

    from smallobstacle.frame import InputError

    img = np.zeros((4, 4, 3), np.uint8)
    with pytest.raises(InputError, match="must end in .png"):
        save_png(tmp_path / "overlay", img)
    (tmp_path / "dir.png").mkdir()
    with pytest.raises(InputError, match="could not write PNG"):
        save_png(tmp_path / "dir.png", img)
