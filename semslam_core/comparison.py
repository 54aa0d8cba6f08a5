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

    def as_array(self) -> np.ndarray:
        return np.array([self.size, self.quadrant, self.relationship], dtype=np.float64)

    def to_dict(self) -> dict:
        return {"size": self.size, "quadrant": self.quadrant, "relationship": self.relationship}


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
