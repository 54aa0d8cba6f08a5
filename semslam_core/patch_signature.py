"""Patch signatures (thesis 4.1.3): Tamura coarseness, contrast and directionality per patch, mapped into [0, 1].

Everything is vectorised with OpenCV (window sums, Prewitt filters, phase), followed by per-patch reductions (block
means by ``cv2.resize`` INTER_AREA, per-patch histograms by one ``cv2.calcHist`` over ``patch * 32 + bin`` keys).
Nothing loops over pixels in Python. The grey image is uint8: BGR is converted by OpenCV and uint16 is scaled by
255/65535 and rounded.

**Scope of the neighbourhoods** (``SignatureConfig.tamura_scope``). Coarseness (windows up to 32 px) and
directionality (3x3 Prewitt) look at a pixel's neighbours:

* ``"frame"`` (service default): the operators run over the whole frame, reflected at the frame border, so a
  pixel near a patch edge sees the neighbouring patch (a flat grey patch between 8-px stripes gets coarseness 20.2).
* ``"patch"`` (the thesis: "passing each patch data into the Tamura.m file", 4.1.3): each patch alone. The
  patches are laid out in one mosaic, each reflected at its own border by the operator's reach (``_tile_canvas``);
  the same vectorised code then runs over the mosaic and the tile interiors are read back (``_tiles_to_frame``).
  The thesis does not print Tamura.m's border rule; reflection (``cv2.BORDER_REFLECT``) is the completion used in
  both scopes. A patch's signature then depends on its own pixels only (the flat patch: coarseness 2.0).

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
import threading
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.lib.stride_tricks import as_strided

from .patch_grid import PatchGrid, check_frame, patch_view, to_bgr_uint8

TAMURA_K = (1, 2, 3, 4, 5)  # window sides 2^k
COARSENESS_RANGE = (2.0, 32.0)
CONTRAST_MAX = 127.5
DIRECTION_BINS = 16
DIRECTION_THRESHOLD = 12.0
DIRECTION_MIN_BIN = 0.01
WAVELET_MAX = 127.5
DECIMAL_SHIFT = 100.0  # calibrateinput() on the thesis' values: two decimal places (see the module docstring)

CHANNEL_DIMS = {"tamura": 3, "hsv": 3, "wavelet": 6}
TAMURA_SCOPES = ("frame", "patch")
CALIBRATIONS = ("ranges", "decimal")
DIRECTIONALITY_FORMS = ("tamura", "spread")
COARSENESS_PAD = 2 ** TAMURA_K[-1]  # reach of the largest coarseness window pair
DIRECTION_PAD = 1  # reach of the 3x3 Prewitt operators

_PREWITT_H = np.array([[-1, 0, 1], [-1, 0, 1], [-1, 0, 1]], dtype=np.float32)
_PREWITT_V = np.array([[1, 1, 1], [0, 0, 0], [-1, -1, -1]], dtype=np.float32)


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


def _check_scope(scope: str) -> None:
    if scope not in TAMURA_SCOPES:
        raise ValueError(f"tamura_scope must be one of {TAMURA_SCOPES}, got {scope!r}")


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
    """Winning k of ``S_best(x, y) = 2^k`` (eq. 4.5-4.6) per pixel of a 0..255 grey image (uint8, or rounded).

    Window sums ``S_k`` (eq. 4.1-4.2) are built by doubling, ``S_k = S_(k-1) + shifted copies``, from a frame
    reflected by 32 pixels, so they are exact integers. For pixel ``(x, y)`` and ``h = 2^(k-1)``:
    ``E_k,h = |S_k(x, y-h) - S_k(x - 2^k, y-h)| / 4^k`` (right window [x, x+2^k) against the left one) and
    ``E_k,v`` likewise (eq. 4.3-4.4). To take the arg-max over k in one running ``max`` the value is encoded as
    ``E_k * 4^5 * 8 + (7 - k)`` (exact in float32: < 2^22), so equal E prefer the smaller k.
    ``scope="patch"`` (needs ``grid``): every patch of the grid alone, reflected at its own border; the image is
    cropped to the grid."""
    g = _as_u8(grey)
    if scope == "patch":
        if grid is None:
            raise ValueError("coarseness_map_k(scope='patch') needs the patch grid")
        g = _crop(g, grid)
    return 7 - _coarseness_low_bits_scoped(g, grid, scope)


def coarseness_map(grey: np.ndarray) -> np.ndarray:
    """``S_best(x, y)`` (eq. 4.5-4.6) for every pixel, float32."""
    return np.exp2(coarseness_map_k(grey)).astype(np.float32)


def coarseness(grey: np.ndarray, grid: PatchGrid, scope: str = "frame") -> np.ndarray:
    """Raw Tamura coarseness ``F_crs`` per patch (eq. 4.7), in [2, 32]: per-patch counts of each winning k."""
    ph, pw = grid.patch_shape(grey.shape)
    low = _coarseness_low_bits_scoped(_crop(_as_u8(grey), grid), grid, scope)
    keys = _WS.get("ckeys", low.shape, np.uint16)
    np.copyto(keys, low, casting="unsafe")
    cv2.add(_patch_keys(grid, ph, pw), keys, dst=keys)  # patch * 32 + (7 - k)
    n_keys = grid.n_patches * 2 * DIRECTION_BINS
    counts = cv2.calcHist([keys], [0], None, [n_keys], [0, n_keys]).reshape(grid.n_patches, -1)[:, :8]
    sizes = np.exp2(7.0 - np.arange(8, dtype=np.float64))  # low bits l -> S_best = 2^(7 - l)
    return (counts.astype(np.float64) @ sizes) / (ph * pw)


def contrast(grey: np.ndarray, grid: PatchGrid) -> np.ndarray:
    """Raw Tamura contrast ``F_con = sigma / (mu4 / sigma^4)^0.25`` per patch (eq. 4.8-4.12), in [0, 127.5].

    Central moments from block averages (``cv2.resize`` INTER_AREA, float32): patch mean, then the means of
    ``(x - mean)^2`` and of its square (relative precision ~1e-5). Per patch by definition (no neighbourhood)."""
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


def direction_histograms(grey: np.ndarray, grid: PatchGrid, scope: str = "frame") -> np.ndarray:
    """(rows*cols, 16) normalised edge-direction histograms H_D (eq. 4.13-4.17, thesis step 4 bin threshold).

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
    hist = counts.astype(np.float64)
    total = hist.sum(axis=1, keepdims=True)
    hist = np.divide(hist, total, out=np.zeros_like(hist), where=total > 0)
    hist[hist < DIRECTION_MIN_BIN] = 0.0
    return hist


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
