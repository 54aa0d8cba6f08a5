"""Location resolver (thesis 3.4, 4.1.1, 7.1): reference frame, similarity score, new place.

Mode ``"thesis"`` (the default of ``LocationResolver(threshold, fis)``): the first frame is the reference; it scores
``MAX_SIMILARITY`` (8.31, "there is no previous image to compare against", 4.1.7) and starts a place. Every later
frame is compared with the current reference (Fig. 3.6) and scored by the FIS; when the score drops *below* the
threshold (default 5.0, as in ``PreRecorded()``; the thesis' experiments also use 5.2) the frame starts a new place
and becomes the new reference. ``reset(reference)`` lets the mapper re-anchor, e.g. on the description of a
revisited place (``None``: the next frame starts a new place).

Mode ``"category"`` (beyond the thesis, in its spirit; ch. 7 observations and 8.3 ask for a better
representation): the layout comparison (size, quadrant, relationship) barely reacts to area changes on the
simulated tour, and bags of ART category ids flicker. This mode adds what the clusters are made of:

* every frame's **row bags of fixed texture categories** (``comparison.row_category_bags``, from the patch
  signatures) are compared with the **place model**, the summed row bags of all frames of the current place
  (the reference and every later frame: a window that grows with the place, so one odd view does not decide);
* the **category difference** (``comparison.category_difference``, 0..100) is the FIS' 4th input with its own rule
  pair and weight; the thesis' layout inputs keep their rules, their weights multiplied by ``layout_weight``
  (default 0 in this mode: measured, they only add spurious places);
* **temporal hysteresis**: a new place needs ``hysteresis_frames`` consecutive frames scoring below the threshold;
  it is declared on the last of them (which becomes the reference; the place model restarts from the bags of the
  whole run). ``ResolverDecision.low_run`` counts the run.

``update(descriptor, signatures)`` needs the frame's patch signatures in this mode. ``reset(reference,
signatures=None)`` re-anchors; without signatures the place model restarts from the next frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .comparison import CATEGORY_BINS, Differences, category_difference, compare, row_category_bags
from .fuzzy_inference import MAX_SIMILARITY, SimilarityFIS
from .semantic_descriptor import SemanticDescriptor

RESOLVER_MODES = ("thesis", "category")


@dataclass(frozen=True)
class ResolverDecision:
    similarity: float
    new_place: bool
    differences: Differences | None  # None for the first frame (no reference yet)
    low_run: int = 0  # consecutive frames (this one included) scoring below the threshold


class LocationResolver:
    def __init__(self, threshold: float = 5.0, fis: SimilarityFIS | None = None, mode: str = "thesis",
                 hysteresis_frames: int = 1, bins: int = CATEGORY_BINS):
        if not 0.0 <= threshold <= 10.0:
            raise ValueError(f"place threshold must lie on the FIS output range [0, 10], got {threshold}")
        if mode not in RESOLVER_MODES:
            raise ValueError(f"resolver mode must be one of {RESOLVER_MODES}, got {mode!r}")
        if int(hysteresis_frames) < 1:
            raise ValueError(f"hysteresis_frames must be >= 1, got {hysteresis_frames}")
        if int(bins) < 1:
            raise ValueError(f"bins must be >= 1, got {bins}")
        self.mode = mode
        self.threshold = float(threshold)
        if fis is None:
            fis = SimilarityFIS() if mode == "thesis" else SimilarityFIS(0.0, 0.0, 0.0, category_weight=1.0)
        want = 3 if mode == "thesis" else 4
        if fis.n_inputs != want:
            raise ValueError(f"mode {mode!r} needs a FIS with {want} inputs, got {fis.n_inputs}")
        self.fis = fis
        self.hysteresis_frames = int(hysteresis_frames)
        self.bins = int(bins)
        self.reference: SemanticDescriptor | None = None
        self._model: np.ndarray | None = None  # category mode: summed row bags of the current place
        self._run = 0  # consecutive frames below the threshold
        self._run_bags: np.ndarray | None = None  # their summed row bags

    def _bags(self, descriptor: SemanticDescriptor, signatures) -> np.ndarray | None:
        if self.mode != "category":
            return None
        if signatures is None:
            raise ValueError("the category resolver needs the frame's patch signatures: update(descriptor, signatures)")
        return row_category_bags(signatures, descriptor.grid_shape, self.bins)

    def _score(self, descriptor: SemanticDescriptor, bags: np.ndarray | None) -> tuple[float, Differences | None]:
        if self.reference is None:
            return MAX_SIMILARITY, None
        diff = compare(self.reference, descriptor)
        if self.mode == "category":
            cat = 0.0 if self._model is None else category_difference(self._model, bags)
            diff = Differences(diff.size, diff.quadrant, diff.relationship, cat)
        return float(self.fis.evaluate(diff)), diff

    def score(self, descriptor: SemanticDescriptor, signatures=None) -> tuple[float, Differences | None]:
        """Similarity of ``descriptor`` to the current reference / place model (no state change)."""
        return self._score(descriptor, self._bags(descriptor, signatures))

    def update(self, descriptor: SemanticDescriptor, signatures=None) -> ResolverDecision:
        """Score against the reference; below the threshold for ``hysteresis_frames`` frames in a row (or no
        reference) -> new place, new reference. ``signatures``: (rows*cols, dim) patch signatures, category mode."""
        bags = self._bags(descriptor, signatures)
        similarity, diff = self._score(descriptor, bags)
        if diff is None:  # first frame (or after reset(None))
            self._start(descriptor, bags)
            return ResolverDecision(similarity, True, None, 0)
        if similarity < self.threshold:
            self._run += 1
            if bags is not None:
                self._run_bags = bags.copy() if self._run_bags is None else self._run_bags + bags
        else:
            self._run, self._run_bags = 0, None
        run = self._run
        if run >= self.hysteresis_frames:
            self._start(descriptor, self._run_bags)
            return ResolverDecision(similarity, True, diff, run)
        if bags is not None:
            self._model = bags.copy() if self._model is None else self._model + bags
        return ResolverDecision(similarity, False, diff, run)

    def _start(self, descriptor: SemanticDescriptor, bags: np.ndarray | None) -> None:
        self.reference = descriptor
        self._model = None if bags is None else np.array(bags, dtype=np.float64, copy=True)
        self._run, self._run_bags = 0, None

    def reset(self, reference: SemanticDescriptor | None, signatures=None) -> None:
        """Re-anchor on ``reference`` (e.g. a revisited place); ``None``: the next frame starts a new place. In
        category mode the place model restarts from ``signatures`` (the reference's), or from the next frame."""
        self.reference = reference
        self._model = None
        if reference is not None and signatures is not None and self.mode == "category":
            self._model = row_category_bags(signatures, reference.grid_shape, self.bins)
        self._run, self._run_bags = 0, None
