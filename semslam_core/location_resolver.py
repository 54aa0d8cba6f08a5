"""Location resolver (thesis 3.4, 4.1.1, 7.1): reference frame, similarity score, new place.

The first frame is the reference; it scores ``MAX_SIMILARITY`` (8.31, "there is no previous image to compare
against", 4.1.7) and starts a place. Every later frame is compared with the current reference (Fig. 3.6) and scored
by the FIS; when the score drops *below* the threshold (default 5.0, as in ``PreRecorded()``; the thesis'
experiments also use 5.2) the frame starts a new place and becomes the new reference. ``reset(reference)`` lets the
mapper re-anchor, e.g. on the description of a revisited place (``None``: the next frame starts a new place).
"""

from __future__ import annotations

from dataclasses import dataclass

from .comparison import Differences, compare
from .fuzzy_inference import MAX_SIMILARITY, SimilarityFIS
from .semantic_descriptor import SemanticDescriptor


@dataclass(frozen=True)
class ResolverDecision:
    similarity: float
    new_place: bool
    differences: Differences | None  # None for the first frame (no reference yet)


class LocationResolver:
    def __init__(self, threshold: float = 5.0, fis: SimilarityFIS | None = None):
        if not 0.0 <= threshold <= 10.0:
            raise ValueError(f"place threshold must lie on the FIS output range [0, 10], got {threshold}")
        self.threshold = float(threshold)
        self.fis = fis or SimilarityFIS()
        self.reference: SemanticDescriptor | None = None

    def score(self, descriptor: SemanticDescriptor) -> tuple[float, Differences | None]:
        """Similarity of ``descriptor`` to the current reference (no state change)."""
        if self.reference is None:
            return MAX_SIMILARITY, None
        diff = compare(self.reference, descriptor)
        return float(self.fis.evaluate(diff)), diff

    def update(self, descriptor: SemanticDescriptor) -> ResolverDecision:
        """Score against the reference; below the threshold (or no reference) -> new place, new reference."""
        similarity, diff = self.score(descriptor)
        new_place = diff is None or similarity < self.threshold
        if new_place:
            self.reference = descriptor
        return ResolverDecision(similarity=similarity, new_place=new_place, differences=diff)

    def reset(self, reference: SemanticDescriptor | None) -> None:
        self.reference = reference
