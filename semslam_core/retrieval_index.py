"""Retrieval index over stored keyframes (beyond the thesis): incremental add, k-nearest candidates by library
calls (scipy.sparse inverted files, numpy / faiss for dense vectors), never a Python loop over stored places.

Rows are positions 0..n-1 in insertion order; the caller maps rows to frame ids. Each channel scores the query
against every stored row (sparse: through the inverted file, touching only the postings of the query's terms;
dense: exact faiss flat index up to ``exact_limit`` rows, a faiss HNSW graph beyond). Channels are fused by
z-scores against
the distribution of the query's similarities over the stored rows (RTAB-Map's likelihood normalisation), so
the fusion needs no per-dataset scale: ``fused = sum_c w_c * z_c`` over the channels present in the query (a
weighted sum: measured better than the mean on both benchmark sets, because a channel that carries nothing on a
dataset then does not halve the others).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import faiss
import numpy as np
import scipy.sparse as sp


class SparseChannel:
    """tf-idf inverted file. Postings live in a scipy CSR matrix (terms x rows) plus, for the rows added since the
    last merge, per-term posting lists; the delta is merged (one ``sp.hstack``) when it reaches a quarter of the
    index (at least ``merge_every`` rows), so adding stays amortised O(terms of the row). Score of row d for
    query q: ``sum_t tf_q(t) idf(t)^2 tf_d(t) / ||tf_q idf||``, with ``tf_d`` the L2-normalised term counts of d
    and ``idf(t) = log(N / df(t))`` at query time."""

    def __init__(self, merge_every: int = 1024, max_df: float = 0.05):
        self.merge_every = merge_every
        self.max_df = max_df  # terms in more than this share of the rows are stop words: skipped by queries
        self.n = 0
        self._main = sp.csr_matrix((0, 0), dtype=np.float32)  # (terms, rows)
        self._main_rows = 0
        self._delta: list[tuple[int, np.ndarray, np.ndarray]] = []
        self._dpost: dict[int, tuple[list[int], list[float]]] = {}
        self._df = np.zeros(0, np.int64)

    @staticmethod
    def _tf(terms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(terms, np.int64)
        t = t[t >= 0]
        if len(t) == 0:
            return t, np.zeros(0, np.float32)
        u, c = np.unique(t, return_counts=True)
        w = c.astype(np.float32)
        return u, w / np.float32(np.linalg.norm(w))

    def _count(self, u: np.ndarray) -> None:
        if len(u):
            top = int(u[-1]) + 1
            if top > len(self._df):
                self._df = np.concatenate([self._df, np.zeros(max(top - len(self._df), len(self._df)), np.int64)])
            self._df[u] += 1

    def add(self, terms: np.ndarray) -> int:
        u, w = self._tf(terms)
        row = self.n
        self.n += 1
        self._count(u)
        self._delta.append((row, u, w))
        for t, wt in zip(u.tolist(), w.tolist(), strict=True):  # this row's terms, not the stored rows
            post = self._dpost.get(t)
            if post is None:
                post = self._dpost[t] = ([], [])
            post[0].append(row)
            post[1].append(wt)
        if len(self._delta) >= max(self.merge_every, self.n // 4):
            self._merge()
        return row

    def bulk_add(self, rows_terms: list[np.ndarray]) -> None:
        """Add many rows at once (rebuilding the index from stored vectors): one matrix, no per-row work."""
        if self._delta:
            self._merge()
        tfs = [self._tf(t) for t in rows_terms]
        for u, _ in tfs:
            self._count(u)
        self._delta = [(self.n + i, u, w) for i, (u, w) in enumerate(tfs)]
        self.n += len(tfs)
        self._merge()

    def _merge(self) -> None:
        n_terms = len(self._df)
        if self._delta:
            cols = np.concatenate([np.full(len(u), r - self._main_rows, np.int64) for r, u, _ in self._delta])
            rows = np.concatenate([u for _, u, _ in self._delta])
            vals = np.concatenate([w for _, _, w in self._delta])
        else:
            cols = rows = np.zeros(0, np.int64)
            vals = np.zeros(0, np.float32)
        delta = sp.csr_matrix((vals, (rows, cols)), shape=(n_terms, self.n - self._main_rows), dtype=np.float32)
        main = self._main
        if main.shape[0] < n_terms:  # new terms: empty rows at the bottom
            indptr = np.concatenate([main.indptr, np.full(n_terms - main.shape[0], main.indptr[-1])])
            main = sp.csr_matrix((main.data, main.indices, indptr), shape=(n_terms, main.shape[1]))
        self._main = sp.hstack([main, delta], format="csr", dtype=np.float32)
        self._main_rows = self.n
        self._delta = []
        self._dpost = {}

    def scores(self, terms: np.ndarray) -> np.ndarray | None:
        """Similarity of the query to every stored row (n,), ``None`` when the query has no known term."""
        u, w = self._tf(terms)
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
        out = np.zeros(self.n, np.float32)
        if self._main_rows:
            inm = u < self._main.shape[0]
            if inm.any():
                out[: self._main_rows] = np.asarray(qv[inm] @ self._main[u[inm]]).ravel()
        if self._dpost:
            r_parts, w_parts = [], []
            for t, qt in zip(u.tolist(), qv.tolist(), strict=True):  # the query's terms
                post = self._dpost.get(t)
                if post is not None:
                    r_parts.append(np.asarray(post[0], np.int64))
                    w_parts.append(np.asarray(post[1], np.float32) * np.float32(qt))
            if r_parts:
                out[self._main_rows :] += np.bincount(np.concatenate(r_parts) - self._main_rows,
                                                      weights=np.concatenate(w_parts),
                                                      minlength=self.n - self._main_rows).astype(np.float32)
        return out


class DenseChannel:
    """Unit vectors; rows without a vector are zero. Exact numpy inner products up to ``exact_limit`` rows,
    then a faiss HNSW graph (inner product) over the rows, kept up to date incrementally."""

    def __init__(self, dim: int, exact_limit: int = 20_000, hnsw_m: int = 16, ef_search: int = 96):
        self.dim = dim
        self.exact_limit = exact_limit
        self.hnsw_m = hnsw_m
        self.ef_search = ef_search
        self.n = 0
        self._x = np.zeros((1024, dim), np.float32)
        self._valid = np.zeros(1024, bool)
        self._hnsw: faiss.IndexHNSWFlat | None = None
        self._hnsw_rows = 0
        self._flat: faiss.IndexFlatIP | None = None
        self._flat_rows = 0

    @property
    def matrix(self) -> np.ndarray:
        return self._x[: self.n]

    @property
    def valid(self) -> np.ndarray:
        return self._valid[: self.n]

    def add(self, v: np.ndarray | None) -> int:
        if self.n == len(self._x):
            self._x = np.concatenate([self._x, np.zeros_like(self._x)])
            self._valid = np.concatenate([self._valid, np.zeros_like(self._valid)])
        if v is not None:
            v = np.asarray(v, np.float32).reshape(-1)
            if v.shape[0] != self.dim:
                raise ValueError(f"dense vector has {v.shape[0]} values, channel dim is {self.dim}")
            self._x[self.n] = v
            self._valid[self.n] = True
        row = self.n
        self.n += 1
        if self._hnsw is not None or self.n > self.exact_limit:
            self._sync_hnsw()
        return row

    def bulk_add(self, vectors: list[np.ndarray | None]) -> None:
        """Many rows at once (restore): one copy, one HNSW insertion batch."""
        need = self.n + len(vectors)
        if need > len(self._x):
            cap = max(need, 2 * len(self._x))
            x = np.zeros((cap, self.dim), np.float32)
            x[: self.n] = self._x[: self.n]
            valid = np.zeros(cap, bool)
            valid[: self.n] = self._valid[: self.n]
            self._x, self._valid = x, valid
        for i, v in enumerate(vectors):
            if v is not None:
                self._x[self.n + i] = np.asarray(v, np.float32).reshape(self.dim)
                self._valid[self.n + i] = True
        self.n = need
        if self._hnsw is not None or self.n > self.exact_limit:
            self._sync_hnsw()

    def _sync_hnsw(self) -> None:
        if self._hnsw is None:
            self._flat = None  # the graph takes over
            self._hnsw = faiss.IndexHNSWFlat(self.dim, self.hnsw_m, faiss.METRIC_INNER_PRODUCT)
            self._hnsw.hnsw.efSearch = self.ef_search
        if self._hnsw_rows < self.n:
            self._hnsw.add(self._x[self._hnsw_rows : self.n])
            self._hnsw_rows = self.n

    def row_scores(self, q: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return self._x[rows] @ q

    def top(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray | None]:
        """(top-k rows, None): exact (faiss flat inner product, one thread) below ``exact_limit`` rows, HNSW
        above. Callers estimate score statistics from a sample of rows (``row_scores``)."""
        if self._hnsw is None:
            if self._flat is None:
                self._flat = faiss.IndexFlatIP(self.dim)
            if self._flat_rows < self.n:
                self._flat.add(self._x[self._flat_rows : self.n])
                self._flat_rows = self.n
            _, idx = self._flat.search(q[None, :], min(k, self.n))
        else:
            _, idx = self._hnsw.search(q[None, :], min(k, self.n))
        idx = idx[0]
        return idx[idx >= 0].astype(np.int64), None


@dataclass
class ChannelWeights:
    words: float = 1.0
    gradient: float = 2.0
    layout: float = 0.5
    normalise: bool = False  # True: fused = weighted mean of the channels' z-scores (default: weighted sum)


@dataclass
class Query:
    """A keyframe's retrieval vectors as the index sees them (any may be missing)."""

    words: np.ndarray | None = None  # visual word ids
    gradient: np.ndarray | None = None  # unit vector
    layout: np.ndarray | None = None  # ART layout terms


