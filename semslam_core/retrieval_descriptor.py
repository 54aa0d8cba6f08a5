"""Per-keyframe retrieval vectors for revisit detection (beyond the thesis; its 3.1.4 proposes relating locations
"by tracking either unique patches, or a unique ordering of patches").

Channels, each computed once per keyframe and stored as bytes:

- ``orb``: ORB keypoints on the (upscaled) grey frame; quantised into the incremental visual vocabulary they give
  the ``words`` channel (bag of words, tf-idf in the index) and the geometric check's keypoints.
- ``gradient``: a dense grid of gradient-orientation histograms (HOG-like: ``cells`` x ``bins``, each cell
  L2-normalised, then the whole vector), computed with OpenCV Sobel + numpy bincount. The only channel that
  survives 64x32 summer-vs-winter frames (measured; see docs/revisits.md).
- ``hog``: the condition-robust channel: HOG-like regional gradient descriptors (CoHOG's regions with per-region
  normalisation): the frame resized to ``hog_size`` (120x80), 12x12-pixel cells of 9 unsigned orientation bins,
  overlapping 2x2-cell blocks each L2-Hys normalised (clip 0.2), the whole vector unit length. Stored as float16.
  Per-block normalisation makes it invariant to the regional contrast that illumination and season change; the
  index centres it on the map's mean vector (retrieval_index). Measured single-image nordland summer -> winter
  R@1 0.58 (the ``gradient`` grid: 0.36, scikit-image's 64x48 HOG: 0.475; benchmarks/bench_lookup.py).
- ``layout``: the bag of ART categories with their spatial layout: one term per (category, 3x3 cell of the patch
  grid) plus one per category, i.e. the self-growing vocabulary of thesis 4.1.4 placed like the quadrants of
  Fig. 4.7.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .patch_signature import grey_u8


@dataclass(frozen=True)
class FeatureConfig:
    """ORB on small frames: upscale to ``target_width``, small FAST threshold (measured on corridor 160x120)."""

    target_width: int = 320
    n_features: int = 300
    patch_size: int = 31
    fast_threshold: int = 10
    n_levels: int = 4
    scale_factor: float = 1.2
    gradient_size: tuple[int, int] = (64, 48)  # (width, height) the gradient grid is computed on
    gradient_cells: tuple[int, int] = (6, 8)  # (rows, cols): 8x8-pixel cells on 64x48
    gradient_bins: int = 6
    # mean gradient magnitude below this: no vector, no revisit evidence (near-black tunnel frames: nordland's are
    # 2.2-3.6 with grey std ~5, its lit frames 10 and up, the corridor's 21 and up; at 2.0 the dark frames matched
    # each other as the top false positives)
    min_gradient_energy: float = 6.0
    # (width, height) the hog channel is computed on, and the cell side in pixels: 10x6 cells, 9x5 blocks, 1620-d
    # (measured against 128x96 / 8 px, 5940-d: nordland R@1 0.58 vs 0.60, corridor 0.57 vs 0.49)
    hog_size: tuple[int, int] = (120, 80)
    hog_cell: int = 12
    hog_bins: int = 9  # unsigned orientation bins
    hog_clip: float = 0.2  # L2-Hys clipping of the normalised blocks
    # the hog channel's own floor (same units as min_gradient_energy): single-image lookups of dark frames still
    # find dark stretches of the route by it
    hog_min_gradient_energy: float = 2.0

    @property
    def hog_dim(self) -> int:
        by = self.hog_size[1] // self.hog_cell - 1
        bx = self.hog_size[0] // self.hog_cell - 1
        return by * bx * 4 * self.hog_bins


@dataclass
class Features:
    """Keypoints in the original frame's pixel coordinates and their ORB descriptors."""

    points: np.ndarray  # (n, 2) float32
    descriptors: np.ndarray  # (n, 32) uint8

    def __len__(self) -> int:
        return len(self.points)

    def to_bytes(self) -> bytes:
        n = np.array([len(self.points)], np.int32)
        return n.tobytes() + np.ascontiguousarray(self.points, np.float32).tobytes() + \
            np.ascontiguousarray(self.descriptors, np.uint8).tobytes()

    @classmethod
    def from_bytes(cls, data: bytes) -> Features:
        n = int(np.frombuffer(data[:4], np.int32)[0])
        pts = np.frombuffer(data[4 : 4 + 8 * n], np.float32).reshape(n, 2).copy()
        des = np.frombuffer(data[4 + 8 * n : 4 + 8 * n + 32 * n], np.uint8).reshape(n, 32).copy()
        return cls(pts, des)

    @classmethod
    def empty(cls) -> Features:
        return cls(np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8))


