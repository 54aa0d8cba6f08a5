"""One frame through the thesis pipeline (thesis 3.1, Fig. 3.3).

    frame (any size, grey/BGR)
      -> patch grid (8 x 5)                         patch_grid
      -> patch signatures (Tamura, [0, 1])          patch_signature (scope, calibration: SignatureConfig)
      -> Fuzzy ART categories (online)              fuzzy_art
      -> clusters (4-connected, size >= 2)          clusters
      -> semantic descriptor (quadrants, tags)      semantic_descriptor
    [ -> comparison with the reference -> FIS similarity -> new place?   location_resolver ]
    [ -> best-fit patches of the used categories                          patch_memory      ]

``SemanticPipeline.describe_frame`` runs the stages up to the semantic descriptor (with per-stage timings);
``SemanticPipeline.step`` also runs the location resolver (``CoreConfig.make_resolver()``, mode "thesis" by
default, "category" for place segmentation) and the patch memory held by the pipeline.

A ``SemanticPipeline`` holds learning state (ART network, resolver reference, patch memory) and is not
thread-safe: callers serialise access (the mapper holds a lock). ``patch_signatures`` itself is thread-safe.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .fuzzy_art import FuzzyART
from .fuzzy_inference import SimilarityFIS
from .location_resolver import RESOLVER_MODES, LocationResolver, ResolverDecision
from .patch_grid import PatchGrid, check_frame, patch_view, to_bgr_uint8
from .patch_memory import PatchMemory
from .patch_signature import SignatureConfig, patch_signatures
from .semantic_descriptor import SemanticDescriptor, describe


@dataclass(frozen=True)
class CoreConfig:
    grid: PatchGrid = field(default_factory=PatchGrid)
    signature: SignatureConfig = field(default_factory=SignatureConfig)
    vigilance: float = 0.885
    alpha: float = 1e-6
    beta: float = 1.0
    place_threshold: float = 5.0
    size_weight: float = 1.0
    quadrant_weight: float = 1.0
    relationship_weight: float = 1.0
    min_cluster_size: int = 2
    # location resolver (location_resolver.py): "thesis" = the thesis' resolver, exactly; "category" = category
    # difference + place model + hysteresis (docs/concepts.md, "Place segmentation", has the measurements)
    resolver_mode: str = "thesis"
    category_weight: float = 1.0  # category mode: weight of the category-difference rule pair
    layout_weight: float = 0.0  # category mode: multiplies size/quadrant/relationship weights (0: layout ignored)
    category_threshold: float = 3.6  # category mode: similarity below which a frame counts towards a new place
    hysteresis_frames: int | None = None  # frames in a row below the threshold for a new place; None: 1 / 3 by mode
    memory_candidates: int = 1  # patch memory: members per category reconsidered as its mean moves (patch_memory.py)

    def __post_init__(self) -> None:
        if int(self.min_cluster_size) < 1:
            raise ValueError(f"min_cluster_size must be >= 1, got {self.min_cluster_size}")
        self.make_art()  # validates vigilance / alpha / beta
        self.make_fis()  # validates the rule weights
        if not 0.0 <= self.place_threshold <= 10.0:
            raise ValueError(f"place_threshold must lie in [0, 10], got {self.place_threshold}")
        if self.resolver_mode not in RESOLVER_MODES:
            raise ValueError(f"resolver_mode must be one of {RESOLVER_MODES}, got {self.resolver_mode!r}")
        if not 0.0 <= self.category_threshold <= 10.0:
            raise ValueError(f"category_threshold must lie in [0, 10], got {self.category_threshold}")
        if not 0.0 <= self.layout_weight <= 1.0:
            raise ValueError(f"layout_weight must lie in [0, 1], got {self.layout_weight}")
        if self.hysteresis_frames is not None and int(self.hysteresis_frames) < 1:
            raise ValueError(f"hysteresis_frames must be >= 1, got {self.hysteresis_frames}")
        self.make_category_fis()  # validates the category weight in either mode
        self.make_resolver()
        self.make_memory()

    def make_fis(self) -> SimilarityFIS:
        """The thesis' FIS (3 inputs) with the configured rule weights."""
        return SimilarityFIS(self.size_weight, self.quadrant_weight, self.relationship_weight)

    def make_category_fis(self) -> SimilarityFIS:
        """The category mode's FIS: the layout rule weights times ``layout_weight`` plus the category rule pair."""
        lw = self.layout_weight
        return SimilarityFIS(self.size_weight * lw, self.quadrant_weight * lw, self.relationship_weight * lw,
                             category_weight=self.category_weight)

    def make_resolver(self) -> LocationResolver:
        """A fresh location resolver in the configured mode (one per robot)."""
        if self.resolver_mode == "thesis":
            k = 1 if self.hysteresis_frames is None else int(self.hysteresis_frames)
            return LocationResolver(self.place_threshold, self.make_fis(), mode="thesis", hysteresis_frames=k)
        k = 3 if self.hysteresis_frames is None else int(self.hysteresis_frames)
        return LocationResolver(self.category_threshold, self.make_category_fis(), mode="category",
                                hysteresis_frames=k)

    def make_art(self) -> FuzzyART:
        return FuzzyART(self.signature.dim, self.vigilance, self.alpha, self.beta)

    def make_memory(self) -> PatchMemory:
        """An empty patch memory keeping ``memory_candidates`` candidates per category."""
        return PatchMemory(self.memory_candidates)


