import numpy as np
import pytest

from semslam_core.patch_grid import PatchGrid, patch_view, to_grey


def test_thesis_grid_640x480_gives_80x96_patches():
    g = PatchGrid()
    assert (g.cols, g.rows) == (8, 5)
    assert g.patch_shape((480, 640)) == (96, 80)
    img = np.arange(480 * 640, dtype=np.int64).reshape(480, 640)
    v = patch_view(img, g)
    assert v.shape == (5, 8, 96, 80)
    assert v[1, 2, 0, 0] == img[96, 160]
    assert v[4, 7, 95, 79] == img[479, 639]


def test_patch_view_crops_to_a_multiple_and_keeps_channels():
    img = np.zeros((101, 203, 3), np.uint8)
    v = patch_view(img, PatchGrid(cols=4, rows=3))
    assert v.shape == (3, 4, 33, 50, 3)


def test_to_grey_accepts_grey_bgr_bgra_uint16():
    g = np.full((20, 40), 200, np.uint8)
    assert to_grey(g).dtype == np.float32 and float(to_grey(g)[0, 0]) == 200.0
    bgr = np.zeros((20, 40, 3), np.uint8)
    bgr[..., 2] = 255  # red
    assert 70 < float(to_grey(bgr)[0, 0]) < 80
    assert to_grey(np.zeros((20, 40, 4), np.uint8)).shape == (20, 40)
    assert float(to_grey(np.full((20, 40), 65535, np.uint16))[0, 0]) == pytest.approx(255.0)
    assert to_grey(np.zeros((20, 40, 1), np.uint8)).shape == (20, 40)


@pytest.mark.parametrize(
    "frame",
    [np.zeros((20, 40), np.float32), np.zeros((20, 40, 2), np.uint8), np.zeros((2, 3, 4, 5), np.uint8), "x"],
)
def test_bad_frames_raise_value_error(frame):
    with pytest.raises(ValueError):
        to_grey(frame)


def test_too_small_frame_or_too_fine_grid_raises_clear_error():
    with pytest.raises(ValueError, match="at least 4x4"):
        PatchGrid().patch_shape((19, 31))
    with pytest.raises(ValueError, match="at least 4x4"):
        patch_view(np.zeros((480, 640), np.uint8), PatchGrid(cols=200, rows=5))
    with pytest.raises(ValueError):
        PatchGrid(cols=0)