@dataclass
class Retrieved:
    rows: np.ndarray  # candidate rows, best fused score first
    fused: np.ndarray  # fused z-score per candidate
    channels: dict[str, np.ndarray] = field(default_factory=dict)  # z-score per channel per candidate


class RetrievalIndex:
    """The channels of every stored keyframe plus per-row robot / rank (k-th stored frame of its robot) / seq,
    which the recent-window exclusion and the temporal filter use."""

    SPARSE = ("words", "layout")

    def __init__(self, gradient_dim: int, weights: ChannelWeights | None = None, exact_limit: int = 20_000,
                 stats_sample: int = 1024, seed: int = 0):
        self.weights = weights or ChannelWeights()
        self.words = SparseChannel()
        self.layout = SparseChannel()
        self.gradient = DenseChannel(gradient_dim, exact_limit=exact_limit)
        self.stats_sample = stats_sample
        self._rng = np.random.default_rng(seed)
        self.n = 0
        self._robot = np.zeros(1024, np.int32)
        self._seq = np.zeros(1024, np.int64)
        self._rank = np.zeros(1024, np.int64)
        self._robot_codes: dict[str, int] = {}
        self._robot_count: dict[int, int] = {}
        self._by_rank: dict[tuple[int, int], int] = {}
        self._removed = np.zeros(1024, bool)

    def __len__(self) -> int:
        return self.n

    def robot_code(self, robot_id: str) -> int:
        return self._robot_codes.setdefault(robot_id, len(self._robot_codes))

    def add(self, robot_id: str, seq: int, query: Query) -> int:
        self.words.add(query.words if query.words is not None else np.zeros(0, np.int64))
        self.layout.add(query.layout if query.layout is not None else np.zeros(0, np.int64))
        self.gradient.add(query.gradient)
        return self._add_meta(robot_id, seq)

    def bulk_add(self, robots: list[str], seqs: list[int], queries: list[Query]) -> None:
        """Add many rows at once (restore from the store): the sparse channels are built in one go."""
        empty = np.zeros(0, np.int64)
        self.words.bulk_add([q.words if q.words is not None else empty for q in queries])
        self.layout.bulk_add([q.layout if q.layout is not None else empty for q in queries])
        self.gradient.bulk_add([q.gradient for q in queries])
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
        rank = self._robot_count.get(code, 0)
        self._robot_count[code] = rank + 1
        self._robot[row], self._seq[row], self._rank[row] = code, seq, rank
        self._by_rank[(code, rank)] = row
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
        return self._by_rank.get((code, rank))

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

    def query(self, q: Query, allowed: np.ndarray, k: int = 20, extra_rows: np.ndarray | None = None) -> Retrieved:
        """Top ``k`` allowed rows of each channel, their union (+ ``extra_rows``) scored by every channel and
        fused. Channels the query lacks are left out of the fusion."""
        empty = Retrieved(np.zeros(0, np.int64), np.zeros(0, np.float32))
        if self.n == 0 or not allowed.any():
            return empty
        w = self.weights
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
            m, sd = self._stats(s, allowed, excluded)
            s[excluded] = -np.inf
            kk = min(k, n_allowed)
            cand.append(np.argpartition(-s, kk - 1)[:kk])
            per[name] = (s, m, sd, weight)
        if q.gradient is not None and w.gradient > 0:
            gq = np.asarray(q.gradient, np.float32)
            n_ex = int((~allowed).sum())
            top, s = self.gradient.top(gq, k + n_ex)
            top = top[allowed[top]][:k]
            cand.append(top)
            valid = self.gradient.valid & allowed
            if s is None:
                pool = np.flatnonzero(valid)
                if len(pool) > self.stats_sample:
                    pool = self._rng.choice(pool, self.stats_sample, replace=False)
                sample = self.gradient.row_scores(gq, pool)
                m, sd = self._stats(sample, np.ones(len(sample), bool))
            else:
                m, sd = self._stats(s, valid)
            per["gradient"] = (None, m, sd, w.gradient)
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
            if name == "gradient":
                vals = self.gradient.row_scores(np.asarray(q.gradient, np.float32), rows)
                z = np.where(self.gradient.valid[rows], (vals - m) / sd, 0.0)
            else:
                z = (s[rows] - m) / sd
            z = np.asarray(z, np.float32)
            zs[name] = z
            fused += weight * z
            total += weight
        if w.normalise:
            fused /= np.float32(total)
        order = np.argsort(-fused, kind="stable")
        return Retrieved(rows[order], fused[order], {n: z[order] for n, z in zs.items()})
