"""The fused numba Tamura kernels (semslam_core/tamura_kernels.py) against the vectorised OpenCV implementation they
replaced (semslam_core/tamura_opencv.py) as the oracle: coarseness per pixel and per patch, direction-bin counts,
contrast moments and whole signatures must be *equal*, not close, in both scopes, for odd and tiny patches (the
32-px reflection larger than the patch or the frame), uint16 frames and both directionality forms."""

from __future__ import annotations

import itertools
import math

import cv2
import numpy as np
import pytest
from core_images import checkerboard, flat, noise, stripes
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from semslam_core import patch_signature as ps
from semslam_core import tamura_kernels as tk
from semslam_core import tamura_opencv as ref
from semslam_core.patch_grid import PatchGrid

G = PatchGrid()


def _images(h: int, w: int) -> list[np.ndarray]:
    rng = np.random.default_rng(h * 1000 + w)
    smooth = ndimage.gaussian_filter(rng.uniform(0, 255, (h, w)), 2.5)
    smooth = (255 * (smooth - smooth.min()) / max(np.ptp(smooth), 1e-9)).astype(np.uint8)
    blocks = np.kron(rng.integers(0, 256, (h // 7 + 1, w // 7 + 1)), np.ones((7, 7)))[:h, :w].astype(np.uint8)
    return [noise(h, w, seed=h + w), flat(h, w, 100), stripes(h, w, period=8), stripes(h, w, period=6, vertical=False),
            checkerboard(h, w, square=5), smooth, blocks, np.full((h, w), 255, np.uint8)]


# (frame h, w, grid cols, rows): the thesis' 80x96 patches, odd patches with a crop, tiny 4x4 and 5x7 patches
# (the 32-px coarseness reflection is larger than the patch, and for the smallest frames than the frame)
CASES = [(480, 640, 8, 5), (121, 163, 8, 5), (53, 67, 5, 3), (20, 32, 8, 5), (35, 40, 8, 5), (13, 9, 1, 1)]


def ref_signature(g: np.ndarray, grid: PatchGrid, config: ps.SignatureConfig) -> np.ndarray:
    """patch_signatures' Tamura channel composed from the OpenCV implementation."""
    hist = ps.normalised_histograms(ref.direction_counts(g, grid, config.tamura_scope))
    raw = np.stack([ref.coarseness(g, grid, config.tamura_scope), ref.contrast(g, grid),
                    ps.directionality_from_histograms(hist, config.directionality)], axis=1)
    return ps.calibrate(raw, config.calibration)


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("scope", ps.TAMURA_SCOPES)
def test_coarseness_equals_the_opencv_implementation(case, scope):
    h, w, cols, rows = case
    grid = PatchGrid(cols, rows)
    for g in _images(h, w):
        assert np.array_equal(ps.coarseness_map_k(g, grid, scope), ref.coarseness_map_k(g, grid, scope))
        assert np.array_equal(ps.coarseness(g, grid, scope), ref.coarseness(g, grid, scope))


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("scope", ps.TAMURA_SCOPES)
def test_direction_counts_equal_the_opencv_implementation(case, scope):
    h, w, cols, rows = case
    grid = PatchGrid(cols, rows)
    ph, pw = grid.patch_shape((h, w))
    for g in _images(h, w):
        assert np.array_equal(tk.direction_counts(g, rows, cols, ph, pw, scope), ref.direction_counts(g, grid, scope))
        assert np.array_equal(ps.direction_histograms(g, grid, scope),
                              ps.normalised_histograms(ref.direction_counts(g, grid, scope)))


@pytest.mark.parametrize("case", CASES + [(100, 147, 3, 2), (96, 98, 2, 1)])
def test_contrast_equals_the_opencv_implementation(case):
    """The float32 moments in OpenCV's order, the same bits; 49-px patches (OpenCV's weighted INTER_AREA, and its
    INTER_NEAREST giving a patch's first column the neighbour's mean) through OpenCV itself."""
    h, w, cols, rows = case
    grid = PatchGrid(cols, rows)
    for g in _images(h, w):
        assert np.array_equal(ps.contrast(g, grid), ref.contrast(g, grid))
        assert np.array_equal(ps.contrast(g.astype(np.float32), grid), ref.contrast(g, grid))


def test_contrast_kernel_covers_the_block_sum_sizes():
    rng = np.random.default_rng(8)
    used = 0
    for ph in range(4, 40, 5):
        for pw in range(4, 60, 3):
            for rows, cols in ((1, 1), (2, 3), (5, 8)):
                grid = PatchGrid(cols, rows)
                g = rng.integers(0, 256, (ph * rows + rows - 1, pw * cols + cols - 1)).astype(np.uint8)  # cropped
                assert grid.patch_shape(g.shape) == (ph, pw)
                moments = tk.contrast_moments(g, rows, cols, ph, pw)
                if moments is not None:
                    used += 1
                    assert np.array_equal(np.stack(moments), np.stack(ref.contrast_moments(g, grid)))
    assert used > 300


@pytest.mark.parametrize("scope", ps.TAMURA_SCOPES)
@pytest.mark.parametrize("form", ps.DIRECTIONALITY_FORMS)
@pytest.mark.parametrize("calibration", ps.CALIBRATIONS)
def test_signatures_equal_the_opencv_implementation(scope, form, calibration):
    config = ps.SignatureConfig(("tamura",), scope, form, calibration)
    for h, w, cols, rows in CASES[:4]:
        grid = PatchGrid(cols, rows)
        for g in _images(h, w):
            assert np.array_equal(ps.patch_signatures(g, grid, config), ref_signature(g, grid, config))


def test_uint16_and_bgr_frames():
    rng = np.random.default_rng(3)
    for frame in (rng.integers(0, 65536, (120, 160), dtype=np.uint16),
                  rng.integers(0, 65536, (120, 160, 3), dtype=np.uint16),
                  rng.integers(0, 256, (120, 160, 4), dtype=np.uint8)):
        g = ps.grey_u8(frame)
        for scope in ps.TAMURA_SCOPES:
            config = ps.SignatureConfig(tamura_scope=scope)
            assert np.array_equal(ps.patch_signatures(frame, G, config), ref_signature(g, G, config))


def test_simulator_frames():
    from simulator.writer import iter_frames

    for _, img, _, _ in itertools.islice(iter_frames(7, 40, (640, 480)), 0, 40, 10):
        g = ps.grey_u8(img)
        for scope in ps.TAMURA_SCOPES:
            config = ps.SignatureConfig(tamura_scope=scope)
            assert np.array_equal(ps.patch_signatures(img, G, config), ref_signature(g, G, config))


@settings(max_examples=40, deadline=None)
@given(h=st.integers(4, 90), w=st.integers(4, 90), cols=st.integers(1, 4), rows=st.integers(1, 4),
       seed=st.integers(0, 2**16), levels=st.sampled_from([2, 3, 256]), scope=st.sampled_from(ps.TAMURA_SCOPES))
def test_random_shapes_and_levels(h, w, cols, rows, seed, levels, scope):
    if h < 4 * rows or w < 4 * cols:
        return
    grid = PatchGrid(cols, rows)
    g = (np.random.default_rng(seed).integers(0, levels, (h, w)) * (255 // (levels - 1))).astype(np.uint8)
    ph, pw = grid.patch_shape(g.shape)
    assert np.array_equal(ps.coarseness_map_k(g, grid, scope), ref.coarseness_map_k(g, grid, scope))
    assert np.array_equal(ps.coarseness(g, grid, scope), ref.coarseness(g, grid, scope))
    assert np.array_equal(tk.direction_counts(g, rows, cols, ph, pw, scope), ref.direction_counts(g, grid, scope))


def test_non_contiguous_and_float_grey():
    g = noise(240, 320, seed=9)
    wide = np.zeros((240, 400), np.uint8)
    wide[:, 40:360] = g
    view = wide[:, 40:360]  # strided rows
    assert np.array_equal(ps.coarseness(view, G), ref.coarseness(g, G))
    assert np.array_equal(ps.direction_histograms(view, G), ps.direction_histograms(g, G))
    f = g.astype(np.float32)  # integral float levels: the same histogram through the OpenCV path
    assert np.array_equal(ps.direction_histograms(f, G), ps.direction_histograms(g, G))


def test_direction_bin_is_opencv_on_every_pair_simd_and_scalar():
    """Every Prewitt pair (dH, dV) in -765..765 (all 1531^2 of them, so every pixel of any uint8 image): the kernel's
    bin equals cv2.phase + cv2.convertScaleAbs on one long row (their SIMD paths, with fma) and on one element per
    row (their scalar paths), weak pixels (|dH| + |dV| < 24) marked 16."""
    v = np.arange(-tk.GRAD_MAX, tk.GRAD_MAX + 1, dtype=np.int32)
    d_h, d_v = np.repeat(v, len(v)), np.tile(v, len(v))
    n = tk.DIRECTION_BINS

    def opencv(f_h, f_v):
        phase = cv2.phase(f_h, f_v)
        return cv2.bitwise_and(cv2.convertScaleAbs(phase, alpha=n / math.pi, beta=n / 2), n - 1).reshape(-1)

    simd = opencv(d_h.astype(np.float32).reshape(1, -1), d_v.astype(np.float32).reshape(1, -1))
    one_per_row = np.zeros((len(d_h), 2, 2), np.float32)
    one_per_row[:, 0, 0], one_per_row[:, 1, 0] = d_h, d_v
    scalar = opencv(one_per_row[:, 0, :1], one_per_row[:, 1, :1])
    weak = np.abs(d_h) + np.abs(d_v) < 2 * tk.DIRECTION_THRESHOLD
    ours = tk.pair_bins(d_h, d_v)
    assert np.all(ours[weak] == n)
    assert np.array_equal(ours[~weak], simd[~weak])
    assert np.array_equal(ours[~weak], scalar[~weak])


def test_kernels_release_the_gil():
    for kernel in (tk._coarseness_sums, tk._coarseness_low, tk._direction_counts, tk._contrast_moments, tk._pair_bins):
        assert kernel.targetoptions["nogil"] is True
