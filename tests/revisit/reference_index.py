"""The retrieval index's sparse channel and query as they were before the numba inverted file (semslam 25a16e6):
the plain reference the equivalence tests compare the index against (scipy sparse products over the postings, an
n-length allowed mask). The dense channels are the live ones (their storage is not what is compared).
"""

from __future__ import annotations

from array import array

import numpy as np
import scipy.sparse as sp

from semslam_core.retrieval_index import ChannelWeights, DenseChannel, Query, Retrieved, sample_rows


class SparseChannel:
    """tf-idf inverted file: per term, the rows that hold it and their tf weights, in two growable C arrays
    (``array.array``: adding a row appends to its own terms' postings only, 8 bytes per posting, never a merge;
    queries read them as numpy views). Score of row d for query q: ``sum_t tf_q(t) idf(t)^2 tf_d(t) /
    ||tf_q idf||``, with ``tf_d`` the L2-normalised term counts of d and ``idf(t) = log(N / df(t))`` at query
    time; a query reads only the postings of its own terms and sums them with one sparse-to-dense scatter."""

    def __init__(self, max_df: float = 0.05):
        self.max_df = max_df  # terms in more than this share of the rows are stop words: skipped by queries
        self.n = 0
        self._rows: list[array] = []  # term -> rows holding it (int32, ascending)
        self._tf: list[array] = []  # term -> tf_d(t) of each of those rows (float32)
        self._df = np.zeros(0, np.int64)

    @staticmethod
    def _weights(terms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(unique terms, L2-normalised counts as float32) of a bag of terms (negative ids ignored)."""
        t = np.asarray(terms, np.int64)
        t = t[t >= 0]
        if len(t) == 0:
            return t, np.zeros(0, np.float32)
        u, c = np.unique(t, return_counts=True)
        w = c.astype(np.float32)
        return u, w / np.float32(np.linalg.norm(w))

    def _grow(self, top_term: int) -> None:
        if top_term > len(self._df):
            new = max(top_term, 2 * len(self._df)) - len(self._df)
            self._df = np.concatenate([self._df, np.zeros(new, np.int64)])
            self._rows.extend(array("i") for _ in range(new))
            self._tf.extend(array("f") for _ in range(new))

    def add(self, terms: np.ndarray) -> int:
        u, w = self._weights(terms)
        row = self.n
        if len(u):
            self._grow(int(u[-1]) + 1)
            self._df[u] += 1
        rows, tf = self._rows, self._tf
        for t, wt in zip(u.tolist(), w.tolist(), strict=True):  # this row's terms, not the stored rows
            rows[t].append(row)
            tf[t].append(wt)
        self.n += 1
        return row

    def bulk_add(self, rows_terms: list[np.ndarray]) -> None:
        """Add many rows at once (rebuilding the index from stored vectors): postings sorted by term in one go."""
        tfs = [self._weights(t) for t in rows_terms]
        lengths = np.array([len(u) for u, _ in tfs], np.int64)
        if lengths.sum():
            terms = np.concatenate([u for u, _ in tfs])
            weights = np.concatenate([w for _, w in tfs])
            rows = np.repeat(np.arange(self.n, self.n + len(tfs), dtype=np.int32), lengths)
            self._grow(int(terms.max()) + 1)
            order = np.argsort(terms, kind="stable")  # stable: rows stay ascending within a term
            terms, rows, weights = terms[order], rows[order], weights[order]
            starts = np.flatnonzero(np.r_[True, terms[1:] != terms[:-1]])
            ends = np.r_[starts[1:], len(terms)]
            for s0, e0 in zip(starts.tolist(), ends.tolist(), strict=True):  # one step per distinct term
                t = int(terms[s0])
                self._rows[t].frombytes(rows[s0:e0].tobytes())
                self._tf[t].frombytes(weights[s0:e0].tobytes())
                self._df[t] += e0 - s0
        self.n += len(tfs)

    def scores(self, terms: np.ndarray) -> np.ndarray | None:
        """Similarity of the query to every stored row (n,), ``None`` when the query has no known term."""
        u, w = self._weights(terms)
        if len(u) == 0 or self.n == 0:
            return None
        known = u < len(self._df)
        u, w = u[known], w[known]
        df = self._df[u]
        keep = (df > 0) & ((df <= self.max_df * self.n) | (self.n < 200))
        u, w, df = u[keep], w[keep], df[keep]
        if len(u) == 0:
            return None
        idf = np.log(self.n / df).astype(np.float32)
        qw = w * idf
        qn = float(np.linalg.norm(qw))
        if qn == 0.0:
            return np.zeros(self.n, np.float32)
        qv = (qw * idf) / np.float32(qn)
        ts = u.tolist()
        rows = np.concatenate([np.frombuffer(self._rows[t], np.int32) for t in ts])
        vals = np.concatenate([np.frombuffer(self._tf[t], np.float32) for t in ts])
        # the query's postings as a (query terms x rows) CSR matrix: one sparse vector-matrix product sums them
        indptr = np.zeros(len(ts) + 1, np.int64)
        np.cumsum(df, out=indptr[1:])
        post = sp.csr_matrix((vals, rows, indptr), shape=(len(ts), self.n))
        return np.asarray(qv @ post, np.float32).ravel()



class ReferenceIndex:
    """The channels of every stored keyframe plus per-row robot / rank (k-th stored frame of its robot) / seq,
    which the recent-window exclusion and the temporal filter use."""

    SPARSE = ("words", "layout")

    def __init__(self, gradient_dim: int, weights: ChannelWeights | None = None, exact_limit: int = 8192,
                 stats_sample: int = 1024, seed: int = 0, hog_dim: int | None = None):
        self.weights = weights or ChannelWeights()
        self.words = SparseChannel()
        self.layout = SparseChannel()
        self.gradient = DenseChannel(gradient_dim, exact_limit=exact_limit)
        self.hog = DenseChannel(hog_dim, exact_limit=exact_limit, centred=True) if hog_dim else None
        self.stats_sample = stats_sample
        self._rng = np.random.default_rng(seed)
        self._pools: dict[str, tuple[np.ndarray, int, bool]] = {}
        self.n = 0
        self._robot = np.zeros(1024, np.int32)
        self._seq = np.zeros(1024, np.int64)
        self._rank = np.zeros(1024, np.int64)
        self._robot_codes: dict[str, int] = {}
        self._by_rank: dict[int, array] = {}  # robot code -> its rows in rank order (int32)
        self._removed = np.zeros(1024, bool)

    def __len__(self) -> int:
        return self.n

    def robot_code(self, robot_id: str) -> int:
        return self._robot_codes.setdefault(robot_id, len(self._robot_codes))

    def add(self, robot_id: str, seq: int, query: Query) -> int:
        self.words.add(query.words if query.words is not None else np.zeros(0, np.int64))
        self.layout.add(query.layout if query.layout is not None else np.zeros(0, np.int64))
        self.gradient.add(query.gradient)
        if self.hog is not None:
            self.hog.add(query.hog)
        return self._add_meta(robot_id, seq)

    def bulk_add(self, robots: list[str], seqs: list[int], queries: list[Query]) -> None:
        """Add many rows at once (restore from the store): the sparse channels are built in one go."""
        empty = np.zeros(0, np.int64)
        self.words.bulk_add([q.words if q.words is not None else empty for q in queries])
        self.layout.bulk_add([q.layout if q.layout is not None else empty for q in queries])
        self.gradient.bulk_add([q.gradient for q in queries])
        if self.hog is not None:
            self.hog.bulk_add([q.hog for q in queries])
        for robot_id, seq in zip(robots, seqs, strict=True):
            self._add_meta(robot_id, seq)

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
        self._robot[row], self._seq[row], self._rank[row] = code, seq, rank
        ranks.append(row)
        self.n += 1
        return row

    def remove(self, row: int) -> None:
        """Never a candidate again (e.g. the stored frame was pruned); the row keeps its place in the index."""
        self._removed[row] = True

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

    def dense_top(self, name: str, vec: np.ndarray, allowed: np.ndarray, k: int) -> tuple[np.ndarray, float, float]:
        """(top-k allowed rows, mean, standard deviation of the scores over the allowed rows) of one dense
        channel, as the fusion computes them (whatever its weight)."""
        ch = self.dense(name)
        if ch is None or self.n == 0 or not allowed.any():
            return np.zeros(0, np.int64), 0.0, 1.0
        return self._dense(name, ch, np.asarray(vec, np.float32), allowed, k, int(self.n - allowed.sum()))

    def allowed(self, robot_id: str | None, seq: int | None, window: int) -> np.ndarray:
        """Mask (n,) of rows that may be revisit candidates: not the same robot's last ``window`` frames."""
        ok = ~self._removed[: self.n]
        if robot_id is not None and seq is not None and robot_id in self._robot_codes:
            code = self._robot_codes[robot_id]
            ok &= ~((self._robot[: self.n] == code) & (self._seq[: self.n] > seq - window))
        return ok

    @staticmethod
    def _stats(s: np.ndarray, ok: np.ndarray, excluded: np.ndarray | None = None) -> tuple[float, float]:
        """Mean and standard deviation of the scores of the allowed rows (sums, no copy of the allowed rows)."""
        if excluded is None:
            v = s[ok]
            if len(v) < 2:
                return 0.0, 1.0
            return float(v.mean()), float(v.std()) + 1e-6
        n = len(s) - len(excluded)
        if n < 2:
            return 0.0, 1.0
        ex = s[excluded].astype(np.float64)
        total = float(s.sum(dtype=np.float64)) - float(ex.sum())
        sq = float(np.dot(s, s)) - float(np.dot(ex, ex))
        mean = total / n
        return mean, float(np.sqrt(max(sq / n - mean * mean, 0.0))) + 1e-6

    @staticmethod
    def _shared_stats(s: np.ndarray, allowed: np.ndarray) -> tuple[float, float]:
        """Mean and standard deviation over the allowed rows that share a term with the query (score > 0)."""
        v = s[allowed & (s > 0)]
        if len(v) < 2:
            return 0.0, 1.0
        return float(v.mean()), float(v.std()) + 1e-6

    @staticmethod
    def _sparse_candidates(s: np.ndarray, allowed: np.ndarray, excluded: np.ndarray, n_allowed: int, k: int,
                           shared: bool) -> tuple[np.ndarray, float, float]:
        """The ``k`` allowed rows of highest score (all allowed rows when there are at most ``k``) and the mean /
        standard deviation of the scores over the allowed rows (``shared``: over those that share a term with the
        query). When the query's postings touched few rows only those are looked at (the others score 0, and a
        row that shares no term is no candidate); otherwise the whole score vector is (the excluded rows' scores
        are then set to -inf)."""
        kk = min(k, n_allowed)
        hit = np.flatnonzero(s)
        if 8 * len(hit) < len(s):
            hit = hit[allowed[hit]]
            v = s[hit].astype(np.float64)
            if kk == n_allowed:
                top = np.flatnonzero(allowed)
            elif len(hit) > kk:
                top = hit[np.argpartition(-v, kk - 1)[:kk]]
            else:
                top = hit
            if shared:
                return top, *(ReferenceIndex._stats(v, np.ones(len(v), bool)))
            total, sq = float(v.sum()), float(np.square(v).sum())
        else:
            if shared:
                m, sd = ReferenceIndex._shared_stats(s, allowed)
            else:
                ex = s[excluded].astype(np.float64)
                # float32 products summed without BLAS (no thread pool for one n-element dot)
                total = float(s.sum(dtype=np.float64)) - float(ex.sum())
                sq = float(np.einsum("i,i->", s, s)) - float(np.square(ex).sum())
            s[excluded] = -np.inf
            top = np.flatnonzero(allowed) if kk == n_allowed else np.argpartition(-s, kk - 1)[:kk]
            if shared:
                return top, m, sd
        if n_allowed < 2:
            return top, 0.0, 1.0
        mean = total / n_allowed
        return top, mean, float(np.sqrt(max(sq / n_allowed - mean * mean, 0.0))) + 1e-6

    def _stats_pool(self, name: str, ch: DenseChannel, allowed: np.ndarray) -> np.ndarray:
        """The allowed rows of a sample of the channel's valid rows: all of them up to ``stats_sample``, else
        ``stats_sample`` drawn uniformly (without replacement up to 4x ``stats_sample`` valid rows, beyond that
        with replacement), drawn again after ``stats_sample`` rows were added (with all valid rows: every row)."""
        held = self._pools.get(name)
        if held is None or self.n - held[1] >= (1 if held[2] else self.stats_sample):
            rows, every = sample_rows(ch.valid, self.stats_sample, self._rng)  # the index's sampler: same draws
            held = self._pools[name] = (rows, self.n, every)
        return held[0][allowed[held[0]]]

    def _dense(self, name: str, ch: DenseChannel, qv: np.ndarray, allowed: np.ndarray, k: int, n_ex: int):
        """(top-k allowed rows, mean, std) of a dense channel: exact scores of every row below the channel's
        ``exact_limit``, else its HNSW graph and a sample of rows for the statistics."""
        full = ch.all_scores(qv)
        valid = ch.valid & allowed
        if full is not None:
            if not valid.any():
                return np.zeros(0, np.int64), 0.0, 1.0
            m, sd = self._stats(full, valid)
            s = np.where(valid, full, -np.inf)
            kk = min(k, int(valid.sum()))
            return np.argpartition(-s, kk - 1)[:kk], m, sd
        extra = 4 if ch.centred else 1  # the graph ranks uncentred cosines: rerank a wider set
        top, _ = ch.top(qv, extra * k, np.flatnonzero(~allowed))  # a filtered graph search
        if ch.centred and len(top):
            top = top[np.argsort(-ch.row_scores(qv, top), kind="stable")]
        if ch.centred:
            pool = self._stats_pool(name, ch, allowed)
            m, sd = self._stats(ch.row_scores(qv, pool), np.ones(len(pool), bool))
        else:  # scores linear in the rows: statistics over every valid allowed row (the index's score moments)
            m, sd = self._stats(ch.row_scores(qv, np.arange(ch.n)), valid)
        return top[:k], m, sd

    def query(self, q: Query, allowed: np.ndarray, k: int = 20, extra_rows: np.ndarray | None = None,
              weights: ChannelWeights | None = None) -> Retrieved:
        """Top ``k`` allowed rows of each channel, their union (+ ``extra_rows``) scored by every channel and
        fused (``weights``: instead of the index's own). Channels the query lacks are left out of the fusion."""
        empty = Retrieved(np.zeros(0, np.int64), np.zeros(0, np.float32))
        if self.n == 0 or not allowed.any():
            return empty
        w = weights or self.weights
        excluded = np.flatnonzero(~allowed)
        n_allowed = self.n - len(excluded)
        per: dict[str, tuple[np.ndarray | None, float, float, float]] = {}  # name -> (all scores, mean, std, w)
        cand: list[np.ndarray] = []
        for name, ch, terms, weight in (("words", self.words, q.words, w.words),
                                        ("layout", self.layout, q.layout, w.layout)):
            if terms is None or weight <= 0:
                continue
            s = ch.scores(terms)
            if s is None:
                continue
            top, m, sd = self._sparse_candidates(s, allowed, excluded, n_allowed, k, w.sparse_stats == "shared")
            cand.append(top)
            per[name] = (s, m, sd, weight)
        dense = {"gradient": (self.gradient, q.gradient, w.gradient)}
        if self.hog is not None:
            dense["hog"] = (self.hog, q.hog, w.hog)
        for name, (ch, vec, weight) in dense.items():
            if vec is None or weight <= 0:
                continue
            top, m, sd = self._dense(name, ch, np.asarray(vec, np.float32), allowed, k, len(excluded))
            cand.append(top)
            per[name] = (None, m, sd, weight)
        if extra_rows is not None and len(extra_rows):
            er = np.asarray(extra_rows, np.int64)
            cand.append(er[(er >= 0) & (er < self.n)][allowed[er[(er >= 0) & (er < self.n)]]])
        if not cand or not per:
            return empty
        rows = np.unique(np.concatenate(cand))
        if len(rows) == 0:
            return empty
        fused = np.zeros(len(rows), np.float32)
        total = 0.0
        zs: dict[str, np.ndarray] = {}
        for name, (s, m, sd, weight) in per.items():
            if s is None:
                ch, vec, _ = dense[name]
                vals = ch.row_scores(np.asarray(vec, np.float32), rows)
                z = np.where(ch.valid[rows], (vals - m) / sd, 0.0)
            else:
                v = s[rows]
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
