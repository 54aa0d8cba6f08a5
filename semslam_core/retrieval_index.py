"""Retrieval index over stored keyframes (beyond the thesis): incremental add, k-nearest candidates by library
calls and kernels (inverted files of C arrays summed by numba, semslam_core.inverted_file; numpy / faiss for dense
vectors), never a Python loop over stored places.

Rows are positions 0..n-1 in insertion order; the caller maps rows to frame ids. Each channel scores the query
against every stored row (sparse: through the inverted file, touching only the postings of the query's terms;
dense: every row exactly up to ``exact_limit`` rows, a faiss HNSW graph beyond; semslam_core.dense_channel; the
statistics of an uncentred dense channel beyond it from its score moments, semslam_core.score_moments).
The rows that may be candidates (``Allowed``) are held as the few that may not (removed rows, the robot's recent
window), so a query makes no pass over n-length masks. Channels are fused by z-scores against the distribution of
the query's similarities over the stored rows (RTAB-Map's likelihood normalisation), so the fusion needs no
per-dataset scale: ``fused = sum_c w_c * z_c`` over the channels present in the query (a weighted sum: measured
better than the mean on both benchmark sets, because a channel that carries nothing on a dataset then does not
halve the others).

A sparse channel's scores are zero-inflated (most rows share no term with the query), so z-scores against all rows
made a handful of chance word matches look like 8-sigma evidence (nordland summer -> winter: visual words right
for 2 % of the single-image lookups yet outvoting the gradient channels). With ``sparse_stats="shared"`` (the
lookup / localization weights) its statistics are taken over the rows that share a term with the query, and a row
that shares none has z = 0 (no evidence either way). The ``hog`` channel is centred on the map's mean vector
before the cosine (the component every frame of the map shares, e.g. its season, is removed; nordland R@1 0.56 ->
0.60 for it alone). Figures: docs/revisits.md.
"""

from __future__ import annotations

import bisect
from array import array
from dataclasses import dataclass, field

import numpy as np

from .dense_channel import DenseChannel
from .inverted_file import SparseChannel, SparseHits
from .score_moments import ScoreMoments

__all__ = ["Allowed", "ChannelWeights", "DenseChannel", "Query", "RetrievalIndex", "Retrieved", "SparseChannel"]


@dataclass
class ChannelWeights:
    words: float = 1.0
    gradient: float = 2.0
    layout: float = 0.5
    hog: float = 0.0
    sparse_stats: str = "all"  # "shared": z over the rows sharing a term; "all": over every allowed row
    normalise: bool = False  # True: fused = weighted mean of the channels' z-scores (default: weighted sum)


@dataclass
class Query:
    """A keyframe's retrieval vectors as the index sees them (any may be missing)."""

    words: np.ndarray | None = None  # visual word ids
    gradient: np.ndarray | None = None  # unit vector
    layout: np.ndarray | None = None  # ART layout terms
    hog: np.ndarray | None = None  # unit vector (the condition-robust channel)


@dataclass
class Retrieved:
    rows: np.ndarray  # candidate rows, best fused score first
    fused: np.ndarray  # fused z-score per candidate
    channels: dict[str, np.ndarray] = field(default_factory=dict)  # z-score per channel per candidate


class Allowed:
    """The rows of an index of ``n`` rows that may be candidates, held as the sorted rows that may not
    (``excluded``: removed rows and the robot's recent window), so a query costs O(excluded), not O(n)."""

    def __init__(self, n: int, excluded: np.ndarray):
        self.n = n
        self.excluded = np.asarray(excluded, np.int64)  # sorted, unique

    @classmethod
    def from_mask(cls, mask: np.ndarray) -> Allowed:
        return cls(len(mask), np.flatnonzero(~np.asarray(mask, bool)))

    @property
    def count(self) -> int:
        return self.n - len(self.excluded)

    def any(self) -> bool:
        return self.count > 0

    def mask(self) -> np.ndarray:
        """The (n,) boolean mask (O(n): for small maps and tests)."""
        ok = np.ones(self.n, bool)
        ok[self.excluded] = False
        return ok

    def contains(self, rows: np.ndarray) -> np.ndarray:
        """Elementwise: may each of ``rows`` (0 <= row < n) be a candidate."""
        rows = np.asarray(rows, np.int64)
        ex = self.excluded
        if len(ex) == 0:
            return np.ones(rows.shape, bool)
        pos = np.minimum(np.searchsorted(ex, rows), len(ex) - 1)
        return ex[pos] != rows

    def rows(self) -> np.ndarray:
        """Every allowed row (O(n))."""
        return np.flatnonzero(self.mask())

    def without(self, rows) -> Allowed:
        """These rows excluded as well."""
        r = np.asarray(rows, np.int64).reshape(-1)
        return Allowed(self.n, np.union1d(self.excluded, r[(r >= 0) & (r < self.n)]))


