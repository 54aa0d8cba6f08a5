"""The vectorised OpenCV implementation of Tamura coarseness and the direction bins (thesis 4.1.3), as it was before
the fused numba kernels (``semslam_core.tamura_kernels``, issue 16): kept as their oracle in the tests and as the
baseline of ``benchmarks/bench_tamura.py``; ``patch_signature`` still calls it for a grey image that is not uint8.

Window sums by doubling in uint16 / float32 (``cv2.add``), ``cv2.absdiff`` / ``cv2.max`` and one running ``max``
of ``E_k 4^5 8 + (7 - k)`` for the arg-max (eq. 4.1-4.6); Prewitt by ``cv2.filter2D``, the bin by ``cv2.phase``
(eq. 4.13-4.17); per-patch counts by one ``cv2.calcHist`` over ``patch * 32 + value`` keys. ``scope="patch"``
lays the patches out in one mosaic, each reflected at its own border (``_tile_canvas``). About 35 full-frame
passes through memory for a 640x480 frame; every call re-takes the GIL between the OpenCV calls.
"""

from __future__ import annotations

import math
import threading

import cv2
import numpy as np
from numpy.lib.stride_tricks import as_strided

from .patch_grid import PatchGrid, patch_view
from .tamura_kernels import DIRECTION_BINS, DIRECTION_THRESHOLD, PAD

TAMURA_K = (1, 2, 3, 4, 5)  # window sides 2^k
COARSENESS_PAD = PAD
DIRECTION_PAD = 1  # reach of the 3x3 Prewitt operators
TAMURA_SCOPES = ("frame", "patch")

_PREWITT_H = np.array([[-1, 0, 1], [-1, 0, 1], [-1, 0, 1]], dtype=np.float32)
_PREWITT_V = np.array([[1, 1, 1], [0, 0, 0], [-1, -1, -1]], dtype=np.float32)


def _crop(image: np.ndarray, grid: PatchGrid) -> np.ndarray:
    ph, pw = grid.patch_shape(image.shape)
    return image[: ph * grid.rows, : pw * grid.cols]


def _check_scope(scope: str) -> None:
    if scope not in TAMURA_SCOPES:
        raise ValueError(f"tamura_scope must be one of {TAMURA_SCOPES}, got {scope!r}")


