"""Fused numba kernels of the Tamura features (thesis 4.1.3; issue 16): few passes over the frame, GIL released.

Bit for bit the results of the vectorised OpenCV implementation they replace (``semslam_core.tamura_opencv``,
kept as the tests' oracle), which made ~35 full-frame passes and re-took the GIL between its calls:

* **Coarseness** (eq. 4.1-4.7). One integral image ``I`` of the region reflected by 32 px (``cv2.BORDER_REFLECT``,
  repeated for tiny regions) in int32, wrapping: every box difference below is exact modulo 2^32 and its true
  value is far inside int32, so truncating it to int32 is exact whatever the frame size. With ``Y, X`` the pixel
  in padded coordinates, ``s = 2^k``, ``h = 2^(k-1)``, ``D(j) = I[Y+h, j] - I[Y-h, j]`` and ``G(i) = I[i, X+h] -
  I[i, X-h]``: ``4^k E_k,h = |D(X+s) - 2 D(X) + D(X-s)|`` (the right window against the left one, eq. 4.3) and
  ``4^k E_k,v = |G(Y+s) - 2 G(Y) + G(Y-s)|`` (eq. 4.4). The arg-max over k (eq. 4.5-4.6, ties to the smaller k)
  is the max of the integer key ``max(E_k,h, E_k,v) 4^5 8 + (7 - k)``; per patch the integer sum of ``S_best``
  (eq. 4.7's mean once divided by the patch area). ``scope="patch"`` runs the same code on every patch alone.
* **Direction bins** (eq. 4.13-4.17). Prewitt ``dH``, ``dV`` in integers (reflected by 1 px at the frame or the
  patch border), the bin of theta by the float32 operations of ``cv2.phase`` and ``cv2.convertScaleAbs``
  (fma included), 16 for ``|dH| + |dV| < 24``: OpenCV's bin for every one of the 1531^2 possible pairs (tests).
* **Contrast moments** (eq. 4.8-4.12): float32 patch mean and means of ``(x - m)^2``, ``(x - m)^4``, the sums
  added in the order of OpenCV's block-sum INTER_AREA (``s += ((a + b) + c) + d`` per 4 values of the patch in
  row-major order), so the float32 roundings are the same too.

Compiled by numba on first call (``cache=True``), ``nogil=True``: two robots' frames run on two cores.
"""

from __future__ import annotations

import math
import threading

import llvmlite.ir as ir
import numpy as np
from numba import types
from numba.extending import intrinsic

from .jit import kernel

PAD = 32  # reach of the largest coarseness window pair (2^5)
GRAD_MAX = 3 * 255  # largest |Prewitt dH| or |dV| on 0..255 grey
DIRECTION_BINS = 16
DIRECTION_THRESHOLD = 12.0


_jit = kernel(error_model="numpy")  # compiled on first call: importing the package stays cheap


@kernel()
def _reflect(i, n):  # pragma: no cover (compiled)
    """``cv2.BORDER_REFLECT`` (numpy "symmetric") of index ``i`` into ``0..n-1``, repeated when ``|i|`` > n."""
    if n == 1:
        return 0
    j = i % (2 * n)
    return j if j < n else 2 * n - 1 - j


@kernel()
def _integral(g, y0, x0, h, w, ii, cols):  # pragma: no cover (compiled)
    """``ii[i, j]`` = sum of the region ``g[y0:y0+h, x0:x0+w]`` reflected by PAD over rows < i and columns < j
    (int32, wrapping). ``cols``: scratch of w + 2 PAD int64."""
    wp = w + 2 * PAD
    for j in range(wp):
        cols[j] = x0 + _reflect(j - PAD, w)
    for j in range(wp + 1):
        ii[0, j] = 0
    for i in range(h + 2 * PAD):
        src = g[y0 + _reflect(i - PAD, h)]
        prev = ii[i]
        row = ii[i + 1]
        row[0] = 0
        acc = np.int32(0)
        for j in range(wp):
            acc = np.int32(acc + np.int32(src[cols[j]]))
            row[j + 1] = np.int32(prev[j + 1] + acc)