def grey_uint8(image: np.ndarray) -> np.ndarray:
    """HxW uint8 grey levels of a frame: the patch signatures' grey (``patch_signature.grey_u8``: BGR(A) converted,
    uint16 scaled by 255/65535) for uint8 / uint16 frames, so every consumer of a frame sees the same levels;
    other dtypes saturated to 0..255."""
    if image.dtype in (np.uint8, np.uint16):
        return grey_u8(image)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    return cv2.convertScaleAbs(image)


class FeatureExtractor:
    """ORB keypoints + the dense gradient grid of one frame. Not thread-safe (one OpenCV ORB object)."""

    def __init__(self, config: FeatureConfig | None = None):
        self.config = c = config or FeatureConfig()
        edge = max(c.patch_size, 3)
        self._orb = cv2.ORB_create(nfeatures=c.n_features, scaleFactor=c.scale_factor, nlevels=c.n_levels,
                                   edgeThreshold=edge, patchSize=c.patch_size, fastThreshold=c.fast_threshold)

    def features(self, image: np.ndarray) -> Features:
        g = grey_uint8(image)
        scale = self.config.target_width / g.shape[1]
        up = cv2.resize(g, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC) if scale != 1 else g
        kps, des = self._orb.detectAndCompute(up, None)
        if des is None or not kps:
            return Features.empty()
        pts = cv2.KeyPoint_convert(kps) / np.float32(scale)  # (n, 2) float32, the keypoints' pt
        return Features(pts, des)

    def gradient(self, image: np.ndarray) -> np.ndarray | None:
        return gradient_grid(image, self.config)

    def hog(self, image: np.ndarray) -> np.ndarray | None:
        return hog_blocks(image, self.config)


