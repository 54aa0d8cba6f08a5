"""The vectorised Tamura features against a plain, slow reference written straight from the equations."""

import math

import numpy as np
import pytest
from core_images import checkerboard, noise, stripes
from scipy import ndimage

from semslam_core.patch_grid import PatchGrid
from semslam_core.patch_signature import coarseness, coarseness_map_k, contrast, direction_histograms, directionality

G = PatchGrid()


def ref_coarseness_k(g: np.ndarray) -> np.ndarray:
    """eq. 4.1-4.6 with an integral image over the reflected frame; argmax takes the first (smallest) k."""
    h, w = g.shape
    pad = 32
    p = np.pad(g.astype(np.int64), pad, mode="symmetric")  # == cv2.BORDER_REFLECT
    ii = np.zeros((p.shape[0] + 1, p.shape[1] + 1), np.int64)
    ii[1:, 1:] = p.cumsum(0).cumsum(1)

    def box(y0, x0, side):  # sum over rows y0..y0+side-1, cols x0..x0+side-1 (padded coords), for every pixel
        ys = np.arange(h)[:, None] + y0
        xs = np.arange(w)[None, :] + x0
        return ii[ys + side, xs + side] - ii[ys, xs + side] - ii[ys + side, xs] + ii[ys, xs]

    es = []
    for k in range(1, 6):
        side, half = 2**k, 2 ** (k - 1)
        e_h = np.abs(box(pad - half, pad, side) - box(pad - half, pad - side, side)) / 4**k
        e_v = np.abs(box(pad, pad - half, side) - box(pad - side, pad - half, side)) / 4**k
        es.append(np.maximum(e_h, e_v))
    return np.argmax(np.stack(es), axis=0) + 1


def ref_patch_view(a):
    return a.reshape(5, a.shape[0] // 5, 8, a.shape[1] // 8).swapaxes(1, 2).reshape(40, -1)


def ref_contrast(g):
    x = ref_patch_view(g.astype(np.float64))
    m = x.mean(axis=1, keepdims=True)
    var = ((x - m) ** 2).mean(axis=1)
    mu4 = ((x - m) ** 4).mean(axis=1)
    out = np.zeros(40)
    ok = var > 0
    kurt = mu4[ok] / var[ok] ** 2
    out[ok] = np.sqrt(var[ok]) / kurt**0.25
    return out


def ref_direction_hist(g):
    f = g.astype(np.float64)
    d_h = ndimage.correlate(f, np.array([[-1, 0, 1]] * 3, float), mode="reflect")
    d_v = ndimage.correlate(f, np.array([[1, 1, 1], [0, 0, 0], [-1, -1, -1]], float), mode="reflect")
    mag = (np.abs(d_h) + np.abs(d_v)) / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = np.where(d_h == 0, np.where(d_v == 0, 0.0, math.pi / 2) , np.arctan(d_v / d_h)) + math.pi / 2
    bins = np.floor(theta * 16 / math.pi + 0.5).astype(int) % 16
    hist = np.zeros((40, 16))
    b, m = ref_patch_view(bins), ref_patch_view(mag)
    for p in range(40):
        hist[p] = np.bincount(b[p][m[p] >= 12], minlength=16)
    tot = hist.sum(axis=1, keepdims=True)
    hist = np.divide(hist, tot, out=np.zeros_like(hist), where=tot > 0)
    hist[hist < 0.01] = 0
    return hist


def _frames():
    rng = np.random.default_rng(5)
    smooth = ndimage.gaussian_filter(rng.uniform(0, 255, (120, 160)), 3)
    smooth = (255 * (smooth - smooth.min()) / np.ptp(smooth)).astype(np.uint8)
    return [
        noise(120, 160, seed=1),
        stripes(120, 160, period=10),
        checkerboard(120, 160, square=6),
        smooth,
        np.clip(np.indices((120, 160)).sum(0) * 2, 0, 255).astype(np.uint8),
    ]


@pytest.mark.parametrize("i", range(5))
def test_coarseness_matches_reference(i):
    g = _frames()[i]
    assert np.array_equal(coarseness_map_k(g), ref_coarseness_k(g))
    expected = ref_patch_view(2.0 ** ref_coarseness_k(g)).mean(axis=1)
    assert np.allclose(coarseness(g, G), expected)


@pytest.mark.parametrize("i", range(5))
def test_contrast_matches_reference(i):
    g = _frames()[i]
    assert np.allclose(contrast(g, G), ref_contrast(g), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("i", range(5))
def test_direction_histogram_matches_reference(i):
    g = _frames()[i]
    ours, ref = direction_histograms(g, G), ref_direction_hist(g)
    # cv2.phase is accurate to ~0.3 degrees, so a pixel right on a bin edge may land in the neighbouring bin
    assert np.abs(ours - ref).max() < 0.02
    assert np.allclose(directionality(g, G), ref_dir(ref), atol=0.01)


def ref_dir(hist):
    out = np.zeros(len(hist))
    for p, h in enumerate(hist):
        if h.sum() == 0:
            continue
        peak = int(np.argmax(h))
        d = np.abs(np.arange(16) - peak)
        d = np.minimum(d, 16 - d) * math.pi / 16
        out[p] = 1 - 4 / math.pi**2 * np.sum(d**2 * h)
    return out
