"""The Mapper's retrieval side: the ``[revisit]`` settings as a ``RevisitConfig`` and the retrieval channels stored
per keyframe (``FrameRecord.vectors``; docs/contracts.md, "service.mapper")."""

from __future__ import annotations

from semslam_core.place_recognition import FilterConfig
from semslam_core.retrieval_descriptor import FeatureConfig
from semslam_core.retrieval_index import ChannelWeights
from semslam_core.revisit_detector import RevisitConfig
from semslam_core.verification import GeometryConfig

#: retrieval vector channels stored per keyframe (FrameRecord.vectors)
CH_ORB, CH_WORDS, CH_GRADIENT, CH_LAYOUT, CH_META = "orb", "words", "gradient", "layout", "meta"
CH_HOG = "hog"  # float16; maps made before this channel have none: it is then absent from their rows' fusion
VOCABULARY_SUFFIX = ":orb-vocabulary"


def revisit_config(settings) -> RevisitConfig:
    r = settings.revisit
    base = RevisitConfig()
    return RevisitConfig(
        features=FeatureConfig(target_width=r.orb_width, n_features=r.orb_features),
        geometry=GeometryConfig(model=r.geometric_model, ransac_threshold=r.ransac_threshold),
        filter=FilterConfig(gamma=r.gamma, max_step=r.max_step, threshold=r.threshold,
                            step_weights=_step_weights(r.max_step, base.filter.step_weights)),
        weights=ChannelWeights(r.words_weight, r.gradient_weight, r.layout_weight, r.hog_weight,
                               sparse_stats=r.sparse_stats),
        lookup_weights=ChannelWeights(r.lookup_words_weight, r.lookup_gradient_weight, r.lookup_layout_weight,
                                      r.lookup_hog_weight, sparse_stats="shared"),
        new_word_distance=r.new_word_distance, max_words=r.max_words, recent_window=r.recent_window,
        retrieve_k=r.retrieve_k, verify_top=r.verify_top, semantic_weight=r.semantic_weight,
        cache_size=r.cache_size, stationary_similarity=r.stationary_similarity)


def _step_weights(max_step: int, default: tuple[float, ...]) -> tuple[float, ...]:
    if max_step + 1 == len(default):
        return default
    # |d| = 0 (the robot advanced as far as on the mapped route) is the most likely, the others half as likely
    return tuple(1.0 if s == 0 else 0.5 for s in range(max_step + 1))