def gradient_grid(image: np.ndarray, config: FeatureConfig | None = None) -> np.ndarray | None:
    """HOG-like descriptor: unsigned orientation histograms (magnitude-weighted) over a cell grid, each cell
    L2-normalised, whole vector unit length. ``None`` for a flat (e.g. black) frame."""
    c = config or FeatureConfig()
    g = cv2.resize(grey_uint8(image), c.gradient_size, interpolation=cv2.INTER_AREA).astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=1)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=1)
    mag, ang = cv2.cartToPolar(gx, gy)
    if float(mag.mean()) < c.min_gradient_energy:
        return None
    ang = np.mod(ang, np.pi)
    b = np.minimum((ang * (c.gradient_bins / np.pi)).astype(np.int64), c.gradient_bins - 1)
    H, W = g.shape
    cy, cx = c.gradient_cells
    ys = (np.arange(H) * cy // H)[:, None]
    xs = (np.arange(W) * cx // W)[None, :]
    idx = (ys * cx + xs) * c.gradient_bins + b
    h = np.bincount(idx.ravel(), weights=mag.ravel(), minlength=cy * cx * c.gradient_bins)
    h = h.reshape(cy * cx, c.gradient_bins)
    h /= np.linalg.norm(h, axis=1, keepdims=True) + 1e-6
    v = h.ravel().astype(np.float32)
    return v / np.float32(np.linalg.norm(v) + 1e-9)


def hog_blocks(image: np.ndarray, config: FeatureConfig | None = None) -> np.ndarray | None:
    """Dalal-Triggs HOG of the whole frame (the definition of scikit-image's ``hog``, its test oracle): central
    differences, unsigned orientation hard-binned into ``hog_bins``, magnitude-weighted cell histograms, 2x2-cell
    blocks (stride one cell) L2-Hys normalised, then the whole vector unit length. ``None`` for a flat frame."""
    c = config or FeatureConfig()
    g = cv2.resize(grey_uint8(image), c.hog_size, interpolation=cv2.INTER_LINEAR).astype(np.float32)
    gx = np.zeros_like(g)
    gy = np.zeros_like(g)
    gx[:, 1:-1] = g[:, 2:] - g[:, :-2]
    gy[1:-1, :] = g[2:, :] - g[:-2, :]
    mag = np.hypot(gx, gy)
    # flat (near-black tunnel) frames: the same energy floor as the gradient grid, at this resolution
    if float(mag.mean()) < 2.0 * c.hog_min_gradient_energy * c.gradient_size[0] / c.hog_size[0]:
        return None
    ang = np.rad2deg(np.arctan2(gy, gx)) % 180.0
    b = np.minimum((ang * (c.hog_bins / 180.0)).astype(np.int64), c.hog_bins - 1)
    cy, cx = c.hog_size[1] // c.hog_cell, c.hog_size[0] // c.hog_cell
    H, W = cy * c.hog_cell, cx * c.hog_cell
    cell = (np.arange(H) // c.hog_cell)[:, None] * cx + (np.arange(W) // c.hog_cell)[None, :]
    h = np.bincount((cell * c.hog_bins + b[:H, :W]).ravel(), weights=mag[:H, :W].ravel(),
                    minlength=cy * cx * c.hog_bins).reshape(cy, cx, c.hog_bins)
    blocks = np.concatenate([h[:-1, :-1], h[:-1, 1:], h[1:, :-1], h[1:, 1:]], axis=2)
    blocks /= np.sqrt((blocks * blocks).sum(axis=2, keepdims=True) + 1e-10)
    np.minimum(blocks, c.hog_clip, out=blocks)
    blocks /= np.sqrt((blocks * blocks).sum(axis=2, keepdims=True) + 1e-10)
    v = blocks.ravel().astype(np.float32)
    return v / np.float32(np.linalg.norm(v) + 1e-9)


def layout_terms(category_grid: np.ndarray) -> np.ndarray:
    """Terms of the bag of ART categories with spatial layout: ``category * 10 + cell`` where cell 0 is "anywhere
    in the frame" and 1..9 the 3x3 cell (row-major) of the patch grid the patch lies in (cf. Fig. 4.7)."""
    grid = np.asarray(category_grid)
    rows, cols = grid.shape
    cy = (np.arange(rows) * 3 // rows)[:, None]
    cx = (np.arange(cols) * 3 // cols)[None, :]
    cell = (cy * 3 + cx + 1).ravel()
    cats = grid.ravel().astype(np.int64)
    ok = cats >= 0
    return np.concatenate([cats[ok] * 10, cats[ok] * 10 + cell[ok]])


def terms_to_bytes(terms: np.ndarray) -> bytes:
    return np.ascontiguousarray(terms, np.int64).tobytes()


def terms_from_bytes(data: bytes) -> np.ndarray:
    return np.frombuffer(data, np.int64).copy()


def dense_to_bytes(v: np.ndarray | None) -> bytes:
    return b"" if v is None else np.ascontiguousarray(v, np.float32).tobytes()


def dense_from_bytes(data: bytes) -> np.ndarray | None:
    return np.frombuffer(data, np.float32).copy() if data else None


def half_to_bytes(v: np.ndarray | None) -> bytes:
    """A unit vector as float16 (the hog channel: half the bytes, cosine error ~1e-4)."""
    return b"" if v is None else np.ascontiguousarray(v, np.float16).tobytes()


def half_from_bytes(data: bytes) -> np.ndarray | None:
    return np.frombuffer(data, np.float16).astype(np.float32) if data else None
