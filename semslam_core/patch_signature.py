"""Patch signatures (thesis 4.1.3): Tamura coarseness, contrast and directionality per patch, mapped into [0, 1].

Coarseness, contrast and the direction histograms are fused numba kernels (``tamura_kernels``: one or two passes
over the frame each, the GIL released, issue 16), bit for bit the results of the vectorised OpenCV implementation
they replaced (``tamura_opencv``, the tests' oracle, still used for a grey image that is not uint8). Nothing loops
over pixels in Python. The grey image is uint8: BGR is converted by OpenCV and uint16 is scaled by 255/65535 and
rounded.

**Scope of the neighbourhoods** (``SignatureConfig.tamura_scope``). Coarseness (windows up to 32 px) and
directionality (3x3 Prewitt) look at a pixel's neighbours:

* ``"frame"`` (service default): the operators run over the whole frame, reflected at the frame border, so a
  pixel near a patch edge sees the neighbouring patch (a flat grey patch between 8-px stripes gets coarseness 20.2).
* ``"patch"`` (the thesis: "passing each patch data into the Tamura.m file", 4.1.3): each patch alone, reflected
  at its own border by the operator's reach (the kernels run once per patch). The thesis does not print Tamura.m's
  border rule; reflection (``cv2.BORDER_REFLECT``) is the completion used in both scopes. A patch's signature then
  depends on its own pixels only (the flat patch: coarseness 2.0).

Contrast uses no neighbourhood and is the same in both scopes. ``tests/core/test_core_tamura_reference.py`` checks
both scopes against plain implementations of the equations (the per-patch one cuts every patch out alone).

Where the thesis text is garbled, Tamura, Mori & Yamawaki (1978) is followed:

* **Coarseness** (eq. 4.1-4.7). ``A_k`` is the mean over a ``2^k x 2^k`` window, ``k = 1..5`` (eq. 4.1-4.2 divided
  by ``2^2k``); ``E_k,h = |A_k(x + 2^(k-1), y) - A_k(x - 2^(k-1), y)|`` and likewise vertically (eq. 4.3-4.4, with
  Tamura's absolute value); ``S_best = 2^k`` for the k maximising ``max(E_k,h, E_k,v)`` (eq. 4.5-4.6; ties take
  the smaller k, so a flat region has ``S_best = 2``); ``F_crs`` is the patch mean of ``S_best`` (eq. 4.7). Hence
  ``F_crs`` lies in ``[2, 32]`` exactly.
* **Contrast** (eq. 4.8-4.12). ``F_con = sigma / alpha4^0.25`` with ``alpha4 = mu4 / sigma^4``, i.e.
  ``sigma^2 / mu4^0.25``; a flat patch (``sigma = 0``) has contrast 0. Since ``alpha4 >= 1``, ``F_con <= sigma <=
  127.5`` on 0..255 grey, with equality for a patch that is half 0 and half 255.
* **Directionality** (eq. 4.13-4.18). Prewitt ``dH`` (``[-1 0 1]`` x3 rows) and ``dV`` (``[1 1 1; 0 0 0; -1 -1 -1]``),
  ``|dG| = (|dH| + |dV|) / 2`` (eq. 4.16), ``theta = atan(dV / dH) + pi/2`` in ``[0, pi)`` (Tamura's form of
  eq. 4.17). Only pixels with ``|dG| >= 12`` (Tamura's threshold on 0..255 grey) enter a 16-bin histogram of theta
  with Tamura's bins centred on ``phi_m = m*pi/16`` (bin 0 wraps round ``0 == pi``); the histogram is normalised by
  its count and bins below 0.01 are set to 0 (thesis step 4). Two forms of the value
  (``SignatureConfig.directionality``):

  - ``"tamura"`` (service default): Tamura's ``F_dir = 1 - r * sum_m d(phi_m, phi_p)^2 H_D(m)`` with one peak
    (``n_p = 1``, window = whole histogram), ``d`` the circular angle distance (at most pi/2) and ``r = 4 / pi^2``,
    so it lies in ``[0, 1]``: 1 for a single orientation, about 0.66 for isotropic noise, 0.5 for two equal
    orthogonal orientations; 0 for a patch without edge pixels.
  - ``"spread"`` (the thesis): eq. 4.18 as printed without its stray ``* 0.0001``, ``F_dir = sum_m (phi_m -
    phi_p)^2 H_D(m)`` (linear bin distance), in ``[0, (15 pi / 16)^2]``; it *grows* as directionality falls and is
    0 for a single orientation and for a patch without edges. The thesis' own figures are of this form: Fig. 5.3
    lists directionality values up to 2.23, which Tamura's ``[0, 1]`` form cannot reach.

**Calibration** (``SignatureConfig.calibration``) of the raw ``[F_crs, F_con, F_dir]`` into ``[0, 1]`` (Fuzzy ART
needs it for complement coding):

* ``"ranges"`` (service default): each feature onto its own fixed range, ``(F_crs - 2) / 30``, ``F_con / 127.5``,
  ``F_dir`` as is (clipped). Every feature spreads over [0, 1], so at vigilance 0.885 a category spans a box of
  L1 size ~0.345 over the three, a small fraction of the space: many categories.
* ``"decimal"`` (the thesis): thesis 4.1.4, "each and every value contained within imageTTCellArray will have their
  floating points shifted to the left through the use of the function calibrateinput() until all values are equal
  to or less than 1 before being passed into ART_Complement_Code()". One shift for the whole array: the largest
  value decides. The thesis' Fig. 5.3 values (coarseness <= 32 by definition, contrast 31.6-81.9, directionality
  <= 2.23) need exactly two places, so every value is divided by ``DECIMAL_SHIFT = 100``. The shift is fixed here
  rather than recomputed over the signatures seen so far: a contrast above 100 (only near-binary patches, at most
  127.5) is clipped to 1 instead of shifting every later signature by one more place, which would change what
  every learned category means in the middle of a run. Coarseness then lies in [0.02, 0.32] and directionality
  (spread) in [0, 0.087]: categories are mostly decided by contrast and coarseness, as in the thesis.

Optional extra channels (off by default; thesis 8.3 says three texture features are not enough), by name; they
are computed per patch, are already in [0, 1] and are not affected by the calibration:

* ``"hsv"``: per patch, the circular mean hue as a fraction of the colour circle (OpenCV hue 0..179, 2 degrees per
  step, wraps), mean saturation / 255 and mean value / 255 (3 values).
* ``"wavelet"``: 2-level Haar decomposition (Liu et al. 2007, thesis 2.2.2) of each patch; mean absolute LH, HL, HH
  coefficients per level with ``(a + b - c - d) / 4``-style averaging, so each lies in [0, 127.5] and is scaled by
  127.5 (6 values).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from . import tamura_kernels, tamura_opencv
from .patch_grid import PatchGrid, check_frame, patch_view, to_bgr_uint8
from .tamura_kernels import DIRECTION_BINS

TAMURA_K = (1, 2, 3, 4, 5)  # window sides 2^k
COARSENESS_RANGE = (2.0, 32.0)
CONTRAST_MAX = 127.5
DIRECTION_MIN_BIN = 0.01
WAVELET_MAX = 127.5
DECIMAL_SHIFT = 100.0  # calibrateinput() on the thesis' values: two decimal places (see the module docstring)

CHANNEL_DIMS = {"tamura": 3, "hsv": 3, "wavelet": 6}
TAMURA_SCOPES = ("frame", "patch")
CALIBRATIONS = ("ranges", "decimal")
DIRECTIONALITY_FORMS = ("tamura", "spread")


@dataclass(frozen=True)
class SignatureConfig:
    """What a patch signature is: its channels (``"tamura"``, 3 values, always first when present), where the
    Tamura neighbourhoods run (``tamura_scope``), the directionality form and the calibration into [0, 1]
    (module docstring). The service defaults are the first of each; the thesis is ``("patch", "spread",
    "decimal")``. A Fuzzy ART network is only meaningful with the configuration it learned from."""

    channels: tuple[str, ...] = ("tamura",)
    tamura_scope: str = "frame"
    directionality: str = "tamura"
    calibration: str = "ranges"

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
        for name, value, allowed in (("tamura_scope", self.tamura_scope, TAMURA_SCOPES),
                                     ("directionality", self.directionality, DIRECTIONALITY_FORMS),
                                     ("calibration", self.calibration, CALIBRATIONS)):
            if value not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {value!r}")

    @property
    def dim(self) -> int:
        return sum(CHANNEL_DIMS[c] for c in self.channels)

    def to_dict(self) -> dict:
        """JSON-serialisable form (recorded with a stored ART network; ``from_dict`` inverts it)."""
        return {"channels": list(self.channels), "tamura_scope": self.tamura_scope,
                "directionality": self.directionality, "calibration": self.calibration}

    @classmethod
    def from_dict(cls, d: dict) -> SignatureConfig:
        return cls(tuple(d["channels"]), d["tamura_scope"], d["directionality"], d["calibration"])


def grey_u8(frame: np.ndarray) -> np.ndarray:
    """HxW uint8 grey levels from a grey / BGR(A) uint8 or uint16 frame (uint16 scaled by 255/65535, rounded)."""
    frame = check_frame(frame)
    if frame.dtype == np.uint16:
        frame = cv2.convertScaleAbs(frame, alpha=255.0 / 65535.0)
    if frame.ndim == 3:
        code = cv2.COLOR_BGR2GRAY if frame.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        frame = cv2.cvtColor(np.ascontiguousarray(frame), code)
    return frame


def _as_u8(grey: np.ndarray) -> np.ndarray:
    if grey.dtype == np.uint8:
        return grey
    return cv2.convertScaleAbs(np.asarray(grey, dtype=np.float32))  # rounds and saturates to 0..255


def _crop(image: np.ndarray, grid: PatchGrid) -> np.ndarray:
    ph, pw = grid.patch_shape(image.shape)
    return image[: ph * grid.rows, : pw * grid.cols]


def _patch_means(image: np.ndarray, grid: PatchGrid) -> np.ndarray:
    """Per-patch mean of an HxW map cropped to the grid -> (rows*cols,) float64 (block average, INTER_AREA)."""
    img = np.ascontiguousarray(_crop(image, grid))
    if img.dtype != np.float32:
        img = img.astype(np.float32)
    return cv2.resize(img, (grid.cols, grid.rows), interpolation=cv2.INTER_AREA).astype(np.float64).reshape(-1)


def _check_scope(scope: str) -> None:
    if scope not in TAMURA_SCOPES:
        raise ValueError(f"tamura_scope must be one of {TAMURA_SCOPES}, got {scope!r}")


def coarseness_map_k(grey: np.ndarray, grid: PatchGrid | None = None, scope: str = "frame") -> np.ndarray:
    """Winning k of ``S_best(x, y) = 2^k`` (eq. 4.5-4.6) per pixel of a 0..255 grey image (uint8, or rounded), by
    the kernel of ``tamura_kernels`` (integral image, integer arg-max, ties to the smaller k). ``scope="patch"``
    (needs ``grid``): every patch of the grid alone, reflected at its own border, the image cropped to the grid;
    ``scope="frame"``: the whole image, reflected at its border."""
    _check_scope(scope)
    g = _as_u8(grey)
    if scope == "patch" and grid is None:
        raise ValueError("coarseness_map_k(scope='patch') needs the patch grid")
    if scope == "frame":  # the whole image (not cropped), reflected at its border
        h, w = g.shape
        return 7 - tamura_kernels.coarseness_low_bits(g, 1, 1, h, w, "frame").astype(np.int32)
    ph, pw = grid.patch_shape(g.shape)
    return 7 - tamura_kernels.coarseness_low_bits(g, grid.rows, grid.cols, ph, pw, scope).astype(np.int32)


def coarseness_map(grey: np.ndarray) -> np.ndarray:
    """``S_best(x, y)`` (eq. 4.5-4.6) for every pixel, float32."""
    return np.exp2(coarseness_map_k(grey)).astype(np.float32)


def coarseness(grey: np.ndarray, grid: PatchGrid, scope: str = "frame") -> np.ndarray:
    """Raw Tamura coarseness ``F_crs`` per patch (eq. 4.7), in [2, 32]: the integer per-patch sum of ``S_best``
    (``tamura_kernels.coarseness_sums``, one pass, GIL released) over the patch area."""
    _check_scope(scope)
    ph, pw = grid.patch_shape(grey.shape)
    sums = tamura_kernels.coarseness_sums(_as_u8(grey), grid.rows, grid.cols, ph, pw, scope)
    return sums.reshape(-1).astype(np.float64) / (ph * pw)


def contrast(grey: np.ndarray, grid: PatchGrid) -> np.ndarray:
    """Raw Tamura contrast ``F_con = sigma / (mu4 / sigma^4)^0.25 = mu2 / mu4^0.25`` per patch (eq. 4.8-4.12), in
    [0, 127.5]; 0 for a flat patch. The float32 central moments of OpenCV's block means (relative precision ~1e-5)
    by one kernel (``tamura_kernels.contrast_moments``, GIL released, the same bits); a grey image that is not
    uint8, or a patch size where OpenCV weighs its INTER_AREA, by OpenCV (``tamura_opencv.contrast_moments``).
    Per patch by definition (no neighbourhood)."""
    ph, pw = grid.patch_shape(grey.shape)
    moments = None
    if grey.dtype == np.uint8:
        moments = tamura_kernels.contrast_moments(grey, grid.rows, grid.cols, ph, pw)
    mu2, mu4 = moments if moments is not None else tamura_opencv.contrast_moments(grey, grid)
    out = np.zeros_like(mu2)
    ok = (mu2 > 1e-6) & (mu4 > 0)
    out[ok] = mu2[ok] / mu4[ok] ** 0.25
    return out


def direction_histograms(grey: np.ndarray, grid: PatchGrid, scope: str = "frame") -> np.ndarray:
    """(rows*cols, 16) normalised edge-direction histograms H_D (eq. 4.13-4.17, thesis step 4 bin threshold).

    Per pixel Prewitt over the frame or (``scope="patch"``) over each patch alone reflected by 1 pixel, the bin of
    theta and the ``|dG| >= 12`` test by one table lookup (``tamura_kernels.direction_counts``: the bins of
    ``cv2.phase`` exactly, one pass, GIL released). A grey image that is not uint8 (fractional levels) goes
    through the OpenCV implementation (``tamura_opencv.direction_counts``)."""
    _check_scope(scope)
    ph, pw = grid.patch_shape(grey.shape)
    if grey.dtype == np.uint8:
        counts = tamura_kernels.direction_counts(grey, grid.rows, grid.cols, ph, pw, scope)
    else:
        counts = tamura_opencv.direction_counts(grey, grid, scope)
    return normalised_histograms(counts)


def normalised_histograms(counts: np.ndarray) -> np.ndarray:
    """Direction-bin counts per patch -> H_D: divided by the patch's edge-pixel count, bins below 0.01 set to 0
    (thesis step 4); all 0 for a patch without edge pixels."""
    hist = np.asarray(counts, dtype=np.float64)
    total = hist.sum(axis=1, keepdims=True)
    hist = np.divide(hist, total, out=np.zeros_like(hist), where=total > 0)
    hist[hist < DIRECTION_MIN_BIN] = 0.0
    return hist


_BIN_DIST2: dict[str, np.ndarray] = {}


def _bin_distance2(form: str = "tamura") -> np.ndarray:
    """(16, 16) squared angle distance between bin centres ``m * pi / 16``: circular (at most (pi/2)^2) for
    ``"tamura"``, linear (at most (15 pi/16)^2, eq. 4.18 as printed) for ``"spread"``."""
    out = _BIN_DIST2.get(form)
    if out is None:
        idx = np.arange(DIRECTION_BINS)
        diff = np.abs(idx[:, None] - idx[None, :])
        if form == "tamura":
            diff = np.minimum(diff, DIRECTION_BINS - diff)
        out = _BIN_DIST2[form] = (diff * (math.pi / DIRECTION_BINS)) ** 2
    return out


def directionality_from_histograms(hist: np.ndarray, form: str = "tamura") -> np.ndarray:
    """``"tamura"``: ``F_dir = 1 - (4/pi^2) sum_m d(phi_m, phi_p)^2 H_D(m)`` (eq. 4.18 after Tamura), 0 without
    edge pixels; ``"spread"``: ``sum_m (phi_m - phi_p)^2 H_D(m)`` (eq. 4.18 as printed), 0 without edge pixels."""
    if form not in DIRECTIONALITY_FORMS:
        raise ValueError(f"directionality must be one of {DIRECTIONALITY_FORMS}, got {form!r}")
    peak = np.argmax(hist, axis=1)
    spread = np.einsum("pm,pm->p", _bin_distance2(form)[peak], hist)
    if form == "spread":
        return spread
    out = 1.0 - (4.0 / math.pi**2) * spread
    out[hist.sum(axis=1) <= 0] = 0.0
    return np.clip(out, 0.0, 1.0)


def directionality(grey: np.ndarray, grid: PatchGrid, scope: str = "frame", form: str = "tamura") -> np.ndarray:
    """Tamura directionality per patch (eq. 4.13-4.18): in [0, 1] (``"tamura"``) or the thesis' spread."""
    return directionality_from_histograms(direction_histograms(grey, grid, scope), form)


