"""The vectorised Tamura features against plain, slow references written straight from the equations.

Two scopes (semslam_core.patch_signature): ``"frame"`` runs the neighbourhood operators over the whole frame
(reflected at the frame border), ``"patch"`` runs them on each patch alone, as the thesis passed every patch to
Tamura.m. The per-patch references below cut each patch out as an array of its own and never see the frame:
where every window of eq. 4.1-4.4 lies inside the patch no border rule is involved at all
(``test_per_patch_coarseness_interior_needs_no_border_rule``); over the whole patch the references complete the
patch by reflection (``np.pad(..., "symmetric")`` / ``ndimage`` "reflect"), the rule the module documents (the
thesis does not print Tamura.m's), computed with an integral image and scipy instead of OpenCV and the mosaic.
"""

import math

import numpy as np
import pytest
from core_images import checkerboard, noise, stripes
from scipy import ndimage

from semslam_core.patch_grid import PatchGrid
from semslam_core.patch_signature import (
    SignatureConfig,
    coarseness,
    coarseness_map_k,
    contrast,
    direction_histograms,
    directionality,
    patch_signatures,
    tamura_raw,
)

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


def ref_patch_view(a, grid=G):
    r, c = grid.rows, grid.cols
    return a.reshape(r, a.shape[0] // r, c, a.shape[1] // c).swapaxes(1, 2).reshape(r * c, -1)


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


def ref_direction_hist(g, grid=G):
    f = g.astype(np.float64)
    d_h = ndimage.correlate(f, np.array([[-1, 0, 1]] * 3, float), mode="reflect")
    d_v = ndimage.correlate(f, np.array([[1, 1, 1], [0, 0, 0], [-1, -1, -1]], float), mode="reflect")
    mag = (np.abs(d_h) + np.abs(d_v)) / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = np.where(d_h == 0, np.where(d_v == 0, 0.0, math.pi / 2) , np.arctan(d_v / d_h)) + math.pi / 2
    bins = np.floor(theta * 16 / math.pi + 0.5).astype(int) % 16
    n = grid.n_patches
    hist = np.zeros((n, 16))
    b, m = ref_patch_view(bins, grid), ref_patch_view(mag, grid)
    for p in range(n):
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


# ---------------------------------------------------------------------------------------------- per patch
def patches_alone(g: np.ndarray, grid: PatchGrid = G) -> list[np.ndarray]:
    """Every patch of ``g`` as a separate array (a copy: nothing of the frame around it is reachable)."""
    ph, pw = g.shape[0] // grid.rows, g.shape[1] // grid.cols
    return [g[r * ph : (r + 1) * ph, c * pw : (c + 1) * pw].copy() for r in range(grid.rows) for c in range(grid.cols)]


def ref_interior_k(patch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """eq. 4.1-4.6 on one patch with no padding: (winning k, mask of the pixels where every window of every k lies
    inside the patch). An integral image of the patch alone; windows as in ref_coarseness_k."""
    h, w = patch.shape
    ii = np.zeros((h + 1, w + 1), np.int64)
    ii[1:, 1:] = patch.astype(np.int64).cumsum(0).cumsum(1)
    ys, xs = np.mgrid[:h, :w]
    inside = (xs >= 32) & (xs + 32 <= w) & (ys >= 32) & (ys + 32 <= h)  # k = 5 reaches 32 px both ways
    y, x = ys[inside], xs[inside]

    def box(y0, x0, side):
        return ii[y0 + side, x0 + side] - ii[y0, x0 + side] - ii[y0 + side, x0] + ii[y0, x0]

    es = []
    for k in range(1, 6):
        side, half = 2**k, 2 ** (k - 1)
        e_h = np.abs(box(y - half, x, side) - box(y - half, x - side, side)) / 4**k
        e_v = np.abs(box(y, x - half, side) - box(y - side, x - half, side)) / 4**k
        es.append(np.maximum(e_h, e_v))
    k_map = np.zeros((h, w), int)
    k_map[inside] = np.argmax(np.stack(es), axis=0) + 1
    return k_map, inside


def _frames_640():
    """Frames at the thesis' size, 80x96 patches (the reach of k = 5 fits inside a patch)."""
    rng = np.random.default_rng(11)
    smooth = ndimage.gaussian_filter(rng.uniform(0, 255, (480, 640)), 6)
    smooth = (255 * (smooth - smooth.min()) / np.ptp(smooth)).astype(np.uint8)
    blocks = np.kron(rng.integers(0, 256, (15, 20)), np.ones((32, 32))).astype(np.uint8)  # 32-px blocks
    return [noise(480, 640, seed=2), smooth, blocks, stripes(480, 640, period=8)]


@pytest.mark.parametrize("i", range(4))
def test_per_patch_coarseness_interior_needs_no_border_rule(i):
    g = _frames_640()[i]
    ours = coarseness_map_k(g, G, scope="patch")
    checked = 0
    for p, (patch, mine) in enumerate(zip(patches_alone(g), patches_alone(ours), strict=True)):
        ref, inside = ref_interior_k(patch)
        assert np.array_equal(mine[inside], ref[inside]), f"patch {p}"
        checked += int(inside.sum())
    assert checked == 40 * 17 * 33  # x in [32, 48], y in [32, 64] of every 80x96 patch


@pytest.mark.parametrize("i", range(5))
def test_per_patch_features_match_the_references_on_each_patch_alone(i):
    for g, grid in ((_frames()[i], G), (_frames_640()[i % 4], G), (_frames()[i][:40, :64], G)):  # 8x8 patches too
        raw = tamura_raw(g, grid, scope="patch")
        alone = patches_alone(g, grid)
        crs = np.array([(2.0 ** ref_coarseness_k(p)).mean() for p in alone])
        assert np.allclose(raw[:, 0], crs)
        hist = np.concatenate([ref_direction_hist_alone(p) for p in alone])
        ours = direction_histograms(g, grid, scope="patch")
        assert np.abs(ours - hist).max() < 0.02
        assert np.allclose(raw[:, 2], ref_dir(hist), atol=0.01)
        assert np.allclose(raw[:, 1], contrast(g, grid))  # contrast has no neighbourhood: one definition


def ref_direction_hist_alone(patch: np.ndarray) -> np.ndarray:
    """ref_direction_hist on one patch as a 1x1 grid (scipy's "reflect" border at the patch's own edges)."""
    return ref_direction_hist(patch, PatchGrid(1, 1))


def test_a_patch_depends_on_its_own_pixels_only():
    """The issue's case: a flat grey patch between stripes. Per patch it is flat (coarseness 2, contrast 0, no edge
    pixels) whatever surrounds it; over the whole frame the stripes leak in."""
    flat_patch = np.full((96, 80), 128, np.uint8)
    signatures = []
    for around in (stripes(480, 640, period=16), noise(480, 640, seed=4), np.zeros((480, 640), np.uint8)):
        g = around.copy()
        g[96:192, 80:160] = flat_patch  # patch (1, 1)
        raw = tamura_raw(g, G, scope="patch")
        assert raw[9].tolist() == [2.0, 0.0, 0.0]
        signatures.append(patch_signatures(g, G, SignatureConfig(tamura_scope="patch"))[9])
    assert all(np.array_equal(signatures[0], s) for s in signatures)
    g = stripes(480, 640, period=16)
    g[96:192, 80:160] = flat_patch
    assert tamura_raw(g, G, scope="frame")[9, 0] > 10.0


def test_one_patch_frame_is_the_same_in_both_scopes():
    for g in _frames():
        grid = PatchGrid(1, 1)
        assert np.array_equal(tamura_raw(g, grid, scope="patch"), tamura_raw(g, grid, scope="frame"))
