"""semslam_core: the thesis pipeline (Tan 2011, ch. 3-4) as pure numpy / OpenCV / scipy code.

Revisit-detection modules also live in this package (owned separately); this file only re-exports the pipeline.
"""

from .clusters import Cluster, find_clusters
from .comparison import Differences, compare
from .fuzzy_art import FuzzyART
from .fuzzy_inference import MAX_SIMILARITY, MIN_SIMILARITY, SimilarityFIS
from .location_resolver import LocationResolver, ResolverDecision
from .patch_grid import PatchGrid, patch_view, to_grey
from .patch_memory import PatchMemory, PatchRecord
from .patch_signature import SignatureConfig, patch_signatures
from .pipeline import CoreConfig, FrameDescription, SemanticPipeline, StepResult
from .semantic_descriptor import CompassTag, SemanticDescriptor, describe

__all__ = [
    "MAX_SIMILARITY",
    "MIN_SIMILARITY",
    "Cluster",
    "CompassTag",
    "CoreConfig",
    "Differences",
    "FrameDescription",
    "FuzzyART",
    "LocationResolver",
    "PatchGrid",
    "PatchMemory",
    "PatchRecord",
    "ResolverDecision",
    "SemanticDescriptor",
    "SemanticPipeline",
    "SignatureConfig",
    "StepResult",
    "SimilarityFIS",
    "compare",
    "describe",
    "find_clusters",
    "patch_signatures",
    "patch_view",
    "to_grey",
]