def tamura_raw(grey: np.ndarray, grid: PatchGrid, scope: str = "frame", directionality_form: str = "tamura"
               ) -> np.ndarray:
    """(rows*cols, 3) raw [F_crs, F_con, F_dir] per patch of a 0..255 grey image."""
    g = _as_u8(grey)
    return np.stack([coarseness(g, grid, scope), contrast(g, grid), directionality(g, grid, scope,
                                                                                   directionality_form)], axis=1)


def scale_tamura(raw: np.ndarray) -> np.ndarray:
    """Calibration ``"ranges"``: raw [F_crs, F_con, F_dir] onto [0, 1] by the fixed ranges [2, 32], [0, 127.5],
    [0, 1] (clipped)."""
    lo = np.array([COARSENESS_RANGE[0], 0.0, 0.0])
    span = np.array([COARSENESS_RANGE[1] - COARSENESS_RANGE[0], CONTRAST_MAX, 1.0])
    return np.clip((np.asarray(raw, dtype=np.float64) - lo) / span, 0.0, 1.0)


def decimal_shift(raw: np.ndarray) -> np.ndarray:
    """Calibration ``"decimal"`` (thesis 4.1.4, ``calibrateinput``): every value divided by ``DECIMAL_SHIFT``
    (two decimal places), clipped to [0, 1]."""
    return np.clip(np.asarray(raw, dtype=np.float64) / DECIMAL_SHIFT, 0.0, 1.0)


