"""Comparison of two semantic descriptors (thesis 4.1.7): size, quadrant and relationship differences, 0..100.

* **Size** (eq. 4.21). The printed formula ``|min(S_p, S_c) / max(S_p, S_c) * 100|`` is a *similarity* (100 for
  equal sizes), while the text says the value grows with the difference; implemented is the difference it means,
  ``100 - min / max * 100``. "Size" of a frame is the total number of patches in its clusters: 4.1.6 measures a
  cluster's size in patches ("clusters which have a size of 1 image patch") and eq. 4.21 takes one size per image,
  so the image's size is the sum over its (non-trivial) clusters, i.e. how much of the frame is organised into
  clusters. (The number of clusters is already what steps 1 of the quadrant and relationship comparisons use.)
* **Quadrant** (4.1.7.1, eq. 4.22-4.26). The smaller cluster set S (ties: the previous frame) against the larger L:
  Euclidean distances between their quadrant coordinates (1..3 x 1..3; ``scipy.spatial.distance.cdist`` is the
  S-by-L block of the thesis' ``squareform(pdist(...))``, eq. 4.25), then each row of S in order claims the lowest
  distance among the columns of L not yet claimed (step 4; ties take the lowest column); the difference is
  ``mean(claimed distances) / sqrt(8) * 100`` (eq. 4.26; the thesis prints sqrt(8) as 2.8284).
* **Relationship** (4.1.7.1 second part, eq. 4.27-4.28). Over the claimed pairs ``(s_j, l_c(j))``: for every two
  claimed pairs j != k, the tag of ``s_j`` relative to ``s_k`` against the tag of ``l_c(j)`` relative to
  ``l_c(k)``, both as angles (Fig. 4.13, 45 degree steps), wrapped difference
  ``|((a1 - a2 + 180) mod 360) - 180|`` in 0..180 (eq. 4.27); the difference is ``mean / 180 * 100``.

Edge cases (the thesis leaves them undefined): both frames without clusters -> (0, 0, 0) (nothing differs);
exactly one side without clusters -> (100, 100, 100) (nothing can be matched); when fewer than two pairs are
claimed (the smaller side has a single cluster, which has no relations) the relationship difference is 0: no
claimed relation disagrees, and the missing clusters already show in the size difference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist

from .semantic_descriptor import SemanticDescriptor, tag_angles

MAX_QUADRANT_DISTANCE = math.sqrt(8.0)  # (1, 1) to (3, 3); the thesis' 2.8284


@dataclass(frozen=True)
class Differences:
    size: float
    quadrant: float
    relationship: float
    category: float | None = None  # only in the resolver's "category" mode (``category_difference``)

    def as_array(self) -> np.ndarray:
        """(3,) [size, quadrant, relationship]; (4,) with the category difference appended when it is set."""
        vals = [self.size, self.quadrant, self.relationship]
        if self.category is not None:
            vals.append(self.category)
        return np.array(vals, dtype=np.float64)

    def to_dict(self) -> dict:
        d = {"size": self.size, "quadrant": self.quadrant, "relationship": self.relationship}
        if self.category is not None:
            d["category"] = self.category
        return d


def size_difference(size_p: float, size_c: float) -> float:
    """``100 - min / max * 100`` (the difference eq. 4.21 means); 0 when both are 0."""
    hi = max(size_p, size_c)
    if hi <= 0:
        return 0.0
    return float(100.0 - min(size_p, size_c) / hi * 100.0)


def greedy_claim(distances: np.ndarray) -> np.ndarray:
    """Step 4 of 4.1.7.1: each row in order claims its lowest-distance column not yet claimed -> column per row."""
    d = np.array(distances, dtype=np.float64, copy=True)
    n_rows, n_cols = d.shape
    if n_rows > n_cols:
        raise ValueError("greedy claim needs rows <= columns (the smaller cluster set as rows)")
    claimed = np.empty(n_rows, dtype=np.int64)
    for j in range(n_rows):
        k = int(np.argmin(d[j]))
        claimed[j] = k
        d[:, k] = np.inf
    return claimed


def angle_difference(a1: np.ndarray, a2: np.ndarray) -> np.ndarray:
    """Eq. 4.27: ``|((a1 - a2 + 180) mod 360) - 180|`` in degrees, 0..180."""
    return np.abs(np.mod(np.asarray(a1) - np.asarray(a2) + 180.0, 360.0) - 180.0)


def compare(previous: SemanticDescriptor, current: SemanticDescriptor) -> Differences:
    """Size, quadrant and relationship differences (0..100) of ``current`` against ``previous`` (thesis 4.1.7)."""
    n_p, n_c = previous.n_clusters, current.n_clusters
    if n_p == 0 and n_c == 0:
        return Differences(0.0, 0.0, 0.0)
    if n_p == 0 or n_c == 0:
        return Differences(100.0, 100.0, 100.0)
    size = size_difference(previous.clustered_patches, current.clustered_patches)
    small, large = (previous, current) if n_p <= n_c else (current, previous)
    dist = cdist(small.quadrants(), large.quadrants())
    claimed = greedy_claim(dist)
    quad = float(dist[np.arange(len(claimed)), claimed].mean() / MAX_QUADRANT_DISTANCE * 100.0)
    quad = min(100.0, quad)
    k = len(claimed)
    if k < 2:
        rel = 0.0
    else:
        rs = np.asarray(small.relations)
        rl = np.asarray(large.relations)[np.ix_(claimed, claimed)]
        off = ~np.eye(k, dtype=bool)
        diffs = angle_difference(tag_angles(rs[off]), tag_angles(rl[off]))
        rel = float(diffs.mean() / 180.0 * 100.0)
    return Differences(size, quad, rel)


# ---------------------------------------------------------------------------------------------------------------
# Beyond the thesis: a category difference that survives category flicker (see location_resolver, mode "category").
#
# The thesis compares only the layout of clusters, never what they are (ch. 7 observations 1-2 and 8.3 ask for a
# better representation). Online Fuzzy ART categories at rho = 0.885 flicker between neighbouring frames (the same
# wall gets one of several near-identical categories), so bags of category *ids* differ as much inside an area as
# across a change. Instead every patch is given a *fixed texture category*: its first three signature values (the
# Tamura coarseness, contrast, directionality when the "tamura" channel is on, as by default) quantised into
# ``CATEGORY_BINS`` equal bins each on their fixed [0, 1] range, 4^3 = 64 categories that mean the same thing for the
# whole run. A frame becomes one bag (histogram) of these categories per patch-grid row: rows keep the ceiling /
# wall / floor structure that makes an area recognisable while staying blind to left-right motion and turning.

CATEGORY_BINS = 4  #: bins per signature value of the fixed texture categories


def row_category_bags(signatures: np.ndarray, grid_shape: tuple[int, int], bins: int = CATEGORY_BINS) -> np.ndarray:
    """(rows, bins**3) counts of fixed texture categories per patch-grid row from (rows*cols, dim) signatures
    (row-major patch order, values in [0, 1]; only the first three values are used)."""
    rows, cols = int(grid_shape[0]), int(grid_shape[1])
    s = np.asarray(signatures, dtype=np.float64)
    if s.ndim != 2 or s.shape[0] != rows * cols or s.shape[1] < 3:
        raise ValueError(f"signatures must have shape ({rows * cols}, >=3) for a {rows}x{cols} grid, got {s.shape}")
    q = np.clip((s[:, :3] * bins).astype(np.int64), 0, bins - 1)
    code = (q[:, 0] * bins + q[:, 1]) * bins + q[:, 2]
    row = np.arange(rows * cols) // cols
    n = bins**3
    return np.bincount(row * n + code, minlength=rows * n).reshape(rows, n).astype(np.float64)


def category_difference(model: np.ndarray, bags: np.ndarray) -> float:
    """0..100: ``100 * (1 - mean over rows of the histogram intersection)`` of the row bags of a frame and of a
    place model (summed row bags of the place's frames), each row normalised to sum 1. Histogram intersection of
    normalised histograms is ``1 - L1 / 2`` (tested against ``scipy.spatial.distance.cityblock``)."""
    m = np.asarray(model, dtype=np.float64)
    b = np.asarray(bags, dtype=np.float64)
    if m.shape != b.shape or m.ndim != 2:
        raise ValueError(f"row bags must have equal (rows, n) shapes, got {m.shape} and {b.shape}")
    mt = m.sum(axis=1, keepdims=True)
    bt = b.sum(axis=1, keepdims=True)
    ok = (mt[:, 0] > 0) & (bt[:, 0] > 0)
    if not ok.any():
        return 0.0
    pm = m[ok] / mt[ok]
    pb = b[ok] / bt[ok]
    l1 = np.abs(pm - pb).sum(axis=1)
    return float(np.clip(100.0 * (l1 / 2.0).mean(), 0.0, 100.0))
