"""The Mapper's retrieval side: the ``[revisit]`` settings as a ``RevisitConfig``, the retrieval channels stored
per keyframe (``FrameRecord.vectors``; docs/contracts.md, "service.mapper") and their codec (``KeyframeCodec``).

The ``meta`` channel (JSON) carries the robot, its sequence number, the owner of the daemon that wrote the frame
and when (``owner``, ``t``: wall clock just before the commit; absent in frames written before several daemons
shared a map: owner ``default``). ``words`` holds map-wide visual word ids (``visual_word``, shared by every
daemon). ``layout`` holds ART category terms, which only mean something to the owner whose network made them:
a keyframe of another owner is indexed without them (it takes part in every other channel).
"""

from __future__ import annotations

import json
import logging
import time

import numpy as np

from semslam_core.place_recognition import FilterConfig
from semslam_core.retrieval_descriptor import (
    FeatureConfig,
    Features,
    dense_from_bytes,
    dense_to_bytes,
    half_from_bytes,
    half_to_bytes,
    terms_from_bytes,
    terms_to_bytes,
)
from semslam_core.retrieval_index import ChannelWeights
from semslam_core.revisit_detector import KeyframeVectors, RevisitConfig
from semslam_core.semantic_descriptor import SemanticDescriptor
from semslam_core.sequence_matching import SequenceConfig
from semslam_core.verification import GeometryConfig

#: retrieval vector channels stored per keyframe (FrameRecord.vectors)
CH_ORB, CH_WORDS, CH_GRADIENT, CH_LAYOUT, CH_META = "orb", "words", "gradient", "layout", "meta"
CH_HOG = "hog"  # float16; maps made before this channel have none: it is then absent from their rows' fusion
LEGACY_OWNER = "default"  # the owner of keyframes whose meta names none
QUERY_CHANNELS = (CH_META, CH_WORDS, CH_GRADIENT, CH_LAYOUT, CH_HOG)  # what the index holds of a keyframe

log = logging.getLogger(__name__)


def revisit_config(settings) -> RevisitConfig:
    r = settings.revisit
    base = RevisitConfig()
    return RevisitConfig(
        features=FeatureConfig(target_width=r.orb_width, n_features=r.orb_features),
        geometry=GeometryConfig(model=r.geometric_model, ransac_threshold=r.ransac_threshold,
                                max_iters=r.ransac_max_iters),
        filter=FilterConfig(gamma=r.gamma, max_step=r.max_step, threshold=r.threshold,
                            step_weights=_step_weights(r.max_step, base.filter.step_weights)),
        weights=ChannelWeights(r.words_weight, r.gradient_weight, r.layout_weight, r.hog_weight,
                               sparse_stats=r.sparse_stats),
        lookup_weights=ChannelWeights(r.lookup_words_weight, r.lookup_gradient_weight, r.lookup_layout_weight,
                                      r.lookup_hog_weight, sparse_stats="shared"),
        new_word_distance=r.new_word_distance, max_words=r.max_words, recent_window=r.recent_window,
        retrieve_k=r.retrieve_k, verify_top=r.verify_top, verify_top_tracking=r.verify_top_tracking,
        semantic_weight=r.semantic_weight,
        cache_size=r.cache_size, dense_storage=r.dense_storage, stationary_similarity=r.stationary_similarity,
        recent_moving=r.recent_moving,
        lookup_margin_ranks=r.lookup_margin_ranks,
        sequence=SequenceConfig(r.sequence_length, tuple(r.sequence_velocities)),
        sequence_channel=r.sequence_channel, sequence_weight=r.sequence_weight, sequence_min_lag=r.sequence_min_lag,
        route_margin_ranks=r.route_margin_ranks)


def _step_weights(max_step: int, default: tuple[float, ...]) -> tuple[float, ...]:
    if max_step + 1 == len(default):
        return default
    # |d| = 0 (the robot advanced as far as on the mapped route) is the most likely, the others half as likely
    return tuple(1.0 if s == 0 else 0.5 for s in range(max_step + 1))


def storable(v: np.ndarray) -> bool:
    """Whether a stored dense vector is one the extractor makes: finite and non-negative (magnitude-weighted
    histograms, ``retrieval_descriptor``). Another writer's or a damaged row is left out of its channel (as a
    vector of another size is) rather than poisoning the channel's statistics (NaN) or being refused by the
    index's unsigned codes (``revisit.dense_storage`` uint8) and stopping the map's restore."""
    return bool(np.isfinite(v).all()) and (len(v) == 0 or float(v.min()) >= 0.0)


