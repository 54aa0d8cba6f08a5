"""Patch signatures (thesis 4.1.3): Tamura coarseness, contrast and directionality per patch, scaled to [0, 1].

Everything is computed for the whole frame at once (box filters / Prewitt over the frame, then per-patch
reductions by reshape or ``np.bincount``); nothing loops over pixels in Python. Neighbourhoods of pixels near a
patch edge therefore see the neighbouring patch's pixels (the thesis ran Tamura.m on each patch separately); the
frame border is reflected.

Where the thesis text is garbled, Tamura, Mori & Yamawaki (1978) is followed:

* **Coarseness** (eq. 4.1-4.7). ``A_k`` is the mean over a ``2^k x 2^k`` window, ``k = 1..5`` (eq. 4.1-4.2 divided
  by ``2^2k``); ``E_k,h = |A_k(x + 2^(k-1), y) - A_k(x - 2^(k-1), y)|`` and likewise vertically (eq. 4.3-4.4, with
  Tamura's absolute value); ``S_best = 2^k`` for the k maximising ``max(E_k,h, E_k,v)`` (eq. 4.5-4.6; ties take
  the smaller k, so a flat region has ``S_best = 2``); ``F_crs`` is the patch mean of ``S_best`` (eq. 4.7). Hence
  ``F_crs`` lies in ``[2, 32]`` exactly, and is scaled as ``(F_crs - 2) / 30``.
* **Contrast** (eq. 4.8-4.12). ``F_con = sigma / alpha4^0.25`` with ``alpha4 = mu4 / sigma^4``, i.e.
  ``sigma^2 / mu4^0.25``; a flat patch (``sigma = 0``) has contrast 0. Since ``alpha4 >= 1``, ``F_con <= sigma <=
  127.5`` on 0..255 grey, with equality for a patch that is half 0 and half 255; scaled as ``F_con / 127.5``.
* **Directionality** (eq. 4.13-4.18). Prewitt ``dH`` (``[-1 0 1]`` x3 rows) and ``dV`` (``[1 1 1; 0 0 0; -1 -1 -1]``),
  ``|dG| = (|dH| + |dV|) / 2`` (eq. 4.16), ``theta = atan(dV / dH) + pi/2`` in ``[0, pi)`` (Tamura's form of
  eq. 4.17). Only pixels with ``|dG| >= 12`` (Tamura's threshold on 0..255 grey) enter a 16-bin histogram of theta
  with Tamura's bins centred on ``k*pi/16`` (bin 0 wraps round ``0 == pi``); the histogram is normalised by its
  count and bins below 0.01 are set to 0 (thesis step 4). The thesis' eq. 4.18 (with its stray ``* 0.0001``) is
  Tamura's peak spread ``sum_m (phi_m - phi_p)^2 H_D(m)`` around the highest bin ``phi_p``, which *grows* as
  directionality falls; following Tamura, ``F_dir = 1 - r * sum_m d(phi_m, phi_p)^2 H_D(m)`` with one peak
  (``n_p = 1``, window = whole histogram), ``d`` the circular angle distance (orientations wrap at pi, at most
  pi/2), and ``r = 4 / pi^2`` so ``F_dir`` lies in ``[0, 1]`` by definition: 1 for a single orientation, about 0.66
  for isotropic noise, 0.5 for two equal orthogonal orientations; a patch without edge pixels has ``F_dir = 0``.
  No scaling is needed.

The thesis' ``calibrateinput()`` shifted decimal points until every value was <= 1, which depends on the data seen
so far; here each raw feature is mapped into [0, 1] by the FIXED ranges above (values clipped), so an ART category
means the same texture across a long run and across restarts.

Optional extra channels (off by default; thesis 8.3 says three texture features are not enough), by name:

* ``"hsv"``: per patch, circular mean hue / 180 degrees (OpenCV hue 0..179 wraps), mean saturation / 255, mean
  value / 255 (3 values).
* ``"wavelet"``: 2-level Haar decomposition (Liu et al. 2007, thesis 2.2.2) of each patch; mean absolute LH, HL, HH
  coefficients per level with ``(a + b - c - d) / 4``-style averaging, so each lies in [0, 127.5] and is scaled by
  127.5 (6 values).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .patch_grid import PatchGrid, patch_view, to_bgr_uint8, to_grey

TAMURA_K = (1, 2, 3, 4, 5)  # window sides 2^k
COARSENESS_RANGE = (2.0, 32.0)
CONTRAST_MAX = 127.5
DIRECTION_BINS = 16
DIRECTION_THRESHOLD = 12.0
DIRECTION_MIN_BIN = 0.01
WAVELET_MAX = 127.5

CHANNEL_DIMS = {"tamura": 3, "hsv": 3, "wavelet": 6}

_PREWITT_H = np.array([[-1, 0, 1], [-1, 0, 1], [-1, 0, 1]], dtype=np.float32)
_PREWITT_V = np.array([[1, 1, 1], [0, 0, 0], [-1, -1, -1]], dtype=np.float32)


@dataclass(frozen=True)
class SignatureConfig:
    """Which channels make up a patch signature; ``"tamura"`` (3 values) always comes first when present."""

    channels: tuple[str, ...] = ("tamura",)

    def __post_init__(self) -> None:
        chans = tuple(self.channels)
        object.__setattr__(self, "channels", chans)
        if not chans:
            raise ValueError("SignatureConfig needs at least one channel")
        unknown = [c for c in chans if c not in CHANNEL_DIMS]
        if unknown:
            raise ValueError(f"unknown signature channel(s) {unknown}; known: {sorted(CHANNEL_DIMS)}")
        if len(set(chans)) != len(chans):
            raise ValueError(f"duplicate signature channel in {chans}")

    @property
    def dim(self) -> int:
        return sum(CHANNEL_DIMS[c] for c in self.channels)


def _patch_means(image: np.ndarray, grid: PatchGrid) -> np.ndarray:
    """Per-patch mean of a (cropped) HxW map -> (rows*cols,)."""
    ph, pw = grid.patch_shape(image.shape)
    view = image[: ph * grid.rows, : pw * grid.cols].reshape(grid.rows, ph, grid.cols, pw)
    return view.mean(axis=(1, 3), dtype=np.float64).reshape(-1)


def coarseness_map(grey: np.ndarray) -> np.ndarray:
    """``S_best(x, y)`` (eq. 4.5-4.6) for every pixel: 2^k of the window size with the largest E_k (eq. 4.1-4.4)."""
    h, w = grey.shape
    pad = 2 ** (TAMURA_K[-1] - 1)
    padded = cv2.copyMakeBorder(grey, pad, pad, pad, pad, cv2.BORDER_REFLECT)
    best_e = np.full((h, w), -1.0, dtype=np.float32)
    best_s = np.empty((h, w), dtype=np.float32)
    for k in TAMURA_K:
        side = 2**k
        half = side // 2
        a = cv2.boxFilter(padded, -1, (side, side), normalize=True, borderType=cv2.BORDER_REFLECT)
        core = a[pad - half : pad + h + half, pad - half : pad + w + half]
        e_h = cv2.absdiff(core[half : half + h, 2 * half :], core[half : half + h, : w])
        e_v = cv2.absdiff(core[2 * half :, half : half + w], core[:h, half : half + w])
        e = cv2.max(e_h, e_v)
        better = e > best_e
        best_e = cv2.max(best_e, e)
        best_s[better] = side
    return best_s


def coarseness(grey: np.ndarray, grid: PatchGrid) -> np.ndarray:
    """Raw Tamura coarseness ``F_crs`` per patch (eq. 4.7), in [2, 32]."""
    return _patch_means(coarseness_map(grey), grid)


def contrast(grey: np.ndarray, grid: PatchGrid) -> np.ndarray:
    """Raw Tamura contrast ``F_con = sigma / (mu4 / sigma^4)^0.25`` per patch (eq. 4.8-4.12), in [0, 127.5]."""
    ph, pw = grid.patch_shape(grey.shape)
    x = grey[: ph * grid.rows, : pw * grid.cols].reshape(grid.rows, ph, grid.cols, pw).astype(np.float64)
    mean = x.mean(axis=(1, 3), keepdims=True)
    d2 = x - mean
    d2 *= d2
    mu2 = d2.mean(axis=(1, 3)).reshape(-1)
    d2 *= d2
    mu4 = d2.mean(axis=(1, 3)).reshape(-1)
    out = np.zeros_like(mu2)
    ok = (mu2 > 1e-9) & (mu4 > 0)
    out[ok] = mu2[ok] / mu4[ok] ** 0.25
    return out


def direction_histograms(grey: np.ndarray, grid: PatchGrid) -> np.ndarray:
    """(rows*cols, 16) normalised edge-direction histograms H_D (eq. 4.13-4.17, thesis step 4 bin threshold)."""
    ph, pw = grid.patch_shape(grey.shape)
    g = np.ascontiguousarray(grey[: ph * grid.rows, : pw * grid.cols])
    d_h = cv2.filter2D(g, -1, _PREWITT_H, borderType=cv2.BORDER_REFLECT)
    d_v = cv2.filter2D(g, -1, _PREWITT_V, borderType=cv2.BORDER_REFLECT)
    mag = (np.abs(d_h) + np.abs(d_v)) * 0.5
    # theta = atan(dV/dH) + pi/2 == (atan2(dV, dH) + pi/2) mod pi; Tamura's bin k covers theta in
    # [(2k-1) pi/2n, (2k+1) pi/2n), so bin = floor(theta * n / pi + 1/2) mod n.
    phase = cv2.phase(d_h, d_v)  # atan2(dV, dH) in [0, 2 pi)
    n = DIRECTION_BINS
    bins = (phase * np.float32(n / math.pi) + np.float32(n / 2 + 0.5)).astype(np.int32) % n
    n_patches = grid.n_patches
    pid = _patch_ids(grid, ph, pw)
    keys = pid * n + bins
    keys[mag < DIRECTION_THRESHOLD] = n_patches * n
    counts = np.bincount(keys.ravel(), minlength=n_patches * n + 1)[: n_patches * n]
    hist = counts.reshape(n_patches, n).astype(np.float64)
    total = hist.sum(axis=1, keepdims=True)
    hist = np.divide(hist, total, out=np.zeros_like(hist), where=total > 0)
    hist[hist < DIRECTION_MIN_BIN] = 0.0
    return hist


_PID_CACHE: dict[tuple[int, int, int, int], np.ndarray] = {}


def _patch_ids(grid: PatchGrid, ph: int, pw: int) -> np.ndarray:
    key = (grid.rows, grid.cols, ph, pw)
    pid = _PID_CACHE.get(key)
    if pid is None:
        r = np.repeat(np.arange(grid.rows, dtype=np.int32), ph)
        c = np.repeat(np.arange(grid.cols, dtype=np.int32), pw)
        pid = r[:, None] * grid.cols + c[None, :]
        if len(_PID_CACHE) > 16:
            _PID_CACHE.clear()
        _PID_CACHE[key] = pid
    return pid


_BIN_DIST2 = None


def _bin_distance2() -> np.ndarray:
    """(16, 16) squared circular angle distance between bin centres (at most (pi/2)^2)."""
    global _BIN_DIST2
    if _BIN_DIST2 is None:
        idx = np.arange(DIRECTION_BINS)
        diff = np.abs(idx[:, None] - idx[None, :])
        diff = np.minimum(diff, DIRECTION_BINS - diff)
        _BIN_DIST2 = (diff * (math.pi / DIRECTION_BINS)) ** 2
    return _BIN_DIST2


def directionality_from_histograms(hist: np.ndarray) -> np.ndarray:
    """``F_dir = 1 - (4/pi^2) sum_m d(phi_m, phi_p)^2 H_D(m)`` (eq. 4.18 after Tamura); 0 without edge pixels."""
    peak = np.argmax(hist, axis=1)
    spread = np.einsum("pm,pm->p", _bin_distance2()[peak], hist)
    out = 1.0 - (4.0 / math.pi**2) * spread
    out[hist.sum(axis=1) <= 0] = 0.0
    return np.clip(out, 0.0, 1.0)


def directionality(grey: np.ndarray, grid: PatchGrid) -> np.ndarray:
    """Tamura directionality per patch (eq. 4.13-4.18 after Tamura 1978), in [0, 1]."""
    return directionality_from_histograms(direction_histograms(grey, grid))


def tamura_raw(grey: np.ndarray, grid: PatchGrid) -> np.ndarray:
    """(rows*cols, 3) raw [F_crs, F_con, F_dir] per patch."""
    return np.stack([coarseness(grey, grid), contrast(grey, grid), directionality(grey, grid)], axis=1)


def scale_tamura(raw: np.ndarray) -> np.ndarray:
    """Map raw [F_crs, F_con, F_dir] into [0, 1] by the fixed ranges [2, 32], [0, 127.5], [0, 1] (clipped)."""
    lo = np.array([COARSENESS_RANGE[0], 0.0, 0.0])
    span = np.array([COARSENESS_RANGE[1] - COARSENESS_RANGE[0], CONTRAST_MAX, 1.0])
    return np.clip((np.asarray(raw, dtype=np.float64) - lo) / span, 0.0, 1.0)


def hsv_means(frame: np.ndarray, grid: PatchGrid) -> np.ndarray:
    """(rows*cols, 3) circular mean hue / 180, mean saturation / 255, mean value / 255 per patch, in [0, 1]."""
    bgr = to_bgr_uint8(frame)
    ph, pw = grid.patch_shape(bgr.shape)
    hsv = cv2.cvtColor(np.ascontiguousarray(bgr[: ph * grid.rows, : pw * grid.cols]), cv2.COLOR_BGR2HSV)
    hue = hsv[:, :, 0].astype(np.float32) * np.float32(math.pi / 90.0)  # 0..179 -> 0..2 pi
    cos_m = _patch_means(np.cos(hue), grid)
    sin_m = _patch_means(np.sin(hue), grid)
    h = np.mod(np.arctan2(sin_m, cos_m), 2 * math.pi) / (2 * math.pi)
    s = _patch_means(hsv[:, :, 1], grid) / 255.0
    v = _patch_means(hsv[:, :, 2], grid) / 255.0
    return np.clip(np.stack([h, s, v], axis=1), 0.0, 1.0)


def haar_energies(grey: np.ndarray, grid: PatchGrid, levels: int = 2) -> np.ndarray:
    """(rows*cols, 3*levels) mean |LH|, |HL|, |HH| Haar coefficients per level and patch, scaled to [0, 1]."""
    patches = patch_view(grey, grid)  # (R, C, ph, pw)
    ph, pw = patches.shape[2], patches.shape[3]
    m = 2**levels
    if ph < m or pw < m:
        raise ValueError(f"patches of {pw}x{ph} pixels are too small for a {levels}-level Haar decomposition")
    ll = patches[:, :, : ph - ph % m, : pw - pw % m].astype(np.float32)
    out = []
    for _ in range(levels):
        a = ll[:, :, 0::2, 0::2]
        b = ll[:, :, 0::2, 1::2]
        c = ll[:, :, 1::2, 0::2]
        d = ll[:, :, 1::2, 1::2]
        lh = (a + b - c - d) * 0.25
        hl = (a - b + c - d) * 0.25
        hh = (a - b - c + d) * 0.25
        for band in (lh, hl, hh):
            out.append(np.abs(band).mean(axis=(2, 3), dtype=np.float64).reshape(-1))
        ll = (a + b + c + d) * 0.25
    return np.clip(np.stack(out, axis=1) / WAVELET_MAX, 0.0, 1.0)


def patch_signatures(frame: np.ndarray, grid: PatchGrid, config: SignatureConfig | None = None) -> np.ndarray:
    """(rows*cols, config.dim) patch signatures in [0, 1], row-major patch order, fixed scaling ranges."""
    config = config or SignatureConfig()
    grey = to_grey(frame)
    grid.patch_shape(grey.shape)
    parts = []
    for ch in config.channels:
        if ch == "tamura":
            parts.append(scale_tamura(tamura_raw(grey, grid)))
        elif ch == "hsv":
            parts.append(hsv_means(frame, grid))
        elif ch == "wavelet":
            parts.append(haar_energies(grey, grid))
    return np.ascontiguousarray(np.concatenate(parts, axis=1), dtype=np.float64)
