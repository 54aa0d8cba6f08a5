"""Verification of revisit candidates (beyond the thesis, with the thesis' comparison as one signal).

- Geometric check: ORB descriptors matched by brute-force Hamming 2-NN (``hamming.two_nearest``, a numba kernel
  that releases the GIL: the same pairs as OpenCV's ``BFMatcher.knnMatch`` and faiss' binary flat search, as
  arrays instead of per-match Python objects, 2.5x faster than faiss on 500 x 480 descriptors) with Lowe's ratio
  test, then
  robust estimation (OpenCV USAC_FAST by default, USAC_ACCURATE as ``method="usac_accurate"``, classic RANSAC as
  ``method="ransac"``) of the fundamental
  matrix (``cv2.findFundamentalMat``; epipolar geometry fits a robot that moved
  sideways); the score is the inlier count. ``findHomography`` is available as ``model="homography"``.
- Semantic check: the thesis' Mamdani FIS similarity score of the two semantic descriptors (eq. 4.21-4.29,
  1.69..8.31), via ``comparison.compare`` and ``SimilarityFIS``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .comparison import compare
from .fuzzy_inference import SimilarityFIS
from .hamming import two_nearest
from .retrieval_descriptor import Features
from .semantic_descriptor import SemanticDescriptor


@dataclass(frozen=True)
class GeometryConfig:
    ratio: float = 0.8  # Lowe ratio test
    model: str = "fundamental"  # or "homography"
    ransac_threshold: float = 1.0  # pixels of the original frame for the fundamental matrix / homography
    confidence: float = 0.99
    min_matches: int = 15  # fewer matches: no verdict (RANSAC on 8 points always finds 7 "inliers")
    # robust-estimation iterations: USAC_FAST at 200 takes 0.63x the time of 500 on the mapper's candidate pairs
    # (simulated 640x480 tour: inlier counts within 2 for 93 %), with the same corridor / nordland-600 revisits
    max_iters: int = 200
    # OpenCV's USAC (SPRT, local optimisation): USAC_ACCURATE (graph-cut LO) was ~6x faster than the classic
    # FM_RANSAC at 500 iterations on ~40 ratio-test matches with slightly larger consensus sets; USAC_FAST (cheaper
    # LO) takes 0.68x USAC_ACCURATE's time on the mapper's candidate pairs with inlier counts within 2 of its for
    # 90 % of them (max 14, mean +0.1) and the same corridor / nordland-600 recognition (measured, docs/revisits.md)
    method: str = "usac_fast"  # or "usac_accurate", "ransac" (cv2.FM_RANSAC / cv2.RANSAC)
    matching: str = "knn"  # "words": keypoints sharing a visual word (DBoW direct index); "knn": ratio test


_METHODS = {"usac_fast": cv2.USAC_FAST, "usac_accurate": cv2.USAC_ACCURATE, "ransac": cv2.FM_RANSAC}
_H_METHODS = {"usac_fast": cv2.USAC_FAST, "usac_accurate": cv2.USAC_ACCURATE, "ransac": cv2.RANSAC}


class GeometricVerifier:
    def __init__(self, config: GeometryConfig | None = None):
        self.config = config or GeometryConfig()
        if self.config.model not in ("fundamental", "homography"):
            raise ValueError(f"unknown geometric model {self.config.model!r}")
        if self.config.method not in _METHODS:
            raise ValueError(f"unknown robust estimator {self.config.method!r}")

    def inliers(self, a: Features, b: Features, words_a: np.ndarray | None = None,
                words_b: np.ndarray | None = None) -> int:
        """RANSAC inlier count of the matches between two keyframes (0 when too few matches). With
        ``matching="words"`` and both word arrays given, a match is a word that occurs once in each frame."""
        c = self.config
        if len(a) < c.min_matches or len(b) < c.min_matches:
            return 0
        if c.matching == "words" and words_a is not None and words_b is not None:
            qi, ti = word_matches(words_a, words_b)
            return self._ransac(a.points[qi], b.points[ti])
        qi, ti = ratio_matches(a.descriptors, b.descriptors, c.ratio)
        if len(qi) < c.min_matches:
            return 0
        return self._ransac(a.points[qi], b.points[ti])

    def _ransac(self, p1: np.ndarray, p2: np.ndarray) -> int:
        c = self.config
        if len(p1) < c.min_matches:
            return 0
        try:
            if c.model == "fundamental":
                _, mask = cv2.findFundamentalMat(p1, p2, _METHODS[c.method], c.ransac_threshold, c.confidence,
                                                 c.max_iters)
            else:
                _, mask = cv2.findHomography(p1, p2, _H_METHODS[c.method], c.ransac_threshold,
                                             maxIters=c.max_iters, confidence=c.confidence)
        except cv2.error:  # USAC asserts on degenerate point sets (no model): no geometric verdict
            return 0
        return 0 if mask is None else int(mask.sum())


def ratio_matches(query: np.ndarray, train: np.ndarray, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j): ``train[j]`` is the Hamming-nearest of ``query[i]`` and nearer than ``ratio`` times the
    second nearest (Lowe's test; a tie for the nearest fails it, so the pairs do not depend on tie order)."""
    q = np.ascontiguousarray(query, np.uint8)
    t = np.ascontiguousarray(train, np.uint8)
    if len(q) == 0 or len(t) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    rows, d1, d2 = two_nearest(q, t)
    ok = np.flatnonzero(d1 < ratio * d2)
    return ok, rows[ok]


def semantic_similarity(a: SemanticDescriptor, b: SemanticDescriptor, fis: SimilarityFIS) -> float:
    """Thesis eq. 4.29: the FIS similarity score of the two descriptions' differences (1.69..8.31)."""
    d = compare(a, b)
    return float(fis.evaluate(d.as_array()))


def word_matches(words_a: np.ndarray, words_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j) with words_a[i] == words_b[j] for words that occur exactly once in each frame."""
    wa = np.asarray(words_a, np.int64)
    wb = np.asarray(words_b, np.int64)
    ua, ia, ca = np.unique(wa, return_index=True, return_counts=True)
    ub, ib, cb = np.unique(wb, return_index=True, return_counts=True)
    ua, ia = ua[(ca == 1) & (ua >= 0)], ia[(ca == 1) & (ua >= 0)]
    ub, ib = ub[cb == 1], ib[cb == 1]
    _, ka, kb = np.intersect1d(ua, ub, assume_unique=True, return_indices=True)
    return ia[ka], ib[kb]