@dataclass
class FrameDescription:
    category_grid: np.ndarray  # (rows, cols) int
    signatures: np.ndarray  # (rows*cols, dim)
    descriptor: SemanticDescriptor
    new_categories: list[int]
    timings_ms: dict[str, float]

    @property
    def used_categories(self) -> set[int]:
        """Categories that appear in the semantic description (clusters of size >= 2; thesis 3.1.2)."""
        return {c.category for c in self.descriptor.clusters}


@dataclass
class StepResult:
    description: FrameDescription
    decision: ResolverDecision
    memory_changed: list[int]
    timings_ms: dict[str, float]


class SemanticPipeline:
    def __init__(self, config: CoreConfig | None = None, art: FuzzyART | None = None,
                 memory: PatchMemory | None = None):
        self.config = config or CoreConfig()
        if art is not None and art.dim != self.config.signature.dim:
            raise ValueError(f"ART dim {art.dim} does not match signature dim {self.config.signature.dim}")
        self.art = art if art is not None else self.config.make_art()
        self.memory = memory if memory is not None else self.config.make_memory()
        self.resolver: LocationResolver = self.config.make_resolver()

    def describe_frame(self, frame: np.ndarray, learn: bool = True) -> FrameDescription:
        """Patch signatures -> categories (learned online unless ``learn=False``) -> clusters -> descriptor."""
        cfg = self.config
        t0 = time.perf_counter()
        frame = check_frame(frame)
        sig = patch_signatures(frame, cfg.grid, cfg.signature)
        t1 = time.perf_counter()
        n_before = self.art.n_categories
        cats = self.art.learn(sig) if learn else self.art.categorize(sig)
        t2 = time.perf_counter()
        grid = cats.reshape(cfg.grid.rows, cfg.grid.cols)
        descriptor = describe(grid, min_size=cfg.min_cluster_size)
        t3 = time.perf_counter()
        timings = {
            "signatures": (t1 - t0) * 1e3,
            "art": (t2 - t1) * 1e3,
            "descriptor": (t3 - t2) * 1e3,
            "total": (t3 - t0) * 1e3,
        }
        new = list(range(n_before, self.art.n_categories))
        return FrameDescription(grid, sig, descriptor, new, timings)

    def step(self, frame: np.ndarray, source: object = None, learn: bool = True) -> StepResult:
        """``describe_frame`` + location resolver + patch memory (used categories only) for one frame."""
        desc = self.describe_frame(frame, learn=learn)
        t0 = time.perf_counter()
        decision = self.resolver.update(desc.descriptor, desc.signatures)
        t1 = time.perf_counter()
        patches = patch_view(to_bgr_uint8(frame), self.config.grid)
        changed = self.memory.update(desc.category_grid, desc.signatures, patches, source,
                                     used=desc.used_categories)
        t2 = time.perf_counter()
        timings = dict(desc.timings_ms)
        timings["resolver"] = (t1 - t0) * 1e3
        timings["memory"] = (t2 - t1) * 1e3
        timings["total"] = desc.timings_ms["total"] + (t2 - t0) * 1e3
        return StepResult(desc, decision, changed, timings)