def calibrate(raw: np.ndarray, calibration: str = "ranges") -> np.ndarray:
    """Raw [F_crs, F_con, F_dir] rows into [0, 1] by the named calibration (module docstring)."""
    if calibration == "ranges":
        return scale_tamura(raw)
    if calibration == "decimal":
        return decimal_shift(raw)
    raise ValueError(f"calibration must be one of {CALIBRATIONS}, got {calibration!r}")


def hsv_means(frame: np.ndarray, grid: PatchGrid) -> np.ndarray:
    """(rows*cols, 3) circular mean hue / 180, mean saturation / 255, mean value / 255 per patch, in [0, 1]."""
    bgr = to_bgr_uint8(frame)
    ph, pw = grid.patch_shape(bgr.shape)
    hsv = cv2.cvtColor(np.ascontiguousarray(bgr[: ph * grid.rows, : pw * grid.cols]), cv2.COLOR_BGR2HSV)
    hue = np.ascontiguousarray(hsv[:, :, 0])
    cos_m = _patch_means(cv2.LUT(hue, _HUE_COS), grid)  # hue 0..179 is 2 degrees per step
    sin_m = _patch_means(cv2.LUT(hue, _HUE_SIN), grid)
    h = np.mod(np.arctan2(sin_m, cos_m), 2 * math.pi) / (2 * math.pi)
    sv = cv2.resize(hsv[:, :, 1:].astype(np.float32), (grid.cols, grid.rows), interpolation=cv2.INTER_AREA)
    s = sv[:, :, 0].astype(np.float64).reshape(-1) / 255.0
    v = sv[:, :, 1].astype(np.float64).reshape(-1) / 255.0
    return np.clip(np.stack([h, s, v], axis=1), 0.0, 1.0)


_HUE_COS = np.cos(np.arange(256, dtype=np.float64) * math.pi / 90.0).astype(np.float32)
_HUE_SIN = np.sin(np.arange(256, dtype=np.float64) * math.pi / 90.0).astype(np.float32)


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
    """(rows*cols, config.dim) patch signatures in [0, 1], row-major patch order, as ``config`` defines them."""
    config = config or SignatureConfig()
    grey = grey_u8(frame)
    grid.patch_shape(grey.shape)
    parts = []
    for ch in config.channels:
        if ch == "tamura":
            raw = tamura_raw(grey, grid, config.tamura_scope, config.directionality)
            parts.append(calibrate(raw, config.calibration))
        elif ch == "hsv":
            parts.append(hsv_means(frame, grid))
        elif ch == "wavelet":
            parts.append(haar_energies(grey, grid))
    return np.ascontiguousarray(np.concatenate(parts, axis=1), dtype=np.float64)