class _Workspace(threading.local):
    """Per-thread scratch buffers: every full-frame intermediate is written into a buffer kept from the previous
    frame (``dst=``), which avoids allocating and page-faulting ~16 MB per 640x480 frame. A buffer is a flat array per
    (name, dtype) that grows to the largest request and is handed out as a contiguous view of the asked shape."""

    def __init__(self) -> None:
        self.buffers: dict[tuple[str, str], np.ndarray] = {}

    def get(self, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
        dt = np.dtype(dtype)
        key = (name, dt.str)
        size = math.prod(shape)
        buf = self.buffers.get(key)
        if buf is None or buf.size < size:
            buf = self.buffers[key] = np.empty(size, dtype=dt)
        return buf[:size].reshape(shape)


_WS = _Workspace()


def _tile_canvas(g: np.ndarray, grid: PatchGrid, pad: int, name: str) -> np.ndarray:
    """Mosaic of the patches of ``g``, each reflected by ``pad`` pixels at its own border (``cv2.BORDER_REFLECT``,
    numpy's "symmetric"): tile ``(r, c)`` is ``(ph + 2 pad) x (pw + 2 pad)`` at rows ``r * (ph + 2 pad)`` and
    columns ``c * (pw + 2 pad)``. An operator that reaches at most ``pad`` pixels, run over the mosaic, sees every
    patch alone at the tile interiors (``_tiles_to_frame`` reads them back). Vectorised over all patches: one
    strided copy of the patches and one reversed-slice copy per side."""
    ph, pw = grid.patch_shape(g.shape)
    th, tw = ph + 2 * pad, pw + 2 * pad
    canvas = _WS.get(name, (grid.rows * th, grid.cols * tw), g.dtype)
    tiles = canvas.reshape(grid.rows, th, grid.cols, tw).swapaxes(1, 2)  # (R, C, th, tw) view of the canvas
    src = patch_view(g, grid)
    if pad > min(ph, pw):  # tiny patches: the reflection repeats (numpy does that, like OpenCV's border)
        tiles[...] = np.pad(src, ((0, 0), (0, 0), (pad, pad), (pad, pad)), mode="symmetric")
        return canvas
    if pad < 1:
        raise ValueError(f"a tile canvas needs a border of at least 1 pixel, got {pad}")
    y1, x1 = pad + ph, pad + pw
    tiles[:, :, pad:y1, pad:x1] = src
    # reflected column j < pad is patch column pad - 1 - j, i.e. tile column 2 pad - 1 - j (and likewise on the
    # right); rows afterwards over the full tile width, so the corners are the 2-D reflection
    tiles[:, :, pad:y1, :pad] = tiles[:, :, pad:y1, 2 * pad - 1 : pad - 1 : -1]
    tiles[:, :, pad:y1, x1:] = tiles[:, :, pad:y1, x1 - 1 : pw - 1 : -1]
    tiles[:, :, :pad, :] = tiles[:, :, 2 * pad - 1 : pad - 1 : -1, :]
    tiles[:, :, y1:, :] = tiles[:, :, y1 - 1 : ph - 1 : -1, :]
    return canvas


def _tiles_to_frame(out: np.ndarray, grid: PatchGrid, ph: int, pw: int, pad: int, name: str) -> np.ndarray:
    """Inverse of ``_tile_canvas`` for a map ``out`` over the canvas without its outer ``pad`` margin (canvas pixel
    ``(i + pad, j + pad)`` at ``out[i, j]``): the ``(rows * ph, cols * pw)`` map in frame layout. Tile ``(r, c)``'s
    interior starts at ``out[r * th, c * tw]``; the last element read, ``((R-1) th + ph - 1, (C-1) tw + pw - 1)``,
    lies inside ``out`` (shape ``(R th - 2 pad, C tw - 2 pad)``), so the strided view is in bounds."""
    th, tw = ph + 2 * pad, pw + 2 * pad
    r, c = grid.rows, grid.cols
    if out.shape[0] < (r - 1) * th + ph or out.shape[1] < (c - 1) * tw + pw:
        raise ValueError(f"map of shape {out.shape} does not cover a {c}x{r} mosaic of {pw}x{ph} patches")
    s0, s1 = out.strides
    view = as_strided(out, shape=(r, ph, c, pw), strides=(th * s0, s0, tw * s1, s1), writeable=False)
    dst = _WS.get(name, (r * ph, c * pw), out.dtype)
    np.copyto(dst.reshape(r, ph, c, pw), view)
    return dst


def _coarseness_low_bits(padded: np.ndarray, pad: int = COARSENESS_PAD) -> np.ndarray:
    """``7 - k`` of the winning window ``2^k`` (int32) for every pixel of ``padded`` at least ``pad`` pixels from
    its border: shape ``(H - 2 pad, W - 2 pad)`` (see ``coarseness_map_k``). ``padded`` is the reflected frame or
    a ``_tile_canvas`` mosaic."""
    h, w = padded.shape[0] - 2 * pad, padded.shape[1] - 2 * pad
    ws = _WS
    s = padded
    code = ws.get("code", (h, w), np.float32)
    c = ws.get("ev", (h, w), np.float32)  # free at k <= 4 (uint16 there) and after the max at k = 5
    side = 1
    for k in TAMURA_K:
        d = side
        # k <= 4: window sums <= 256 * 255 fit uint16 exactly (half the memory traffic); k = 5 in float32
        depth, dt = (cv2.CV_16U, np.uint16) if k <= 4 else (cv2.CV_32F, np.float32)
        hp, wp = s.shape
        t = cv2.add(s[:, :-d], s[:, d:], dst=ws.get("sum_a", (hp, wp - d), dt), dtype=depth)
        s = cv2.add(t[:-d, :], t[d:, :], dst=ws.get("sum_b", (hp - d, wp - d), dt), dtype=depth)
        # s[i, j] = sum of the padded frame over rows [i, i + 2^k) and columns [j, j + 2^k)
        side = 2 * d
        half = d
        rows, cols = slice(pad - half, pad - half + h), slice(pad - half, pad - half + w)
        e_h = cv2.absdiff(s[rows, pad : pad + w], s[rows, pad - side : pad - side + w], dst=ws.get("eh", (h, w), dt))
        e_v = cv2.absdiff(s[pad : pad + h, cols], s[pad - side : pad - side + h, cols], dst=ws.get("ev", (h, w), dt))
        e = cv2.max(e_h, e_v, dst=e_h)  # raw sums: E_k * 4^k
        scale = float(8 * 4 ** (TAMURA_K[-1] - k))
        if k == TAMURA_K[0]:
            cv2.addWeighted(e, scale, e, 0.0, float(7 - k), dst=code, dtype=cv2.CV_32F)
        else:
            cv2.addWeighted(e, scale, e, 0.0, float(7 - k), dst=c, dtype=cv2.CV_32F)
            cv2.max(code, c, dst=code)
    low = ws.get("low", (h, w), np.int32)
    np.copyto(low, code, casting="unsafe")  # exact integers
    return cv2.bitwise_and(low, 7, dst=low)


def _coarseness_low_bits_scoped(g: np.ndarray, grid: PatchGrid | None, scope: str) -> np.ndarray:
    """Low bits for every pixel of ``g`` (frame layout), the neighbourhoods over the frame or each patch alone."""
    _check_scope(scope)
    pad = COARSENESS_PAD
    if scope == "frame" or grid is None:
        h, w = g.shape
        padded = _WS.get("pad", (h + 2 * pad, w + 2 * pad), np.uint8)
        return _coarseness_low_bits(cv2.copyMakeBorder(g, pad, pad, pad, pad, cv2.BORDER_REFLECT, dst=padded), pad)
    ph, pw = grid.patch_shape(g.shape)
    low = _coarseness_low_bits(_tile_canvas(g, grid, pad, "pad"), pad)
    return _tiles_to_frame(low, grid, ph, pw, pad, "low_frame")


def coarseness_map_k(grey: np.ndarray, grid: PatchGrid | None = None, scope: str = "frame") -> np.ndarray:
    """Winning k of ``S_best(x, y) = 2^k`` (eq. 4.5-4.6) per pixel of a uint8 grey image.

    Window sums ``S_k`` (eq. 4.1-4.2) are built by doubling, ``S_k = S_(k-1) + shifted copies``, from a frame
    reflected by 32 pixels, so they are exact integers. For pixel ``(x, y)`` and ``h = 2^(k-1)``:
    ``E_k,h = |S_k(x, y-h) - S_k(x - 2^k, y-h)| / 4^k`` (right window [x, x+2^k) against the left one) and
    ``E_k,v`` likewise (eq. 4.3-4.4). To take the arg-max over k in one running ``max`` the value is encoded as
    ``E_k * 4^5 * 8 + (7 - k)`` (exact in float32: < 2^22), so equal E prefer the smaller k.
    ``scope="patch"`` (needs ``grid``): every patch of the grid alone, reflected at its own border; the image is
    cropped to the grid."""
    g = grey
    if scope == "patch":
        if grid is None:
            raise ValueError("coarseness_map_k(scope='patch') needs the patch grid")
        g = _crop(g, grid)
    return 7 - _coarseness_low_bits_scoped(g, grid, scope)


def coarseness(grey: np.ndarray, grid: PatchGrid, scope: str = "frame") -> np.ndarray:
    """Raw Tamura coarseness ``F_crs`` per patch (eq. 4.7), in [2, 32], of a uint8 grey image: per-patch
    counts of each winning k."""
    ph, pw = grid.patch_shape(grey.shape)
    low = _coarseness_low_bits_scoped(_crop(grey, grid), grid, scope)
    keys = _WS.get("ckeys", low.shape, np.uint16)
    np.copyto(keys, low, casting="unsafe")
    cv2.add(_patch_keys(grid, ph, pw), keys, dst=keys)  # patch * 32 + (7 - k)
    n_keys = grid.n_patches * 2 * DIRECTION_BINS
    counts = cv2.calcHist([keys], [0], None, [n_keys], [0, n_keys]).reshape(grid.n_patches, -1)[:, :8]
    sizes = np.exp2(7.0 - np.arange(8, dtype=np.float64))  # low bits l -> S_best = 2^(7 - l)
    return (counts.astype(np.float64) @ sizes) / (ph * pw)


def contrast_moments(grey: np.ndarray, grid: PatchGrid) -> tuple[np.ndarray, np.ndarray]:
    """(mu2, mu4) per patch (eq. 4.8-4.12), float64 of float32: central moments from block averages (``cv2.resize``
    INTER_AREA, float32): patch mean, then the means of ``(x - mean)^2`` and of its square (relative precision
    ~1e-5). Per patch by definition (no neighbourhood)."""
    src = _crop(grey, grid)
    h, w = src.shape
    ws = _WS
    x = ws.get("dg", (h, w), np.float32)  # the directionality buffers: the two features run one after the other
    np.copyto(x, src, casting="unsafe")
    size = (grid.cols, grid.rows)
    mean = cv2.resize(x, size, interpolation=cv2.INTER_AREA)
    m_full = cv2.resize(mean, (w, h), dst=ws.get("dh", (h, w), np.float32), interpolation=cv2.INTER_NEAREST)
    d2 = cv2.subtract(x, m_full, dst=x)
    d2 = cv2.multiply(d2, d2, dst=d2)
    mu2 = cv2.resize(d2, size, interpolation=cv2.INTER_AREA).astype(np.float64).reshape(-1)
    d4 = cv2.multiply(d2, d2, dst=m_full)
    mu4 = cv2.resize(d4, size, interpolation=cv2.INTER_AREA).astype(np.float64).reshape(-1)
    return mu2, mu4


def contrast(grey: np.ndarray, grid: PatchGrid) -> np.ndarray:
    """Raw Tamura contrast ``F_con = mu2 / mu4^0.25`` per patch (eq. 4.8-4.12), in [0, 127.5]; 0 when flat."""
    mu2, mu4 = contrast_moments(grey, grid)
    out = np.zeros_like(mu2)
    ok = (mu2 > 1e-6) & (mu4 > 0)
    out[ok] = mu2[ok] / mu4[ok] ** 0.25
    return out


def _direction_bins(src: np.ndarray) -> np.ndarray:
    """uint8 map (shape of ``src``): Tamura's bin of theta per pixel, ``+ 16`` where ``|dG| < 12`` (dropped).

    Prewitt dH, dV (``cv2.filter2D``, reflected border); the bin of theta = atan(dV/dH) + pi/2 is
    ``round(atan2(dV, dH) * 16/pi + 8) mod 16`` (``cv2.phase``)."""
    h, w = src.shape
    ws = _WS
    f32 = (h, w), np.float32
    g = ws.get("dg", *f32)
    np.copyto(g, src, casting="unsafe")
    d_h = cv2.filter2D(g, -1, _PREWITT_H, dst=ws.get("dh", *f32), borderType=cv2.BORDER_REFLECT)
    d_v = cv2.filter2D(g, -1, _PREWITT_V, dst=ws.get("dv", *f32), borderType=cv2.BORDER_REFLECT)
    phase = cv2.phase(d_h, d_v, angle=g)  # atan2(dV, dH) in [0, 2 pi)
    n = DIRECTION_BINS
    u8 = (h, w), np.uint8
    bins = cv2.convertScaleAbs(phase, dst=ws.get("bins", *u8), alpha=n / math.pi, beta=n / 2)
    cv2.bitwise_and(bins, n - 1, dst=bins)
    a_h = cv2.absdiff(d_h, 0.0, dst=d_h)
    a_v = cv2.absdiff(d_v, 0.0, dst=d_v)
    mag2 = cv2.add(a_h, a_v, dst=a_h)  # 2 |dG|
    weak = cv2.compare(mag2, 2.0 * DIRECTION_THRESHOLD, cv2.CMP_LT, dst=ws.get("weak", *u8))
    cv2.bitwise_and(weak, n, dst=weak)
    return cv2.bitwise_or(bins, weak, dst=bins)


def direction_counts(grey: np.ndarray, grid: PatchGrid, scope: str = "frame") -> np.ndarray:
    """(rows*cols, 16) float64 counts of the edge pixels per direction bin (eq. 4.13-4.17) of a 0..255 grey image.

    Per pixel ``_direction_bins`` over the frame or (``scope="patch"``) over a mosaic of the patches each reflected
    by 1 pixel; keys ``patch * 32 + bin`` are counted in one ``cv2.calcHist`` (bins 16..31, weak pixels, dropped)."""
    _check_scope(scope)
    ph, pw = grid.patch_shape(grey.shape)
    src = _crop(grey, grid)
    if scope == "frame":
        bins = _direction_bins(src)
    else:
        pad = DIRECTION_PAD
        canvas_bins = _direction_bins(_tile_canvas(src, grid, pad, "dcanvas"))
        bins = _tiles_to_frame(canvas_bins[pad:-pad, pad:-pad], grid, ph, pw, pad, "bins_frame")
    n = DIRECTION_BINS
    keys = _WS.get("dkeys", bins.shape, np.uint16)
    np.copyto(keys, bins, casting="unsafe")
    cv2.add(_patch_keys(grid, ph, pw), keys, dst=keys)
    n_keys = grid.n_patches * 2 * n
    counts = cv2.calcHist([keys], [0], None, [n_keys], [0, n_keys]).reshape(grid.n_patches, 2 * n)[:, :n]
    return counts.astype(np.float64)


_KEY_CACHE: dict[tuple[int, int, int, int], np.ndarray] = {}


def _patch_keys(grid: PatchGrid, ph: int, pw: int) -> np.ndarray:
    """(H, W) uint16 ``patch index * 32`` per pixel (cached per grid and patch size)."""
    key = (grid.rows, grid.cols, ph, pw)
    out = _KEY_CACHE.get(key)
    if out is None:
        if grid.n_patches * 2 * DIRECTION_BINS > 65536:
            raise ValueError(f"a {grid.cols}x{grid.rows} grid has too many patches for the direction histogram")
        r = np.repeat(np.arange(grid.rows, dtype=np.int64), ph)
        c = np.repeat(np.arange(grid.cols, dtype=np.int64), pw)
        out = ((r[:, None] * grid.cols + c[None, :]) * 2 * DIRECTION_BINS).astype(np.uint16)
        if len(_KEY_CACHE) > 16:
            _KEY_CACHE.clear()
        _KEY_CACHE[key] = out
    return out
