"""Revisit (loop-closure) detection for keyframes: retrieval -> verification -> temporal filter (beyond the thesis).

    frame -> ORB features -> visual words (incremental vocabulary)      retrieval_descriptor, visual_vocabulary
          -> gradient grid; hog blocks; ART category layout            retrieval_descriptor
    retrieval index: top-k per channel, fused z-scores                 retrieval_index
    top ``verify_top`` candidates: RANSAC inliers (+ FIS similarity)   verification
    per-robot temporal filter over keyframe hypotheses                 place_recognition

Pure algorithm: rows of the index are mapped to the caller's keys (stored frame ids). Geometric verification
needs the candidates' keypoints: kept in an LRU cache, misses go to ``loader(key)`` (the mapper reads the store).
"""

from __future__ import annotations

from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .fuzzy_inference import SimilarityFIS
from .key_rows import KeyRows
from .place_recognition import FilterConfig, TemporalFilter, evidence
from .retrieval_descriptor import FeatureConfig, FeatureExtractor, Features, layout_terms
from .retrieval_index import Allowed, ChannelWeights, Query, RetrievalIndex
from .semantic_descriptor import SemanticDescriptor
from .sequence_matching import SequenceConfig, SequenceHistory, diagonal_offsets, diagonal_scores, window_ranks
from .verification import GeometricVerifier, GeometryConfig, semantic_similarity
from .visual_vocabulary import VisualVocabulary