def sample_rows(valid: np.ndarray, size: int, rng: np.random.Generator) -> tuple[np.ndarray, bool]:
    """(sorted rows, all of them) of a uniform sample of ``size`` valid rows: every valid row when there are at most
    ``size``, else drawn without replacement up to 4x ``size`` valid rows (or when they are sparse), with
    replacement beyond (O(size), not O(n))."""
    n_valid = int(np.count_nonzero(valid))
    if n_valid <= size:
        return np.flatnonzero(valid), True
    if n_valid <= 4 * size or 4 * n_valid < len(valid):
        return np.sort(rng.choice(np.flatnonzero(valid), size, replace=False)), False
    rows = np.zeros(0, np.int64)
    while len(rows) < size:  # more than 1/4 of the rows are valid: a few rounds at most
        draw = rng.integers(0, len(valid), 2 * size)
        rows = np.concatenate([rows, draw[valid[draw]]])
    return np.sort(rows[:size]), False


class RetrievalIndex:
    """The channels of every stored keyframe plus per-row robot / rank (k-th stored frame of its robot) / seq,
    which the recent-window exclusion and the temporal filter use."""

    SPARSE = ("words", "layout")

    def __init__(self, gradient_dim: int, weights: ChannelWeights | None = None, exact_limit: int = 8192,
                 stats_sample: int = 1024, seed: int = 0, hog_dim: int | None = None, dense_storage: str = "float32"):
        self.weights = weights or ChannelWeights()
        self.words = SparseChannel()
        self.layout = SparseChannel()
        self.gradient = DenseChannel(gradient_dim, exact_limit=exact_limit, storage=dense_storage)
        self.hog = (DenseChannel(hog_dim, exact_limit=exact_limit, centred=True, storage=dense_storage)
                    if hog_dim else None)
        self.stats_sample = stats_sample  # rows scored for a centred HNSW channel's statistics (_stats_pool)
        self._score_moments: dict[str, ScoreMoments] = {}  # uncentred HNSW channels' exact statistics
        self._pools: dict[str, tuple[np.ndarray, int, bool]] = {}  # centred ones': sample rows, drawn at n, all?
        self._rng = np.random.default_rng(seed)
        self.n = 0
        self._robot = np.zeros(1024, np.int32)
        self._seq = np.zeros(1024, np.int64)
        self._rank = np.zeros(1024, np.int64)
        self._robot_codes: dict[str, int] = {}
        self._by_rank: dict[int, array] = {}  # robot code -> its rows in rank order (int32)
        self._removed = np.zeros(1024, bool)
        self._removed_rows: list[int] = []  # in removal order
        self._removed_sorted = np.zeros(0, np.int64)
        self._unordered: set[int] = set()  # robot codes whose seqs ever went down from one row to the next

    def __len__(self) -> int:
        return self.n

    def robot_code(self, robot_id: str) -> int:
        return self._robot_codes.setdefault(robot_id, len(self._robot_codes))

    def add(self, robot_id: str, seq: int, query: Query) -> int:
        self._check_dense([query])  # a refused vector (ValueError) leaves no channel a row ahead of the others
        self.words.add(query.words if query.words is not None else np.zeros(0, np.int64))
        self.layout.add(query.layout if query.layout is not None else np.zeros(0, np.int64))
        self.gradient.add(query.gradient)
        if self.hog is not None:
            self.hog.add(query.hog)
        return self._add_meta(robot_id, seq)

    def bulk_add(self, robots: list[str], seqs: list[int], queries: list[Query]) -> None:
        """Add many rows at once (restore from the store): the sparse channels are built in one go."""
        self._check_dense(queries)
        empty = np.zeros(0, np.int64)
        self.words.bulk_add([q.words if q.words is not None else empty for q in queries])
        self.layout.bulk_add([q.layout if q.layout is not None else empty for q in queries])
        self.gradient.bulk_add([q.gradient for q in queries])
        if self.hog is not None:
            self.hog.bulk_add([q.hog for q in queries])
        for robot_id, seq in zip(robots, seqs, strict=True):
            self._add_meta(robot_id, seq)
        for name in ("gradient", "hog"):  # a restored large map: its statistics now, not at the first query
            mom = self._moments_of(name)
            if mom is not None:
                mom.fold(self._removed[: self.n], force=True)

    def _check_dense(self, queries: list[Query]) -> None:
        for q in queries:
            if q.gradient is not None:
                self.gradient.check(q.gradient)
            if self.hog is not None and q.hog is not None:
                self.hog.check(q.hog)

    def _add_meta(self, robot_id: str, seq: int) -> int:
        code = self.robot_code(robot_id)
        row = self.n
        if row == len(self._robot):
            self._robot = np.concatenate([self._robot, np.zeros_like(self._robot)])
            self._seq = np.concatenate([self._seq, np.zeros_like(self._seq)])
            self._rank = np.concatenate([self._rank, np.zeros_like(self._rank)])
            self._removed = np.concatenate([self._removed, np.zeros_like(self._removed)])
        ranks = self._by_rank.setdefault(code, array("i"))
        rank = len(ranks)
        if rank and seq < self._seq[ranks[-1]]:
            self._unordered.add(code)  # its recent window is then found by a pass over its rows
        self._robot[row], self._seq[row], self._rank[row] = code, seq, rank
        ranks.append(row)
        self.n += 1
        return row

    def remove(self, row: int) -> None:
        """Never a candidate again (e.g. the stored frame was pruned); the row keeps its place in the index."""
        if not self._removed[row]:
            for mom in self._score_moments.values():
                mom.remove(row)
            self._removed[row] = True
            self._removed_rows.append(int(row))

    def robot_of(self, rows: np.ndarray) -> np.ndarray:
        return self._robot[rows]

    def seq_of(self, rows: np.ndarray) -> np.ndarray:
        return self._seq[rows]

    def rank_of(self, rows: np.ndarray) -> np.ndarray:
        return self._rank[rows]

    def row_at(self, code: int, rank: int) -> int | None:
        ranks = self._by_rank.get(code)
        return ranks[rank] if ranks is not None and 0 <= rank < len(ranks) else None

    def rows_at(self, codes: np.ndarray, ranks: np.ndarray) -> np.ndarray:
        """``row_at`` elementwise over arrays of (robot code, rank): the rows, -1 where there is none."""
        codes, ranks = np.asarray(codes, np.int64), np.asarray(ranks, np.int64)
        out = np.full(ranks.shape, -1, np.int64)
        for code in np.unique(codes).tolist():  # one step per robot, not per element
            by = self._by_rank.get(int(code))
            if by is None or len(by) == 0:
                continue
            table = np.frombuffer(by, np.int32)
            sel = (codes == code) & (ranks >= 0) & (ranks < len(table))
            out[sel] = table[ranks[sel]]
        return out

    def dense(self, name: str) -> DenseChannel | None:
        return self.gradient if name == "gradient" else self.hog if name == "hog" else None

    def dense_top(self, name: str, vec: np.ndarray, allowed: Allowed | np.ndarray,
                  k: int) -> tuple[np.ndarray, float, float]:
        """(top-k allowed rows, mean, standard deviation of the scores over the allowed rows) of one dense
        channel, as the fusion computes them (whatever its weight)."""
        ch = self.dense(name)
        allowed = allowed if isinstance(allowed, Allowed) else Allowed.from_mask(allowed)
        if ch is None or self.n == 0 or not allowed.any():
            return np.zeros(0, np.int64), 0.0, 1.0
        return self._dense(name, ch, np.asarray(vec, np.float32), allowed, k)

    def allowed(self, robot_id: str | None, seq: int | None, window: int) -> Allowed:
        """The rows that may be revisit candidates: not removed, not the same robot's frames with a seq above
        ``seq - window`` (its last ``window`` frames). O(window + removed rows), not O(n)."""
        if len(self._removed_sorted) != len(self._removed_rows):
            self._removed_sorted = np.sort(np.array(self._removed_rows, np.int64))
        ex = self._removed_sorted
        if robot_id is not None and seq is not None and robot_id in self._robot_codes:
            code = self._robot_codes[robot_id]
            ranks = self._by_rank.get(code, array("i"))
            lo = seq - window
            if code in self._unordered:
                rows = np.frombuffer(ranks, np.int32).astype(np.int64)
                recent = rows[self._seq[rows] > lo]
            else:  # seqs ascend with rank: the recent window is a tail of the robot's rows
                seqs = self._seq
                recent = np.array(ranks[bisect.bisect_right(ranks, lo, key=lambda r: seqs[r]):], np.int64)
            if len(recent):
                ex = np.union1d(ex, recent)
        return Allowed(self.n, ex)

    @staticmethod
    def _stats(s: np.ndarray, ok: np.ndarray) -> tuple[float, float]:
        """Mean and standard deviation of the scores of the allowed rows."""
        v = s[ok]
        if len(v) < 2:
            return 0.0, 1.0
        return float(v.mean()), float(v.std()) + 1e-6

    @staticmethod
    def _moments(count: int, total: float, sq: float) -> tuple[float, float]:
        """Mean and standard deviation of ``count`` scores from their sum and sum of squares."""
        if count < 2:
            return 0.0, 1.0
        mean = total / count
        return mean, float(np.sqrt(max(sq / count - mean * mean, 0.0))) + 1e-6

    def _sparse_candidates(self, ch: SparseChannel, terms: np.ndarray, allowed: Allowed, k: int,
                           shared: bool) -> tuple[SparseHits, np.ndarray, float, float] | None:
        """(the channel's scores, the ``k`` allowed rows of highest score, mean, standard deviation), None when
        the query has no known term. The statistics are over the allowed rows (``shared``: over those that share
        a term with the query); a row that shares no term is no candidate, except that every allowed row is one
        when there are at most ``k``, and on a map so small that the query's terms touch 1/8 of the rows but
        fewer than ``k`` allowed ones, the rest of the ``k`` are zero-score rows as ``np.argpartition`` picks
        them (the behaviour of the whole-vector selection this replaces, kept for equal candidates)."""
        kk = min(k, allowed.count)
        hits = ch.search(terms, allowed.excluded, kk if kk < allowed.count else 0)
        if hits is None:
            return None
        if kk == allowed.count:
            top = allowed.rows()
        elif 8 * hits.hits >= self.n and hits.count < kk:
            s = hits.acc[: self.n].copy()
            s[allowed.excluded] = -np.inf
            top = np.argpartition(-s, kk - 1)[:kk]
        else:
            top = hits.top
        if shared:
            m, sd = self._moments(hits.count, hits.total, hits.sq)
        else:
            m, sd = self._moments(allowed.count, hits.total, hits.sq)
        return hits, top, m, sd

    def _stats_pool(self, name: str, ch: DenseChannel, allowed: Allowed) -> np.ndarray:
        """The rows whose dense scores estimate a channel's mean / deviation (the allowed ones of a sample): all
        valid rows up to ``stats_sample``, else ``stats_sample`` of them drawn uniformly (without replacement up
        to 4x ``stats_sample`` valid rows, beyond that with replacement), drawn again once ``stats_sample`` rows
        were added (with all valid rows: at every new row). The same rows query after query: they stay in the
        CPU's cache (a fresh draw each query was ~0.5 ms of cache misses for 1024 1620-d rows at 100k rows), and
        successive frames' z-scores do not move with a new draw. O(sample + excluded) a query."""
        held = self._pools.get(name)
        if held is None or self.n - held[1] >= (1 if held[2] else self.stats_sample):
            rows, every = sample_rows(ch.valid, self.stats_sample, self._rng)
            held = self._pools[name] = (rows, self.n, every)
        return held[0][allowed.contains(held[0])]

    def _dense(self, name: str, ch: DenseChannel, qv: np.ndarray, allowed: Allowed, k: int):
        """(top-k allowed rows, mean, std) of a dense channel: exact scores of every row below the channel's
        ``exact_limit``, else its HNSW graph, and the statistics from the score moments (uncentred channels: exact)
        or a sample of rows (centred)."""
        full = ch.all_scores(qv)
        if full is not None:
            valid = ch.valid & allowed.mask()  # n <= exact_limit
            if not valid.any():
                return np.zeros(0, np.int64), 0.0, 1.0
            m, sd = self._stats(full, valid)
            s = np.where(valid, full, -np.inf)
            kk = min(k, int(valid.sum()))
            return np.argpartition(-s, kk - 1)[:kk], m, sd
        extra = 4 if ch.centred else 1  # the graph ranks uncentred cosines: rerank a wider set
        top, _ = ch.top(qv, extra * k, allowed.excluded)
        if ch.centred and len(top):
            top = top[np.argsort(-ch.row_scores(qv, top), kind="stable")]
        mom = self._moments_of(name)
        if mom is not None:  # exact, as below the limit (score_moments)
            m, sd = self._moments(*mom.sums(qv, allowed.excluded, self._removed[: self.n]))
        else:
            pool = self._stats_pool(name, ch, allowed)
            m, sd = self._stats(ch.row_scores(qv, pool), np.ones(len(pool), bool))
        return top[:k], m, sd

    def _moments_of(self, name: str) -> ScoreMoments | None:
        """The exact score moments of an uncentred dense channel past its exact limit (created then), else None."""
        mom = self._score_moments.get(name)
        if mom is None:
            ch = self.dense(name)
            if ch is None or ch.centred or ch.exact:
                return None
            mom = self._score_moments[name] = ScoreMoments(ch)
        return mom

    def query(self, q: Query, allowed: Allowed | np.ndarray, k: int = 20, extra_rows: np.ndarray | None = None,
              weights: ChannelWeights | None = None) -> Retrieved:
        """Top ``k`` allowed rows of each channel, their union (+ ``extra_rows``) scored by every channel and
        fused (``weights``: instead of the index's own). Channels the query lacks are left out of the fusion.
        ``allowed``: from ``allowed()`` (or an (n,) mask)."""
        allowed = allowed if isinstance(allowed, Allowed) else Allowed.from_mask(allowed)
        held: list[SparseHits] = []
        try:
            return self._query(q, allowed, k, extra_rows, weights or self.weights, held)
        finally:
            for hits in held:  # the channels' score buffers back, zeroed
                hits.release()

    def _query(self, q: Query, allowed: Allowed, k: int, extra_rows: np.ndarray | None, w: ChannelWeights,
               held: list[SparseHits]) -> Retrieved:
        empty = Retrieved(np.zeros(0, np.int64), np.zeros(0, np.float32))
        if self.n == 0 or not allowed.any():
            return empty
        per: dict[str, tuple[SparseHits | None, float, float, float]] = {}  # name -> (scores, mean, std, w)
        cand: list[np.ndarray] = []
        for name, ch, terms, weight in (("words", self.words, q.words, w.words),
                                        ("layout", self.layout, q.layout, w.layout)):
            if terms is None or weight <= 0:
                continue
            got = self._sparse_candidates(ch, terms, allowed, k, w.sparse_stats == "shared")
            if got is None:
                continue
            hits, top, m, sd = got
            held.append(hits)
            cand.append(top)
            per[name] = (hits, m, sd, weight)
        dense = {"gradient": (self.gradient, q.gradient, w.gradient)}
        if self.hog is not None:
            dense["hog"] = (self.hog, q.hog, w.hog)
        for name, (ch, vec, weight) in dense.items():
            if vec is None or weight <= 0:
                continue
            top, m, sd = self._dense(name, ch, np.asarray(vec, np.float32), allowed, k)
            cand.append(top)
            per[name] = (None, m, sd, weight)
        if extra_rows is not None and len(extra_rows):
            er = np.asarray(extra_rows, np.int64)
            er = er[(er >= 0) & (er < self.n)]
            cand.append(er[allowed.contains(er)])
        if not cand or not per:
            return empty
        rows = np.unique(np.concatenate(cand))
        if len(rows) == 0:
            return empty
        fused = np.zeros(len(rows), np.float32)
        total = 0.0
        zs: dict[str, np.ndarray] = {}
        for name, (hits, m, sd, weight) in per.items():
            if hits is None:
                ch, vec, _ = dense[name]
                vals = ch.row_scores(np.asarray(vec, np.float32), rows)
                z = np.where(ch.valid[rows], (vals - m) / sd, 0.0)
            else:
                v = hits.acc[rows]
                # sharing no term: no evidence
                z = np.where(v > 0, (v - m) / sd, 0.0) if w.sparse_stats == "shared" else (v - m) / sd
            z = np.asarray(z, np.float32)
            zs[name] = z
            fused += weight * z
            total += weight
        if w.normalise:
            fused /= np.float32(total)
        order = np.argsort(-fused, kind="stable")
        return Retrieved(rows[order], fused[order], {n: z[order] for n, z in zs.items()})
