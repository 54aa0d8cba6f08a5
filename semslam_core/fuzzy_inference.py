"""Mamdani fuzzy inference system: differences -> similarity score (thesis 4.1.2, 4.1.7.2, eq. 4.29).

Inputs size / quadrant / relationship difference on [0, 100], each with "similar" = trapmf [0 0 10 90] and
"different" = trapmf [10 90 100 100] (Fig. 4.2). Output similarity on [0, 10] with "dissimilar" = trapmf
[0 0 1 5] and "similar" = trapmf [5 9 10 10] (Fig. 4.3). Rules 1-3: input i different -> dissimilar; rules 4-6:
input i similar -> similar, each weighted by sizeWeight / quadrantWeight / relationshipWeight (default 1; the weight
multiplies the rule's firing strength, as in MATLAB). Min implication, max aggregation, centroid defuzzification as
MATLAB ``evalfis`` does it: a sum over the 101 samples of the output universe, ``sum(y mu(y)) / sum(mu(y))``. This
gives the thesis' figures: 8.3066 for identical descriptions (all differences <= 10), 1.6934 when all differences
are >= 90, 5.0 at (50, 50, 50). (scikit-fuzzy integrates the piecewise-linear output exactly and gives
8.2778 / 1.7222 instead.) If every rule weight is 0 nothing fires and the score is the midpoint 5.0 (MATLAB's
convention for an empty output). Vectorised over any leading shape.

Beyond the thesis: ``category_weight`` (default None = the thesis' three inputs) adds a 4th input, the category
difference (``comparison.category_difference``), with the same "similar" / "different" membership functions and its
own rule pair (7: category different -> dissimilar, 8: category similar -> similar) weighted by ``category_weight``.
The thesis' figures are untouched: without the 4th input nothing changes.
"""

from __future__ import annotations

import numpy as np

OUTPUT_SAMPLES = 101


def trapmf(x: np.ndarray, a: float, b: float, c: float, d: float) -> np.ndarray:
    """Trapezoidal membership (MATLAB ``trapmf``): 0 below a, rising to 1 on [b, c], falling to 0 above d."""
    x = np.asarray(x, dtype=np.float64)
    rise = np.where(x >= a, 1.0, 0.0) if b == a else np.clip((x - a) / (b - a), 0.0, 1.0)
    fall = np.where(x <= d, 1.0, 0.0) if d == c else np.clip((d - x) / (d - c), 0.0, 1.0)
    return np.minimum(rise, fall)


INPUT_SIMILAR = (0.0, 0.0, 10.0, 90.0)
INPUT_DIFFERENT = (10.0, 90.0, 100.0, 100.0)
OUTPUT_DISSIMILAR = (0.0, 0.0, 1.0, 5.0)
OUTPUT_SIMILAR = (5.0, 9.0, 10.0, 10.0)

_Y = np.linspace(0.0, 10.0, OUTPUT_SAMPLES)
_MU_DISSIMILAR = trapmf(_Y, *OUTPUT_DISSIMILAR)
_MU_SIMILAR = trapmf(_Y, *OUTPUT_SIMILAR)


class SimilarityFIS:
    """The thesis' FIS (``CreateFIS``): ``evaluate([size, quadrant, relationship] differences)`` -> similarity."""

    def __init__(self, size_weight: float = 1.0, quadrant_weight: float = 1.0, relationship_weight: float = 1.0,
                 category_weight: float | None = None):
        ws = [size_weight, quadrant_weight, relationship_weight]
        if category_weight is not None:
            ws.append(category_weight)
        w = np.array(ws, dtype=np.float64)
        if not np.all(np.isfinite(w)) or np.any(w < 0) or np.any(w > 1):
            raise ValueError(f"rule weights must lie in [0, 1], got {w.tolist()}")
        self.weights = w

    @property
    def n_inputs(self) -> int:
        """3 (the thesis: size, quadrant, relationship) or 4 (+ category difference)."""
        return len(self.weights)

    def firing(self, differences) -> tuple[np.ndarray, np.ndarray]:
        """Rule firing strengths: (..., n) for rules "input different -> dissimilar" (thesis rules 1-3), (..., n)
        for "input similar -> similar" (rules 4-6); n = ``n_inputs``."""
        x = self._inputs(differences)
        return trapmf(x, *INPUT_DIFFERENT) * self.weights, trapmf(x, *INPUT_SIMILAR) * self.weights

    def aggregate(self, differences) -> np.ndarray:
        """(..., 101) aggregated output membership on ``linspace(0, 10, 101)`` (min implication, max aggregation)."""
        f_diff, f_sim = self.firing(differences)
        d = f_diff.max(axis=-1)[..., None]
        s = f_sim.max(axis=-1)[..., None]
        return np.maximum(np.minimum(d, _MU_DISSIMILAR), np.minimum(s, _MU_SIMILAR))

    def evaluate(self, differences) -> float | np.ndarray:
        """Similarity score of (..., n_inputs) differences (eq. 4.29), 1.69..8.31; a float for a single input."""
        scalar = _is_single(differences)
        agg = self.aggregate(differences)
        total = agg.sum(axis=-1)
        num = (agg * _Y).sum(axis=-1)
        out = np.where(total > 0, num / np.where(total > 0, total, 1.0), 5.0)
        return float(out.reshape(-1)[0]) if scalar else out

    def _inputs(self, differences) -> np.ndarray:
        if hasattr(differences, "as_array"):
            differences = differences.as_array()
        x = np.asarray(differences, dtype=np.float64)
        n = len(self.weights)
        if x.shape[-1:] != (n,):
            raise ValueError(f"differences must have shape (..., {n}), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("differences contain NaN or infinite values")
        return np.clip(x, 0.0, 100.0)  # the input range, as evalfis clips


def _is_single(differences) -> bool:
    if hasattr(differences, "as_array"):
        return True
    return np.ndim(differences) == 1


MAX_SIMILARITY: float = float(SimilarityFIS().evaluate([0.0, 0.0, 0.0]))  # 8.3066: identical descriptions
MIN_SIMILARITY: float = float(SimilarityFIS().evaluate([100.0, 100.0, 100.0]))  # 1.6934