@dataclass(frozen=True)
class RevisitConfig:
    features: FeatureConfig = field(default_factory=FeatureConfig)
    geometry: GeometryConfig = field(default_factory=GeometryConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    weights: ChannelWeights = field(default_factory=ChannelWeights)  # revisit detection along a route
    # sequence-aware evidence along a route (sequence_matching; off with length 0): for every candidate the best
    # diagonal of ``sequence_channel`` z-scores over the robot's recent moving frames, added to its evidence as
    # ``sequence_weight * max(seq - sequence_floor, 0)``; the channel's own top ``retrieve_k`` rows are candidates.
    # The config default is off (tests of the other stages); the daemon's settings turn it on (revisit.sequence_*)
    sequence: SequenceConfig = field(default_factory=SequenceConfig)
    sequence_channel: str = "hog"
    sequence_weight: float = 1.0
    sequence_floor: float = 1.0
    # a candidate of the robot itself fewer than this many frames back gets no sequence evidence: its frames and the
    # robot's recent ones correlate through the robot's own slow motion (the corridor's second traversal matched
    # itself 20-50 frames back); another robot's keyframes always may
    sequence_min_lag: int = 80
    # single-image lookups and localization on a saved map (appearance may have changed since it was mapped):
    # the condition-robust hog channel, sparse channels normalised over the rows that share a term (measured,
    # docs/revisits.md)
    lookup_weights: ChannelWeights = field(
        default_factory=lambda: ChannelWeights(words=1.0, gradient=1.0, layout=0.0, hog=3.0, sparse_stats="shared"))
    new_word_distance: int = 40
    max_words: int = 20_000
    recent_window: int = 20  # frames of the same robot that are never candidates
    # the window counts the robot's moving frames only (a frame is standing still when it matches the previous one,
    # ``stationary_similarity``): after the robot stood still for a while its frames from before are still recent
    # (all of nordland: the top false positives were a standing train's frames 21 frames back)
    recent_moving: bool = True
    retrieve_k: int = 20  # candidates per channel
    verify_top: int = 8  # candidates that get the geometric check
    # while the robot tracks a revisit (its best hypothesis reached the threshold at the previous frame), only
    # this many of the best candidates get the geometric check (None: verify_top)
    verify_top_tracking: int | None = None
    semantic_weight: float = 0.0  # evidence from the FIS similarity: w * max(s - 5, 0) / 3.31
    cache_size: int = 512  # keyframes whose keypoints / descriptors stay in memory (~15 KB each; misses: loader)
    exact_limit: int = 8192  # dense channel: exact up to this many rows, then HNSW
    dense_storage: str = "uint8"  # dense channels' rows: float32, int16 / int8 / uint8 codes (dense_channel)
    # a frame whose gradient grid matches the robot's previous frame above this cosine adds no evidence (the robot
    # stands still: rehearsal, as RTAB-Map merges such frames); > 1 disables
    stationary_similarity: float = 0.98
    # lookups: a candidate's margin is its evidence minus the best evidence of a candidate more than this many
    # keyframes away on its robot's route (or on another robot's): how distinct the match is (corridor lookups:
    # R@100%P 0.009 by score, 0.18 by margin at 2)
    lookup_margin_ranks: int = 2
    # revisit detection: candidates' scores are their accumulated score minus route_margin_weight x the best one of
    # a candidate more than route_margin_ranks keyframes from the best (one shift per frame: the order stays), so a
    # frame that matches a whole stretch of look-alikes (a homogeneous stretch, a standing train) is not confident;
    # 0: off
    route_margin_ranks: int = 0
    route_margin_weight: float = 1.0


@dataclass
class KeyframeVectors:
    features: Features
    words: np.ndarray
    gradient: np.ndarray | None
    layout: np.ndarray | None
    descriptor: SemanticDescriptor | None = None
    hog: np.ndarray | None = None  # condition-robust regional gradient channel (retrieval_descriptor.hog_blocks)

    def query(self) -> Query:
        return Query(self.words if len(self.words) else None, self.gradient, self.layout, self.hog)


@dataclass
class Candidate:
    key: int
    score: float  # accumulated (temporal) score for detect(), instantaneous evidence for rank()
    fused: float  # fused retrieval z-score
    inliers: int
    semantic: float | None = None
    margin: float | None = None  # rank(): score minus the best score of a candidate elsewhere (lookup_margin_ranks)


@dataclass
class Retrieval:
    """Retrieved candidates of one query on their way through verification (``RevisitDetector.retrieve``)."""

    rows: np.ndarray  # index rows, best fused score first
    fused: np.ndarray  # fused retrieval z-score per row
    keys: list[int]  # keys of the rows to verify (the first ones)
    stored: list  # their cached (features, words, descriptor), None: not cached (verify loads it)
    inliers: np.ndarray | None = None
    semantic: np.ndarray | None = None
    loaded: list[int] = field(default_factory=list)  # positions in keys that verify loaded
    still: bool = False  # detect: the frame matches the robot's previous one (standing still)
    seq_stats: tuple[float, float] | None = None  # detect: mean / deviation of the sequence channel's scores


@dataclass
class Detection:
    candidates: list[Candidate]  # best first
    revisit: Candidate | None  # the best candidate when its score reaches the threshold


class RevisitDetector:
    def __init__(self, config: RevisitConfig | None = None, vocabulary: VisualVocabulary | None = None,
                 loader: Callable[[int], tuple[Features, np.ndarray, SemanticDescriptor | None] | None] | None = None,
                 fis: SimilarityFIS | None = None):
        self.config = c = config or RevisitConfig()
        self.extractor = FeatureExtractor(c.features)
        self.vocabulary = vocabulary or VisualVocabulary(c.new_word_distance, c.max_words)
        cells = c.features.gradient_cells
        self.index = RetrievalIndex(cells[0] * cells[1] * c.features.gradient_bins, c.weights,
                                    exact_limit=c.exact_limit, hog_dim=c.features.hog_dim,
                                    dense_storage=c.dense_storage)
        self.verifier = GeometricVerifier(c.geometry)
        self.fis = fis or SimilarityFIS()
        self.loader = loader
        self.keys = KeyRows()  # row -> key, key -> row (semslam_core.key_rows)
        self._cache: OrderedDict[int, tuple[Features, np.ndarray, SemanticDescriptor | None]] = OrderedDict()
        self._filters: dict[str, TemporalFilter] = {}
        self._last_gradient: dict[str, np.ndarray | None] = {}
        self._moving: dict[str, deque[int]] = {}  # robot -> seqs of its last recent_window moving frames
        self._history: dict[str, SequenceHistory] = {}  # robot -> its recent moving frames (sequence scoring)
        self._pairs: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}  # _diagonal_pairs by frames with a vector
        if c.sequence.length > 1 and self.index.dense(c.sequence_channel) is None:
            raise ValueError(f"sequence channel {c.sequence_channel!r}: not a dense channel of the index")

    def __len__(self) -> int:
        return len(self.keys)

    # ---- vectors
    def describe(self, image: np.ndarray, category_grid: np.ndarray | None = None,
                 descriptor: SemanticDescriptor | None = None, learn: bool = True) -> KeyframeVectors:
        """Retrieval vectors of a frame. ``learn``: new visual words may be created (keyframes only)."""
        return self.vectors(self.extractor.features(image), self.extractor.gradient(image), category_grid,
                            descriptor, learn=learn, hog=self.extractor.hog(image))

    def vectors(self, feats: Features, gradient: np.ndarray | None, category_grid: np.ndarray | None = None,
                descriptor: SemanticDescriptor | None = None, learn: bool = True,
                nearest: tuple[np.ndarray, np.ndarray, int] | None = None,
                hog: np.ndarray | None = None) -> KeyframeVectors:
        """``describe`` from features computed elsewhere (e.g. by a caller's own ``FeatureExtractor``, outside a
        lock): only the vocabulary step touches shared state; ``nearest``: ``vocabulary.snapshot_nearest`` of the
        features' descriptors, computed outside the lock too."""
        words = (self.vocabulary.quantize(feats.descriptors, learn=learn, prior=nearest) if len(feats)
                 else np.zeros(0, np.int64))
        layout = layout_terms(category_grid) if category_grid is not None else None
        return KeyframeVectors(feats, words, gradient, layout, descriptor, hog)

    # ---- index
    def add(self, robot_id: str, seq: int, key: int, vectors: KeyframeVectors) -> int:
        row = self.index.add(robot_id, seq, vectors.query())
        self.keys.append(int(key))
        self._remember(int(key), vectors.features, vectors.words, vectors.descriptor)
        return row

    def restore(self, robots: list[str], seqs: list[int], keys: list[int], queries: list[Query]) -> None:
        """Rebuild the index from stored vectors (keypoints come later through ``loader``)."""
        self.index.bulk_add(robots, seqs, queries)
        for key in keys:
            self.keys.append(int(key))

    def _remember(self, key: int, feats: Features, words: np.ndarray, descriptor: SemanticDescriptor | None) -> None:
        self._cache[key] = (feats, words, descriptor)
        self._cache.move_to_end(key)
        while len(self._cache) > self.config.cache_size:
            self._cache.popitem(last=False)

    def forget(self, key: int) -> None:
        """The stored frame ``key`` is gone: never a candidate again."""
        row = self.keys.row_of(int(key))
        if row is not None:
            self.index.remove(row)
        self._cache.pop(int(key), None)

    def row_of(self, key: int) -> int | None:
        return self.keys.row_of(key)

    # ---- scoring: retrieve (shared state) -> verify (pure, no lock needed) -> decide (shared state)
    def retrieve(self, vectors: KeyframeVectors, allowed: Allowed, extra_rows: np.ndarray | None = None,
                 verify_top: int | None = None, weights: ChannelWeights | None = None) -> Retrieval:
        """Fused retrieval candidates (``weights``: instead of the index's own) and, for the ``verify_top`` best,
        the stored keypoints the cache holds (the others are loaded by ``verify``). Reads the index and the
        cache: callers serialise it with adds."""
        c = self.config
        verify_top = c.verify_top if verify_top is None else min(int(verify_top), c.verify_top)
        got = self.index.query(vectors.query(), allowed, k=c.retrieve_k, extra_rows=extra_rows, weights=weights)
        keys = [self.keys[int(r)] for r in got.rows[:verify_top]]
        stored = []
        for key in keys:
            hit = self._cache.get(key)
            if hit is not None:
                self._cache.move_to_end(key)
            stored.append(hit)
        return Retrieval(got.rows, got.fused.astype(np.float64), keys, stored)

    def verify(self, vectors: KeyframeVectors, r: Retrieval) -> None:
        """Geometric (and, when it weighs in, semantic) check of the retrieved candidates into ``r.inliers`` /
        ``r.semantic``; loads the keypoints the cache lacked through ``loader``. Touches no shared state of the
        detector: may run outside the caller's lock."""
        c = self.config
        r.inliers = inl = np.zeros(len(r.rows), np.int64)
        r.semantic = sem = np.full(len(r.rows), np.nan)
        for i, key in enumerate(r.keys):  # a handful of candidates per frame, not the stored places
            stored = r.stored[i]
            if stored is None and self.loader is not None:
                stored = r.stored[i] = self.loader(key)
                if stored is not None:
                    r.loaded.append(i)
            if stored is None:
                continue
            feats, words, desc = stored
            if len(vectors.features) and len(feats):
                inl[i] = self.verifier.inliers(vectors.features, feats, vectors.words, words)
            if c.semantic_weight > 0 and vectors.descriptor is not None and desc is not None:
                sem[i] = semantic_similarity(desc, vectors.descriptor, self.fis)  # only when it weighs in

    def _evidence(self, r: Retrieval) -> np.ndarray:
        c = self.config
        if r.inliers is None:  # not verified
            r.inliers, r.semantic = np.zeros(len(r.rows), np.int64), np.full(len(r.rows), np.nan)
        for i in r.loaded:  # remembered under the caller's lock (the cache is shared)
            self._remember(r.keys[i], *r.stored[i])
        r.loaded = []
        e = evidence(r.fused, r.inliers, c.filter)
        if c.semantic_weight > 0:
            e = e + c.semantic_weight * np.nan_to_num(np.maximum(r.semantic - 5.0, 0.0) / 3.31)
        return e

    def begin_detect(self, robot_id: str, seq: int, vectors: KeyframeVectors) -> Retrieval:
        """``detect`` in three steps for callers that verify outside their lock: ``begin_detect`` (lock held),
        ``verify`` (no lock), ``finish_detect`` (lock held). One robot's frames must not interleave."""
        c = self.config
        filt = self._filters.setdefault(robot_id, TemporalFilter(c.filter))
        last = self._last_gradient.get(robot_id)
        self._last_gradient[robot_id] = vectors.gradient
        still = (last is not None and vectors.gradient is not None
                 and float(last @ vectors.gradient) > c.stationary_similarity)
        allowed = self.index.allowed(robot_id, seq, self._recent(robot_id, int(seq), still))
        extra = [self.index.row_at(code, rank) for code, rank in filt.predicted()]
        extra_rows = np.array([r for r in extra if r is not None], np.int64)
        sc, seq_vec, stats = c.sequence, getattr(vectors, c.sequence_channel, None), None
        if sc.length > 1 and seq_vec is not None:  # the sequence channel's own candidates, whatever its weight
            top, m, sd = self.index.dense_top(c.sequence_channel, seq_vec, allowed, c.retrieve_k)
            extra_rows, stats = np.concatenate([extra_rows, top]), (m, sd)
        tracking = len(filt.prev.score) > 0 and float(filt.prev.score.max()) >= c.filter.threshold
        r = self.retrieve(vectors, allowed, extra_rows,
                          c.verify_top_tracking if tracking and c.verify_top_tracking is not None else None)
        r.still, r.seq_stats = still, stats
        return r

    def _recent(self, robot_id: str, seq: int, still: bool) -> int:
        """The recent window in frames (``seq`` and the frames before it that are never candidates): the robot's
        last ``recent_window`` moving frames and the standing ones between them (``recent_moving``), else
        ``recent_window`` frames."""
        w = self.config.recent_window
        if w <= 0 or not self.config.recent_moving:
            return w
        moving = self._moving.setdefault(robot_id, deque(maxlen=w))
        if not still or not moving:
            moving.append(seq)
        start = moving[0] - (w - len(moving))  # frames before this detector saw the robot count as moving
        return max(w, seq - start + 1)

    def finish_detect(self, robot_id: str, seq: int, vectors: KeyframeVectors, r: Retrieval,
                      k: int = 5) -> Detection:
        c = self.config
        filt = self._filters.setdefault(robot_id, TemporalFilter(c.filter))
        rows, fused = r.rows, r.fused
        e = self._evidence(r)
        if c.sequence.length > 1:
            hist = self._history.setdefault(robot_id, SequenceHistory(c.sequence.length))
            if not r.still:  # a standing robot adds nothing to its sequence; a near-black frame a gap
                vec = getattr(vectors, c.sequence_channel, None) if vectors.gradient is not None else None
                hist.push(vec, *(r.seq_stats or (0.0, 1.0)))
            if len(rows):
                es = self.sequence_evidence(rows, hist)
                own = (self.index.robot_of(rows) == self.index.robot_code(robot_id))
                e = e + np.where(own & (self.index.seq_of(rows) > seq - c.sequence_min_lag), 0.0, es)
        if r.still or vectors.gradient is None:  # standing still, or a frame without information (near-black)
            e = np.zeros_like(e)
        if len(rows) == 0:
            filt.reset()
            return Detection([], None)
        h = filt.update(rows, self.index.robot_of(rows), self.index.rank_of(rows), self.index.seq_of(rows), e, seq)
        if c.route_margin_ranks > 0:
            b = np.argmax(h)[None]
            h = h - c.route_margin_weight * (h[b] - self.margins(rows, h, b, c.route_margin_ranks))
        return self._pack(rows, h, fused, r.inliers, r.semantic, k)

    def sequence_scores(self, rows: np.ndarray, history: SequenceHistory) -> np.ndarray:
        """Best-diagonal score (sequence_matching) of each candidate row over the frames in ``history``: the
        z-scores of the sequence channel between the robot's recent frames and the stored frames leading up to the
        row on its robot's route; NaN where too few pairs exist. Only the pairs some diagonal reads are scored
        (frame ``l`` against the stored frames ``offsets[:, l]`` ranks back: ~2 of a window's ~12 per frame), so
        far-apart candidates of a large map cost ~4x fewer products than their whole windows."""
        c = self.config
        offs = diagonal_offsets(c.sequence.velocities, c.sequence.length)
        width = int(offs.max()) + 1
        rows = np.asarray(rows, np.int64)
        wrows = self.index.rows_at(np.repeat(self.index.robot_of(rows)[:, None], width, axis=1),
                                   window_ranks(self.index.rank_of(rows), width))  # (K, W) stored rows or -1
        frames = list(history.frames)
        have = np.array([i for i, f in enumerate(frames) if f[0] is not None], np.int64)
        found = wrows >= 0
        if not len(have) or not found.any():
            return np.full(len(rows), np.nan)
        ph, cf = self._diagonal_pairs(offs, width, have)
        kk, pp = np.nonzero(wrows[:, cf] >= 0)  # candidate, pair: the stored frame a diagonal reads exists
        n = self.index.n
        key, inv = np.unique(ph[pp] * n + wrows[kk, cf[pp]], return_inverse=True)
        qh, qr = key // n, key % n  # each (frame, stored row) pair once
        dense = self.index.dense(c.sequence_channel)
        s = dense.scores_pairs(np.stack([frames[i][0] for i in have.tolist()]), qh, qr,
                               np.unique(wrows[found]) if dense.storage == "float32" else None)
        mean = np.array([frames[i][1] for i in have.tolist()])
        std = np.array([frames[i][2] for i in have.tolist()])
        windows = np.full((len(rows), len(frames), width), np.nan)  # (K, L, W), NaN where no diagonal reads
        windows[kk, have[ph[pp]], cf[pp]] = ((s - mean[qh]) / std[qh])[inv]
        return diagonal_scores(windows, offs, c.sequence.min_frames)[0]

    def _diagonal_pairs(self, offs: np.ndarray, width: int, have: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The (frame, window column) pairs some diagonal reads, frame ``have[h]`` against the columns
        ``offs[:, have[h]]``: (h, column) arrays, remembered per set of frames with a vector."""
        key = tuple(have.tolist())
        got = self._pairs.get(key)
        if got is None:
            if len(self._pairs) >= 64:  # frames without a vector are rare (near-black): a few patterns
                self._pairs.clear()
            combo = np.unique(np.arange(len(have))[None, :] * width + offs[:, have])
            got = self._pairs[key] = (combo // width, combo % width)
        return got

    def sequence_evidence(self, rows: np.ndarray, history: SequenceHistory) -> np.ndarray:
        c = self.config
        s = np.nan_to_num(self.sequence_scores(rows, history), nan=-np.inf)
        return c.sequence_weight * np.maximum(s - c.sequence_floor, 0.0)

    def detect(self, robot_id: str, seq: int, vectors: KeyframeVectors, k: int = 5) -> Detection:
        """Candidates for a new frame of ``robot_id`` (its last ``recent_window`` frames excluded); advances the
        robot's temporal filter. Does not add the frame to the index (``add`` does)."""
        r = self.begin_detect(robot_id, seq, vectors)
        self.verify(vectors, r)
        return self.finish_detect(robot_id, seq, vectors, r, k)

    def rank(self, vectors: KeyframeVectors, k: int = 5, exclude_key: int | None = None,
             verify_top: int | None = None) -> Detection:
        """Read-only ranking (lookup): instantaneous evidence, no temporal filter, nothing learned or stored.
        ``verify_top`` (at most the configured one): fewer geometric checks for a cheaper answer."""
        r = self.begin_rank(vectors, exclude_key, verify_top)
        self.verify(vectors, r)
        return self.finish_rank(r, k)

    def begin_rank(self, vectors: KeyframeVectors, exclude_key: int | None = None,
                   verify_top: int | None = None) -> Retrieval:
        """``rank`` in three steps like ``detect``: ``begin_rank`` / ``verify`` / ``finish_rank``."""
        allowed = self.index.allowed(None, None, 0)
        row = self.keys.row_of(exclude_key) if exclude_key is not None else None
        if row is not None:
            allowed = allowed.without([row])
        return self.retrieve(vectors, allowed, None, verify_top, self.config.lookup_weights)

    def finish_rank(self, r: Retrieval, k: int = 5) -> Detection:
        e = self._evidence(r)
        if len(r.rows) == 0:
            return Detection([], None)
        det = self._pack(r.rows, e, r.fused, r.inliers, r.semantic, k)
        margins = self.margins(r.rows, e, np.argsort(-e, kind="stable")[:k])
        for cand, m in zip(det.candidates, margins.tolist(), strict=True):
            cand.margin = m
        return det

    def margins(self, rows: np.ndarray, e: np.ndarray, sel: np.ndarray, ranks: int | None = None) -> np.ndarray:
        """For the candidates ``sel`` (positions in ``rows``): evidence minus the best evidence among the
        candidates of another robot or more than ``lookup_margin_ranks`` keyframes away on the same route (0 when
        there is none): a look-alike elsewhere on the map takes the confidence away, a neighbour does not."""
        robot, rank = self.index.robot_of(rows), self.index.rank_of(rows)
        far = ((robot[sel][:, None] != robot[None, :])
               | (np.abs(rank[sel][:, None] - rank[None, :])
                  > (self.config.lookup_margin_ranks if ranks is None else ranks)))
        return e[sel] - np.where(far, e[None, :], 0.0).max(axis=1, initial=0.0)

    def localize(self, robot_id: str, seq: int, vectors: KeyframeVectors, k: int = 5) -> Detection:
        """A robot's frame against the saved map (localization mode): every stored keyframe is a candidate (the
        robot adds none), the lookup channel weights, and the robot's own temporal filter, so a robot driving along
        a mapped route accumulates evidence over its recent frames (SeqSLAM-like: the hypothesis must advance as
        the robot does). Nothing is learned or stored; the filter is separate from ``detect``'s."""
        c = self.config
        filt = self._filters.setdefault(f"localize:{robot_id}", TemporalFilter(c.filter))
        allowed = self.index.allowed(None, None, 0)
        extra = [self.index.row_at(code, rank) for code, rank in filt.predicted()]
        extra_rows = np.array([r for r in extra if r is not None], np.int64)
        r = self.retrieve(vectors, allowed, extra_rows, None, c.lookup_weights)
        self.verify(vectors, r)
        e = self._evidence(r)
        rows = r.rows
        if len(rows) == 0:
            filt.reset()
            return Detection([], None)
        h = filt.update(rows, self.index.robot_of(rows), self.index.rank_of(rows), self.index.seq_of(rows), e, seq)
        return self._pack(rows, h, r.fused, r.inliers, r.semantic, k)

    def _pack(self, rows, h, fused, inl, sem, k) -> Detection:
        order = np.argsort(-h, kind="stable")[:k]
        cands = [Candidate(self.keys[int(rows[i])], float(h[i]), float(fused[i]), int(inl[i]),
                           None if np.isnan(sem[i]) else float(sem[i])) for i in order]
        best = cands[0] if cands and cands[0].score >= self.config.filter.threshold else None
        return Detection(cands, best)

    def reset_robot(self, robot_id: str) -> None:
        self._filters.pop(robot_id, None)
        self._last_gradient.pop(robot_id, None)
        self._moving.pop(robot_id, None)
        self._history.pop(robot_id, None)