@kernel()
def _key(ii, yy, w, half, shift, tag, out):  # pragma: no cover (compiled)
    """``out[x] = max(out[x], max(4^k E_k,h, 4^k E_k,v) << shift | tag)`` along padded row ``yy`` (x < w) for
    windows of side ``2 half``; row views start at the leftmost column read, so every index is ``x + const``."""
    s = 2 * half
    a = ii[yy + half, PAD - s :]
    b = ii[yy - half, PAD - s :]
    p = ii[yy + s, PAD - half :]
    q = ii[yy, PAD - half :]
    r = ii[yy - s, PAD - half :]
    for x in range(w):
        e_h = abs(np.int32(np.int32(a[x + 2 * s] - b[x + 2 * s]) - 2 * np.int32(a[x + s] - b[x + s])
                           + np.int32(a[x] - b[x])))
        e_v = abs(np.int32(np.int32(p[x + s] - p[x]) - 2 * np.int32(q[x + s] - q[x]) + np.int32(r[x + s] - r[x])))
        out[x] = max(out[x], np.int32((max(e_h, e_v) << shift) | tag))


@kernel()
def _row_codes(ii, yy, w, out):  # pragma: no cover (compiled)
    """``out[x]`` = the winning key along padded row ``yy`` (``& 7`` is ``7 - k``)."""
    out[:w] = 0
    _key(ii, yy, w, 1, 11, 6, out)
    _key(ii, yy, w, 2, 9, 5, out)
    _key(ii, yy, w, 4, 7, 4, out)
    _key(ii, yy, w, 8, 5, 3, out)
    _key(ii, yy, w, 16, 3, 2, out)