class KeyframeCodec:
    """Retrieval vectors of a keyframe <-> stored bytes, for the Mapper of ``owner`` (``family``: the owners whose
    ART categories are this one's: itself and the owner its state was adopted from)."""

    def __init__(self, owner: str, family: set[str], hog_dim: int, gradient_dim: int | None = None):
        self.owner = owner
        self.family = set(family) | {owner}
        self.hog_dim = hog_dim
        self.gradient_dim = gradient_dim

    def hog_of(self, data: bytes) -> np.ndarray | None:
        """A stored hog vector, None when absent, made with another ``hog_size`` / ``hog_cell`` or not one the
        extractor makes (``storable``)."""
        v = half_from_bytes(data)
        return v if v is not None and len(v) == self.hog_dim and storable(v) else None

    def gradient_of(self, data: bytes) -> np.ndarray | None:
        """A stored gradient-grid vector, None when absent, made with other cells / bins (not comparable) or not
        one the extractor makes (``storable``)."""
        v = dense_from_bytes(data)
        if v is None or (self.gradient_dim is not None and len(v) != self.gradient_dim):
            return None
        return v if storable(v) else None

    def encode(self, robot_id: str, seq: int, v: KeyframeVectors) -> dict[str, bytes]:
        meta = {"robot": robot_id, "seq": int(seq), "owner": self.owner, "t": round(time.time(), 4)}
        out = {CH_META: json.dumps(meta).encode(), CH_ORB: v.features.to_bytes(), CH_WORDS: terms_to_bytes(v.words)}
        if v.gradient is not None:
            out[CH_GRADIENT] = dense_to_bytes(v.gradient)
        if v.layout is not None:
            out[CH_LAYOUT] = terms_to_bytes(v.layout)
        if v.hog is not None:
            out[CH_HOG] = half_to_bytes(v.hog)
        return out

    def decode(self, vec: dict[str, bytes]) -> tuple[dict, KeyframeVectors]:
        """(meta, vectors for the index: no keypoints) of a stored keyframe's channels; another family's layout
        terms are left out."""
        meta = json.loads(vec[CH_META].decode())
        if not isinstance(meta, dict) or not isinstance(meta.get("robot"), str):
            raise ValueError(f"meta is not a keyframe record: {meta!r:.80}")
        meta["seq"] = int(meta["seq"])
        mine = meta.get("owner", LEGACY_OWNER) in self.family
        for name, size in ((CH_WORDS, 8), (CH_GRADIENT, 4), (CH_LAYOUT, 8), (CH_HOG, 2)):
            if name in vec and len(vec[name]) % size:
                raise ValueError(f"channel {name!r}: {len(vec[name])} bytes is not a whole number of values")
        words = terms_from_bytes(vec[CH_WORDS]) if CH_WORDS in vec else np.zeros(0, np.int64)
        grad = self.gradient_of(vec[CH_GRADIENT]) if CH_GRADIENT in vec else None  # else left out of the channel
        layout = terms_from_bytes(vec[CH_LAYOUT]) if CH_LAYOUT in vec and mine else None
        hog = self.hog_of(vec[CH_HOG]) if CH_HOG in vec else None
        return meta, KeyframeVectors(Features.empty(), words, grad, layout, hog=hog)

    def mine(self, meta: dict) -> bool:
        return meta.get("owner", LEGACY_OWNER) in self.family

    def candidate(self, vec: dict[str, bytes]) -> tuple[Features, np.ndarray, None]:
        """(keypoints, words, no descriptor) of a verification candidate from its ``orb`` / ``words`` vectors."""
        orb = vec.get(CH_ORB)
        return (Features.from_bytes(orb) if orb else Features.empty(),
                terms_from_bytes(vec[CH_WORDS]) if CH_WORDS in vec else np.zeros(0, np.int64), None)

    def stored(self, rec) -> KeyframeVectors:
        """Everything of a stored frame (``FrameRecord`` with vectors): keypoints, words, descriptor."""
        v = rec.vectors
        orb = v.get(CH_ORB)
        return KeyframeVectors(Features.from_bytes(orb) if orb else Features.empty(),
                               terms_from_bytes(v[CH_WORDS]) if CH_WORDS in v else np.zeros(0, np.int64),
                               self.gradient_of(v[CH_GRADIENT]) if CH_GRADIENT in v else None,
                               terms_from_bytes(v[CH_LAYOUT]) if CH_LAYOUT in v else None,
                               SemanticDescriptor.from_dict(rec.descriptor) if rec.descriptor else None,
                               self.hog_of(v[CH_HOG]) if CH_HOG in v else None)


def restore_index(store, codec: KeyframeCodec, detector, place_of: dict[int, int], foreign: set[int]) -> int:
    """Rebuild the retrieval index from the stored keyframes' vectors, in frame-id order (``meta`` read first:
    the channels read after it hold at least its frames). Returns the highest frame id restored (0: none)."""
    chans = {name: {fid: (pid, data) for fid, pid, data in store.iter_retrieval_vectors(name)}
             for name in QUERY_CHANNELS}
    robots, seqs, queries, fids, bad = [], [], [], [], 0
    for fid in sorted(chans[CH_META]):
        vec = {name: chans[name][fid][1] for name in QUERY_CHANNELS if fid in chans[name]}
        try:
            meta, kv = codec.decode(vec)
        except (ValueError, KeyError, TypeError) as exc:  # one unreadable keyframe never stops the daemon
            bad += 1
            if bad <= 3:
                log.warning("retrieval index: stored keyframe %d is unreadable (%s): not a revisit candidate",
                            fid, exc)
            continue
        fids.append(fid)
        robots.append(meta["robot"])
        seqs.append(int(meta["seq"]))
        queries.append(kv.query())
        place_of[fid] = chans[CH_META][fid][0]
        if not codec.mine(meta):
            foreign.add(fid)
    detector.restore(robots, seqs, fids, queries)
    if bad:
        log.warning("retrieval index: %d stored keyframe(s) unreadable, left out (they stay in the map)", bad)
    if fids:
        log.info("retrieval index restored: %d keyframes (%d of other owners), %d visual words", len(fids),
                 len(foreign), len(detector.vocabulary))
    return fids[-1] if fids else 0