@kernel()
def _region_sums(g, y0, x0, h, w, ph, pw, ii, cols, codes, sums, r0, c0):  # pragma: no cover (compiled)
    """Add the sum of ``S_best`` over each ``ph x pw`` patch of the region to ``sums[r0 + r, c0 + c]``."""
    _integral(g, y0, x0, h, w, ii, cols)
    for y in range(h):
        _row_codes(ii, y + PAD, w, codes)
        r = r0 + y // ph
        for c in range(w // pw):
            seg = codes[c * pw : (c + 1) * pw]
            acc = 0
            for x in range(pw):
                acc += np.int32(128) >> (seg[x] & 7)
            sums[r, c0 + c] += acc


def _coarseness_sums_py(g, ph, pw, per_patch, ii, cols, codes, sums):  # pragma: no cover (compiled)
    """Per-patch sums of ``S_best`` over the grid ``sums.shape`` of ``ph x pw`` patches of ``g`` (uint8, cropped to
    the grid); neighbourhoods over the frame (one region), or over each patch alone when ``per_patch``."""
    rows, ncols = sums.shape
    sums[:, :] = 0
    n_r, n_c, h, w = (rows, ncols, ph, pw) if per_patch else (1, 1, rows * ph, ncols * pw)
    for r in range(n_r):  # the same call in both scopes: numba compiles _region_sums once
        for c in range(n_c):
            _region_sums(g, r * h, c * w, h, w, ph, pw, ii, cols, codes, sums, r * h // ph, c * w // pw)


def _coarseness_low_py(g, ph, pw, rows, ncols, per_patch, ii, cols, codes, out):  # pragma: no cover (compiled)
    """Per pixel ``7 - k`` of the winning k into ``out`` (uint8, the shape of ``g``)."""
    n_r, n_c, h, w = (rows, ncols, ph, pw) if per_patch else (1, 1, rows * ph, ncols * pw)
    for r in range(n_r):
        for c in range(n_c):
            y0, x0 = r * h, c * w
            _integral(g, y0, x0, h, w, ii, cols)
            for y in range(h):
                _row_codes(ii, y + PAD, w, codes)
                for x in range(w):
                    out[y0 + y, x0 + x] = codes[x] & 7


_coarseness_sums = _jit(_coarseness_sums_py)
_coarseness_low = _jit(_coarseness_low_py)


@intrinsic
def _fma(typingctx, a, b, c):
    """LLVM's fused multiply-add on float32 (``v_fma`` of OpenCV's SIMD code; numba has no fma of its own)."""
    sig = types.float32(types.float32, types.float32, types.float32)

    def codegen(context, builder, signature, args):
        f32 = ir.FloatType()
        fn = builder.module.declare_intrinsic("llvm.fma", [f32], ir.FunctionType(f32, [f32, f32, f32]))
        return builder.call(fn, args)

    return sig, codegen


# OpenCV's fastAtan32 (modules/core/src/mathfuncs_core.simd.hpp, v_atan_f32), degrees, and the float32 scales
_P1 = np.float32(0.9997878412794807) * np.float32(180 / math.pi)
_P3 = np.float32(-0.3258083974640975) * np.float32(180 / math.pi)
_P5 = np.float32(0.1555786518463281) * np.float32(180 / math.pi)
_P7 = np.float32(-0.04432655554792128) * np.float32(180 / math.pi)
_EPS = np.float32(np.finfo(np.float64).eps)
_RAD = np.float32(math.pi / 180)  # cv2.phase in radians
_BIN_SCALE = np.float32(DIRECTION_BINS / math.pi)  # cv2.convertScaleAbs(alpha=16 / pi, beta=8)
_BIN_SHIFT = np.float32(DIRECTION_BINS / 2)
_WEAK = 2 * int(DIRECTION_THRESHOLD)  # |dH| + |dV| < 24 <=> |dG| < 12


@kernel(error_model="numpy")  # no ZeroDivisionError branch: the loop over pixels vectorises
def _bin(d_h, d_v):  # pragma: no cover (compiled)
    """Tamura's bin (0..15) of the Prewitt pair ``(dH, dV)`` (integers), 16 for a weak pixel: the operations of
    ``cv2.phase`` (SIMD path: min / max, fma) and ``cv2.convertScaleAbs`` (fma, round half to even) in float32,
    so the same bin as the OpenCV implementation for every pair (tests: all of -765..765 squared)."""
    x = np.float32(d_h)
    y = np.float32(d_v)
    ax = abs(x)
    ay = abs(y)
    c = min(ax, ay) / (max(ax, ay) + _EPS)
    cc = c * c
    a = _fma(_fma(_fma(cc, _P7, _P5), cc, _P3), cc, _P1) * c
    a = a if ax >= ay else np.float32(90.0) - a
    a = np.float32(180.0) - a if x < 0 else a
    a = np.float32(360.0) - a if y < 0 else a
    b = np.int32(np.rint(abs(_fma(a * _RAD, _BIN_SCALE, _BIN_SHIFT)))) & (DIRECTION_BINS - 1)
    return np.int32(DIRECTION_BINS) if abs(d_h) + abs(d_v) < _WEAK else b


@kernel()
def _edge_bin(ra, rb, rc, xl, x, xr):  # pragma: no cover (compiled)
    """``_bin`` at column ``x`` of rows ``ra`` (above), ``rb``, ``rc`` (below), the left / right neighbours at
    columns ``xl`` / ``xr``."""
    d_h = (np.int32(ra[xr]) + np.int32(rb[xr]) + np.int32(rc[xr])) - (np.int32(ra[xl]) + np.int32(rb[xl])
                                                                       + np.int32(rc[xl]))
    d_v = (np.int32(ra[xl]) + np.int32(ra[x]) + np.int32(ra[xr])) - (np.int32(rc[xl]) + np.int32(rc[x])
                                                                      + np.int32(rc[xr]))
    return _bin(d_h, d_v)


@kernel()
def _direction_region(g, y0, x0, h, w, ph, pw, bins, hist, r0, c0):  # pragma: no cover (compiled)
    """Count the direction bin (16 = weak) of every pixel of the region ``g[y0:y0+h, x0:x0+w]`` reflected by 1 px
    into ``hist[r0 + r, c0 + c, x & 3, bin]`` of its ``ph x pw`` patch (four interleaved copies: consecutive
    pixels of one bin do not wait on each other's increment)."""
    for y in range(h):
        ra = g[y0 + _reflect(y - 1, h), x0 : x0 + w]
        rb = g[y0 + y, x0 : x0 + w]
        rc = g[y0 + _reflect(y + 1, h), x0 : x0 + w]
        am, a0, ap = ra[0:], ra[1:], ra[2:]
        bm, bp = rb[0:], rb[2:]
        cm, c0_, cp = rc[0:], rc[1:], rc[2:]
        for x in range(w - 2):  # pixel x + 1, vectorised
            d_h = (np.int32(ap[x]) + np.int32(bp[x]) + np.int32(cp[x])) - (np.int32(am[x]) + np.int32(bm[x])
                                                                            + np.int32(cm[x]))
            d_v = (np.int32(am[x]) + np.int32(a0[x]) + np.int32(ap[x])) - (np.int32(cm[x]) + np.int32(c0_[x])
                                                                            + np.int32(cp[x]))
            bins[x + 1] = _bin(d_h, d_v)
        for xb in range(0, w, max(w - 1, 1)):  # the first and the last column, reflected
            bins[xb] = _edge_bin(ra, rb, rc, max(xb - 1, 0), xb, min(xb + 1, w - 1))
        r = r0 + y // ph
        for c in range(w // pw):
            for x in range(c * pw, (c + 1) * pw):
                hist[r, c0 + c, x & 3, bins[x]] += 1


def _direction_counts_py(g, ph, pw, per_patch, bins, hist):  # pragma: no cover (compiled)
    """Direction-bin counts ``hist[r, c, copy, bin]`` of the ``ph x pw`` patches of ``g`` (cropped to the grid),
    Prewitt over the frame (one region) or over each patch alone when ``per_patch``."""
    rows, ncols = hist.shape[0], hist.shape[1]
    hist[:] = 0
    n_r, n_c, h, w = (rows, ncols, ph, pw) if per_patch else (1, 1, rows * ph, ncols * pw)
    for r in range(n_r):
        for c in range(n_c):
            _direction_region(g, r * h, c * w, h, w, ph, pw, bins, hist, r * h // ph, c * w // pw)


def _pair_bins_py(d_h, d_v, out):  # pragma: no cover (compiled)
    """``out[i] = _bin(d_h[i], d_v[i])`` (the tests' exhaustive check)."""
    for i in range(len(d_h)):
        out[i] = _bin(d_h[i], d_v[i])


_direction_counts = _jit(_direction_counts_py)
_pair_bins = _jit(_pair_bins_py)


@kernel()
def _group_add(seg, n, s, t, k, main):  # pragma: no cover (compiled)
    """Add ``seg[:n]`` (the next ``n`` values of a patch in row-major order, ``k`` of them already added) to the
    patch sum ``s`` in the order of OpenCV's INTER_AREA block sum: ``s += ((a + b) + c) + d`` per 4 values (``t``
    the open group), the last ``area % 4`` values one by one (from ``main`` on). float32 throughout."""
    if k % 4 == 0 and k + n <= main and n % 4 == 0:  # whole groups: the common case (patch width a multiple of 4)
        for x in range(0, n, 4):
            s = s + (((seg[x] + seg[x + 1]) + seg[x + 2]) + seg[x + 3])
        return s, t
    for x in range(n):
        v = seg[x]
        if k >= main:
            s = s + v
        elif k % 4 == 0:
            t = v
        else:
            t = t + v
            if k % 4 == 3:
                s = s + t
        k += 1
    return s, t


@kernel()
def _quads(v, n, out):  # pragma: no cover (compiled)
    """``out[j] = ((v[4j] + v[4j+1]) + v[4j+2]) + v[4j+3]`` for j < n / 4 (float32, vectorised across j)."""
    for j in range(n // 4):
        out[j] = ((v[4 * j] + v[4 * j + 1]) + v[4 * j + 2]) + v[4 * j + 3]


@kernel()
def _fast_moments(g, ph, pw, mean, mu2, mu4, v, e2, e4, q, q4):  # pragma: no cover (compiled)
    """The regular case with a patch width that is a multiple of 4, a row at a time over the whole frame width:
    the per-pixel values and the sums of 4 vectorised, then each patch's float32 chain ``s += quad``."""
    rows, cols = mean.shape
    w = cols * pw
    nq = pw // 4
    scale = np.float32(1.0) / np.float32(ph * pw)
    for r in range(rows):
        s = np.zeros(cols, np.float32)
        for y in range(r * ph, (r + 1) * ph):
            src = g[y]
            for x in range(w):
                v[x] = np.float32(src[x])
            _quads(v, w, q)
            for c in range(cols):
                acc = s[c]
                for j in range(c * nq, (c + 1) * nq):
                    acc = acc + q[j]
                s[c] = acc
        for c in range(cols):
            mean[r, c] = s[c] * scale
        for c in range(cols):  # the mean each pixel subtracts, along the row
            m = mean[r, c]
            for x in range(c * pw, (c + 1) * pw):
                v[x] = m
        s2 = np.zeros(cols, np.float32)
        s4 = np.zeros(cols, np.float32)
        for y in range(r * ph, (r + 1) * ph):
            src = g[y]
            for x in range(w):
                d = np.float32(src[x]) - v[x]
                d = d * d
                e2[x] = d
                e4[x] = d * d
            _quads(e2, w, q)
            _quads(e4, w, q4)
            for c in range(cols):
                a2 = s2[c]
                a4 = s4[c]
                for j in range(c * nq, (c + 1) * nq):
                    a2 = a2 + q[j]
                    a4 = a4 + q4[j]
                s2[c] = a2
                s4[c] = a4
        for c in range(cols):
            mu2[r, c] = s2[c] * scale
            mu4[r, c] = s4[c] * scale


def _contrast_moments_py(g, ph, pw, rmap, cmap, regular, row, d2, d4, mean, mu2, mu4):  # pragma: no cover
    """Per patch of ``g`` (uint8, cropped to the grid ``mean.shape``) the float32 mean and the means of
    ``(x - m)^2`` and ``(x - m)^4`` exactly as the OpenCV implementation computes them: block sums in INTER_AREA's
    order times ``1 / area``, the mean a pixel subtracts taken from the patch INTER_NEAREST maps it to (``rmap``,
    ``cmap``: its own patch when ``regular``, else where ``x * (1 / pw)`` rounds down, e.g. pw = 49)."""
    rows, cols = mean.shape
    area = ph * pw
    main = area - area % 4
    scale = np.float32(1.0) / np.float32(area)
    if regular and pw % 4 == 0:
        w = cols * pw
        _fast_moments(g, ph, pw, mean, mu2, mu4, np.empty(w, np.float32), np.empty(w, np.float32),
                      np.empty(w, np.float32), np.empty(w // 4, np.float32), np.empty(w // 4, np.float32))
        return
    for r in range(rows):
        for c in range(cols):
            s = np.float32(0.0)
            t = np.float32(0.0)
            for y in range(ph):
                seg = g[r * ph + y, c * pw : (c + 1) * pw]
                for x in range(pw):
                    row[x] = np.float32(seg[x])
                s, t = _group_add(row, pw, s, t, y * pw, main)
            mean[r, c] = s * scale
    for r in range(rows):
        for c in range(cols):
            s2 = np.float32(0.0)
            t2 = np.float32(0.0)
            s4 = np.float32(0.0)
            t4 = np.float32(0.0)
            for y in range(ph):
                yy = r * ph + y
                seg = g[yy, c * pw : (c + 1) * pw]
                for x in range(pw):
                    d = np.float32(seg[x]) - mean[rmap[yy], cmap[c * pw + x]]
                    e = d * d
                    d2[x] = e
                    d4[x] = e * e
                s2, t2 = _group_add(d2, pw, s2, t2, y * pw, main)
                s4, t4 = _group_add(d4, pw, s4, t4, y * pw, main)
            mu2[r, c] = s2 * scale
            mu4[r, c] = s4 * scale


_contrast_moments = _jit(_contrast_moments_py)


class _Workspace(threading.local):
    """Per-thread integral image, column map and row buffer, grown to the largest region seen (no allocation per
    frame)."""

    def __init__(self) -> None:
        self.ii = np.empty(0, np.int32)
        self.cols = np.empty(0, np.int64)
        self.codes = np.empty(0, np.int32)

    def get(self, h: int, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        shape = (h + 2 * PAD + 1, w + 2 * PAD + 1)
        if self.ii.size < shape[0] * shape[1]:
            self.ii = np.empty(shape[0] * shape[1], np.int32)
        if self.cols.size < w + 2 * PAD:
            self.cols = np.empty(w + 2 * PAD, np.int64)
            self.codes = np.empty(w + 2 * PAD, np.int32)
        return self.ii[: shape[0] * shape[1]].reshape(shape), self.cols, self.codes


_WS = _Workspace()


def _region(g: np.ndarray, rows: int, cols: int, ph: int, pw: int, scope: str):
    g = np.ascontiguousarray(g[: rows * ph, : cols * pw], dtype=np.uint8)
    per_patch = scope == "patch"
    h, w = (ph, pw) if per_patch else g.shape
    return g, per_patch, *_WS.get(h, w)


def coarseness_sums(g: np.ndarray, rows: int, cols: int, ph: int, pw: int, scope: str) -> np.ndarray:
    """(rows, cols) int64 sums of ``S_best`` per ``ph x pw`` patch of the uint8 image ``g`` (cropped to the grid),
    neighbourhoods over the frame (``scope="frame"``) or over each patch alone (``"patch"``)."""
    g, per_patch, ii, col_idx, codes = _region(g, rows, cols, ph, pw, scope)
    sums = np.empty((rows, cols), np.int64)
    _coarseness_sums(g, ph, pw, per_patch, ii, col_idx, codes, sums)
    return sums


def coarseness_low_bits(g: np.ndarray, rows: int, cols: int, ph: int, pw: int, scope: str) -> np.ndarray:
    """Per pixel ``7 - k`` of the winning k (uint8, the image cropped to the grid)."""
    g, per_patch, ii, col_idx, codes = _region(g, rows, cols, ph, pw, scope)
    out = np.empty(g.shape, np.uint8)
    _coarseness_low(g, ph, pw, rows, cols, per_patch, ii, col_idx, codes, out)
    return out


def direction_counts(g: np.ndarray, rows: int, cols: int, ph: int, pw: int, scope: str) -> np.ndarray:
    """(rows * cols, 16) int64 counts of the edge pixels per direction bin and ``ph x pw`` patch of the uint8 image
    ``g`` (cropped to the grid), Prewitt over the frame (``scope="frame"``) or over each patch alone (``"patch"``)."""
    g, per_patch, _, _, bins = _region(g, rows, cols, ph, pw, scope)
    hist = np.empty((rows, cols, 4, DIRECTION_BINS + 1), np.int64)
    _direction_counts(g, ph, pw, per_patch, bins, hist)
    return hist.sum(axis=2).reshape(rows * cols, -1)[:, :DIRECTION_BINS]


def pair_bins(d_h: np.ndarray, d_v: np.ndarray) -> np.ndarray:
    """The kernel's bin (16 = weak) of each Prewitt pair ``(d_h[i], d_v[i])`` (int32 arrays), for the tests."""
    out = np.empty(len(d_h), np.int32)
    _pair_bins(np.ascontiguousarray(d_h, np.int32), np.ascontiguousarray(d_v, np.int32), out)
    return out


def _nearest_map(n: int, parts: int) -> np.ndarray:
    """INTER_NEAREST's source index of each of ``n`` pixels upsampled from ``parts``: ``floor(i * (1 / (n /
    parts)))`` in double, at most ``parts - 1`` (OpenCV's resizeNN)."""
    return np.minimum(np.floor(np.arange(n) * (1.0 / (n / parts))), parts - 1).astype(np.int64)


def _area_is_fast(n: int, parts: int) -> bool:
    """OpenCV's test for its block-sum INTER_AREA (``resizeAreaFast``) along one axis of ``n`` pixels into
    ``parts``: the scale ``1 / (parts / n)`` within DBL_EPSILON of an integer (49 px patches fail it)."""
    scale = 1.0 / (parts / n)
    return abs(scale - round(scale)) < np.finfo(np.float64).eps


def contrast_moments(g: np.ndarray, rows: int, cols: int, ph: int, pw: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(mu2, mu4): float32 central moments per ``ph x pw`` patch of the uint8 image ``g`` (cropped to the grid), as
    float64 (rows * cols,) arrays, bit for bit those of OpenCV's block means (``tamura_opencv.contrast``); None
    where OpenCV would not take its block-sum path (its weighted INTER_AREA is not reproduced here)."""
    if not (_area_is_fast(rows * ph, rows) and _area_is_fast(cols * pw, cols)):
        return None
    g = np.ascontiguousarray(g[: rows * ph, : cols * pw], dtype=np.uint8)
    mean, mu2, mu4 = (np.empty((rows, cols), np.float32) for _ in range(3))
    row, d2, d4 = (np.empty(pw, np.float32) for _ in range(3))
    rmap, cmap = _nearest_map(rows * ph, rows), _nearest_map(cols * pw, cols)
    regular = bool(np.array_equal(rmap, np.arange(rows * ph) // ph)
                   and np.array_equal(cmap, np.arange(cols * pw) // pw))
    _contrast_moments(g, ph, pw, rmap, cmap, regular, row, d2, d4, mean, mu2, mu4)
    return mu2.astype(np.float64).reshape(-1), mu4.astype(np.float64).reshape(-1)
