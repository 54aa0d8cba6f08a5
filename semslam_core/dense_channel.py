"""The retrieval index's dense channels (semslam_core.retrieval_index): unit vectors scored by inner products,
exactly (every row) up to ``exact_limit`` rows, by a faiss HNSW graph beyond.

Compact rows (issue 16, memory): the rows may be kept as 16-bit (or 8-bit) integer codes with one float32 scale
per row, ``x ~ codes * scale``, ``scale = max|x| / qmax``; inner products with float32 query vectors are computed
from the codes by one numba kernel (no float32 copy of the rows). The rounding error of a component is at most
``scale / 2``, for an int16 row ``max|x| / 65534``: cosines move by ~1e-5 (the tests bound it) for 2 bytes saved
per value (the hog channel's 1620 values: 3.2 KB per keyframe); no benchmark figure moved (docs/revisits.md).
``uint8``: unsigned codes 0..255 (``scale = max x / 255``, half the step of int8's 127 levels) for rows with no
negative value, which the gradient grid and hog rows are by construction (magnitude-weighted histograms); a row
with a negative value is refused (``ValueError``, before anything is stored) rather than stored wrong. The
service default: no recognition figure worse than int16's (docs/revisits.md), 1 byte per value instead of 2.
The kernel releases the GIL and is compiled once at import (cached beside this module, as semslam_core.hamming).
"""

from __future__ import annotations

from array import array

import faiss
import numpy as np

from .jit import kernel

STORAGE = {"float32": np.float32, "int16": np.int16, "int8": np.int8, "uint8": np.uint8}
QMAX = {"int16": 32767.0, "int8": 127.0, "uint8": 255.0}
CODES = ("int16", "int8", "uint8")  # the code dtypes the kernels are compiled for
UNSIGNED = ("uint8",)


def check_codable(x: np.ndarray, storage: str) -> None:
    """``ValueError`` when ``storage`` is unsigned and a row of ``x`` (n, d) has a negative value (it has no code)."""
    if storage in UNSIGNED and x.size and float(x.min()) < 0.0:
        rows = np.flatnonzero(x.min(axis=1) < 0)
        raise ValueError(f"dense storage {storage!r} holds non-negative values only: row(s) {rows[:5].tolist()} "
                         f"have a negative value (min {float(x.min()):.3g}); use int16 or float32 storage")


def encode(x: np.ndarray, storage: str) -> tuple[np.ndarray, np.ndarray]:
    """(codes (n, d) of ``storage``'s dtype, scales (n,) float32) of float rows ``x`` (n, d); zero rows: scale 0."""
    x = np.asarray(x, np.float32)
    x = x.reshape(1, -1) if x.ndim == 1 else x
    check_codable(x, storage)
    peak = np.abs(x).max(axis=1) if x.shape[1] else np.zeros(len(x), np.float32)
    scale = (peak / np.float32(QMAX[storage])).astype(np.float32)
    safe = np.where(scale > 0, scale, np.float32(1.0))
    codes = np.rint(x / safe[:, None]).astype(STORAGE[storage])
    return codes, scale


def decode(codes: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """float32 rows of ``encode``'s codes."""
    return codes.astype(np.float32) * scale[:, None]


def _products_py(codes, scale, rows, qs, out):  # pragma: no cover (compiled)
    """``out[i, j] = (codes[rows[i]] * scale[rows[i]]) . qs[j]`` in float32 (the inner loop LLVM vectorises)."""
    d = codes.shape[1]
    m = qs.shape[0]
    for i in range(rows.shape[0]):
        r = rows[i]
        c = codes[r]
        for j in range(m):
            q = qs[j]
            acc = np.float32(0.0)
            for k in range(d):
                acc += np.float32(c[k]) * q[k]
            out[i, j] = acc * scale[r]


_SIGNATURES = [f"void({t}[:, ::1], float32[::1], int64[::1], float32[:, ::1], float32[:, ::1])"
               for t in CODES]
_products_kernel = kernel(_SIGNATURES, fastmath=True)(_products_py)  # compiled now (semslam_core/jit.py)


def _pair_products_py(codes, scale, rows, qidx, qs, out):  # pragma: no cover (compiled)
    """``out[p] = (codes[rows[p]] * scale[rows[p]]) . qs[qidx[p]]``: ``_products_py``'s inner loop for one pair at a
    time, so each product is the same float32 value as there (tested)."""
    d = codes.shape[1]
    for p in range(rows.shape[0]):
        r = rows[p]
        c = codes[r]
        q = qs[qidx[p]]
        acc = np.float32(0.0)
        for k in range(d):
            acc += np.float32(c[k]) * q[k]
        out[p] = acc * scale[r]


_pair_products_kernel = kernel([f"void({t}[:, ::1], float32[::1], int64[::1], int64[::1], float32[:, ::1], "
                                f"float32[::1])" for t in CODES], fastmath=True)(_pair_products_py)


def pair_products(codes: np.ndarray, scale: np.ndarray, rows: np.ndarray, qidx: np.ndarray,
                  qs: np.ndarray) -> np.ndarray:
    """(len(rows),) float32 inner products of coded row ``rows[p]`` with query row ``qs[qidx[p]]``."""
    rows = np.ascontiguousarray(rows, np.int64)
    qidx = np.ascontiguousarray(qidx, np.int64)
    qs = np.ascontiguousarray(np.asarray(qs, np.float32).reshape(-1, codes.shape[1]))
    out = np.empty(len(rows), np.float32)
    if len(rows):
        _pair_products_kernel(codes, scale, rows, qidx, qs, out)
    return out


def centred_cosine(xq, qm, xm, mm: float, qn):
    """cos(x - mu, q - mu) of unit rows x from the products x.q (``xq``), q.mu (``qm``), x.mu (``xm``), mu.mu
    (``mm``) and |q - mu| (``qn``), broadcast together: the centring without a centred copy of the rows, the same
    float operations for one query (``row_scores``), several (``scores_many``) or pairs (``scores_pairs``)."""
    xn = np.sqrt(np.maximum(1.0 - 2.0 * xm + mm, 1e-12))
    return (xq - qm - xm + mm) / (qn * xn)


def products(codes: np.ndarray, scale: np.ndarray, rows: np.ndarray, qs: np.ndarray) -> np.ndarray:
    """(len(rows), len(qs)) float32 inner products of the coded rows ``rows`` with the float query rows ``qs``."""
    rows = np.ascontiguousarray(rows, np.int64)
    qs = np.ascontiguousarray(np.asarray(qs, np.float32).reshape(-1, codes.shape[1]))
    out = np.empty((len(rows), len(qs)), np.float32)
    if len(rows) and len(qs):
        _products_kernel(codes, scale, rows, qs, out)
    return out


class DenseChannel:
    """Unit vectors; rows without a vector are zero. Exact inner products of every row up to ``exact_limit``
    rows, then a faiss HNSW graph (inner product) over the rows, kept up to date incrementally. ``storage``: the
    rows as float32, or as int16 / int8 / uint8 codes with a float32 scale per row (``encode``: 2x / 4x / 4x
    fewer bytes per keyframe, uint8 for non-negative rows only; scores from the codes by a numba kernel). The HNSW
    graph holds its own copy of the rows that have a vector, as float16 by default (``graph_storage``; half the
    bytes of float32 and faster: at 1620-d and 20k rows, a row added in 0.28 vs 0.49 ms, a k=80 search 0.21 vs
    0.30 ms; the graph only proposes candidates, their scores come from the rows)."""

    def __init__(self, dim: int, exact_limit: int = 8192, hnsw_m: int = 16, ef_search: int = 96,
                 centred: bool = False, storage: str = "float32", graph_storage: str = "fp16"):
        if storage not in STORAGE:
            raise ValueError(f"dense storage {storage!r}: one of {sorted(STORAGE)}")
        if graph_storage not in ("float32", "fp16"):
            raise ValueError(f"graph storage {graph_storage!r}: float32 or fp16")
        self.graph_storage = graph_storage
        self.dim = dim
        self.storage = storage
        self.centred = centred  # scores are cosines of (x - mean) and (q - mean), mean over the valid rows
        self._sum = np.zeros(dim, np.float64)
        self._count = 0
        self.exact_limit = exact_limit
        self.hnsw_m = hnsw_m
        self.ef_search = ef_search
        self.n = 0
        self._x = np.zeros((1024, dim), STORAGE[storage])
        self._scale = np.zeros(1024 if storage != "float32" else 0, np.float32)
        self._valid = np.zeros(1024, bool)
        self._hnsw: faiss.IndexHNSW | None = None
        self._hnsw_rows = 0  # rows [0, _hnsw_rows) were offered to the graph; those with a vector are in it
        self._graph_rows = array("q")  # graph id -> row, ascending (rows without a vector are not in the graph)

    @property
    def matrix(self) -> np.ndarray:
        """The stored rows as float32 (decoded: a copy unless the storage is float32)."""
        return self.decoded(slice(0, self.n))

    @property
    def valid(self) -> np.ndarray:
        return self._valid[: self.n]

    @property
    def exact(self) -> bool:
        """Every row is scored (``all_scores``); False once past ``exact_limit`` (the HNSW graph)."""
        return self._hnsw is None and self.n <= self.exact_limit

    def nbytes(self) -> int:
        """Bytes of the rows held (capacity included; the HNSW graph not)."""
        return self._x.nbytes + self._scale.nbytes + self._valid.nbytes

    def decoded(self, rows: np.ndarray | slice) -> np.ndarray:
        """float32 of the stored rows ``rows`` (an index array, or a slice: a view for float32 storage)."""
        if self.storage == "float32":
            return self._x[rows]
        return decode(self._x[rows], self._scale[rows])

    def _put(self, row: int, v: np.ndarray) -> None:
        if self.storage == "float32":
            self._x[row] = v
        else:
            codes, scale = encode(v, self.storage)
            self._x[row], self._scale[row] = codes[0], scale[0]

    def check(self, v) -> np.ndarray:
        """``v`` as a float32 row the channel can store, else ``ValueError`` (wrong length; a negative value for
        unsigned storage): ``add`` and ``bulk_add`` check before they change anything."""
        v = np.asarray(v, np.float32).reshape(-1)
        if v.shape[0] != self.dim:
            raise ValueError(f"dense vector has {v.shape[0]} values, channel dim is {self.dim}")
        check_codable(v[None, :], self.storage)
        return v

    def add(self, v: np.ndarray | None) -> int:
        v = None if v is None else self.check(v)
        if self.n == len(self._x):
            self._grow(2 * len(self._x))
        self._x[self.n] = 0
        if v is not None:
            self._put(self.n, v)
            self._valid[self.n] = True
            self._sum += v
            self._count += 1
        row = self.n
        self.n += 1
        if self._hnsw is not None or self.n > self.exact_limit:
            self._sync_hnsw()
        return row

    def bulk_add(self, vectors: list[np.ndarray | None]) -> None:
        """Many rows at once (restore): one pass, one HNSW insertion batch."""
        checked = [None if v is None else self.check(v) for v in vectors]
        need = self.n + len(vectors)
        if need > len(self._x):
            self._grow(max(need, 2 * len(self._x)))
        self._x[self.n : need] = 0
        have = [i for i, v in enumerate(checked) if v is not None]
        if have:
            rows = np.asarray(have, np.int64) + self.n
            v = np.stack([checked[i] for i in have])
            if self.storage == "float32":
                self._x[rows] = v
            else:
                self._x[rows], self._scale[rows] = encode(v, self.storage)
            self._valid[rows] = True
            self._sum += v.sum(axis=0, dtype=np.float64)
            self._count += len(have)
        self.n = need
        if self._hnsw is not None or self.n > self.exact_limit:
            self._sync_hnsw()

    def _grow(self, cap: int) -> None:
        """Room for ``cap`` rows: the new rows are left unwritten (np.empty: pages become resident as rows are
        added, not all at once), every row is written (zero or the vector) when it is added."""
        x = np.empty((cap, self.dim), self._x.dtype)
        x[: self.n] = self._x[: self.n]
        if self.storage != "float32":
            scale = np.zeros(cap, np.float32)
            scale[: self.n] = self._scale[: self.n]
            self._scale = scale
        valid = np.zeros(cap, bool)
        valid[: self.n] = self._valid[: self.n]
        self._x, self._valid = x, valid

    def _sync_hnsw(self) -> None:
        if self._hnsw is None:
            self._hnsw = (faiss.IndexHNSWFlat(self.dim, self.hnsw_m, faiss.METRIC_INNER_PRODUCT)
                          if self.graph_storage == "float32" else
                          faiss.IndexHNSWSQ(self.dim, faiss.ScalarQuantizer.QT_fp16, self.hnsw_m,
                                            faiss.METRIC_INNER_PRODUCT))
            self._hnsw.hnsw.efSearch = self.ef_search
        if self._hnsw_rows < self.n:
            rows = np.flatnonzero(self._valid[self._hnsw_rows : self.n]) + self._hnsw_rows
            if len(rows):
                self._hnsw.add(np.ascontiguousarray(self.decoded(rows)))
                self._graph_rows.extend(rows.tolist())
            self._hnsw_rows = self.n

    @property
    def mean(self) -> np.ndarray | None:
        return (self._sum / self._count).astype(np.float32) if self.centred and self._count > 1 else None

    def _products(self, rows, qs: np.ndarray) -> np.ndarray:
        """(len(rows), len(qs)) inner products of stored rows (an index array or a slice) with float32 rows ``qs``:
        BLAS on float32 rows, the numba kernel (``products``) on codes."""
        if self.storage == "float32":
            return self._x[rows] @ qs.T
        if isinstance(rows, slice):
            rows = np.arange(*rows.indices(self.n), dtype=np.int64)
        return products(self._x, self._scale, rows, qs)

    def row_scores(self, q: np.ndarray, rows) -> np.ndarray:
        mu = self.mean
        q = np.asarray(q, np.float32)
        if mu is None:
            return self._products(rows, q[None, :])[:, 0]
        return self._centred(q, self._products(rows, np.stack([q, mu])), mu)

    @staticmethod
    def _centred(q: np.ndarray, xq_xm: np.ndarray, mu: np.ndarray) -> np.ndarray:
        """cos(x - mu, q - mu) for unit rows x, from their products ``xq_xm`` = x @ [q, mu] (one pass over the
        rows, no centred copy)."""
        return centred_cosine(xq_xm[:, 0], float(q @ mu), xq_xm[:, 1], float(mu @ mu),
                              float(np.linalg.norm(q - mu)) + 1e-9).astype(np.float32)

    def scores_many(self, qs: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """(len(qs), len(rows)) scores of several query vectors against some rows (centred like ``row_scores``),
        one matrix product; rows without a vector: NaN."""
        qs = np.asarray(qs, np.float32).reshape(-1, self.dim)
        mu = self.mean
        # float32 rows: BLAS (0.25 vs 0.93 ms for einsum at 260 rows x 12 vectors x 1620 on one thread; BLAS' pool
        # at one thread, as the CLI and daemon set it: service.cli.limit_native_threads)
        if mu is None:
            s = self._products(rows, qs).T
        else:
            xq = self._products(rows, np.concatenate([qs, mu[None, :]]))  # (rows, len(qs) + 1)
            qn = np.linalg.norm(qs - mu[None, :], axis=1) + 1e-9
            s = centred_cosine(xq[:, :-1].T, (qs @ mu)[:, None], xq[:, -1][None, :], float(mu @ mu), qn[:, None])
        return np.where(self._valid[rows][None, :], s, np.nan)

    def scores_pairs(self, qs: np.ndarray, qidx: np.ndarray, rows: np.ndarray,
                     span: np.ndarray | None = None) -> np.ndarray:
        """``scores_many(qs, rows)[qidx, arange]``: the score of query vector ``qs[qidx[p]]`` against row
        ``rows[p]`` for each pair only (the sequence windows read a few stored frames per robot frame, not all of
        them for every frame); rows without a vector NaN, not scored. The same values to the bit: coded rows through
        ``_products_py``'s loop one pair at a time and the centring through the same float32 operations; float32
        rows (BLAS, whose sums depend on the shapes) through one ``scores_many`` over ``span`` (sorted, holding
        every row asked for; default: their union)."""
        qs = np.asarray(qs, np.float32).reshape(-1, self.dim)
        qidx, rows = np.asarray(qidx, np.int64), np.asarray(rows, np.int64)
        if self.storage == "float32":
            every = span if span is not None else np.unique(rows)
            return self.scores_many(qs, every)[qidx, np.searchsorted(every, rows)]
        out = np.full(len(rows), np.nan, np.float32)
        ok = self._valid[rows]
        r, j = rows[ok], qidx[ok]
        xq = pair_products(self._x, self._scale, r, j, qs)
        mu = self.mean
        if mu is None:
            out[ok] = xq
            return out
        every, at = np.unique(r, return_inverse=True)  # scores_many's centring, pair by pair
        xm = pair_products(self._x, self._scale, every, np.zeros(len(every), np.int64), mu[None, :])
        qn = np.linalg.norm(qs - mu[None, :], axis=1) + 1e-9
        out[ok] = centred_cosine(xq, (qs @ mu)[j], xm[at], float(mu @ mu), qn[j])
        return out

    def all_scores(self, q: np.ndarray) -> np.ndarray | None:
        """Scores of every row (invalid rows: -inf) when the channel is exact (below ``exact_limit``), else None."""
        if not self.exact:
            return None
        s = self.row_scores(q, slice(0, self.n))
        s[~self._valid[: self.n]] = -np.inf
        return s

    def top(self, q: np.ndarray, k: int, excluded: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """(top-k rows, None) by inner product (uncentred) among the rows not in ``excluded`` (sorted unique rows):
        exact below ``exact_limit`` rows, HNSW above (a filtered search: excluded rows are passed over in the graph,
        never returned, so k rows come back however many are excluded). Callers take score statistics elsewhere
        (``retrieval_index``)."""
        q = np.asarray(q, np.float32)
        kk = min(k, self.n)
        if kk <= 0:
            return np.zeros(0, np.int64), None
        ex = np.zeros(0, np.int64) if excluded is None else np.asarray(excluded, np.int64)
        if self._hnsw is None:
            s = self._products(slice(0, self.n), q[None, :])[:, 0]
            s[~self._valid[: self.n]] = -np.inf
            s[ex] = -np.inf
            idx = np.argpartition(-s, kk - 1)[:kk]
            idx = idx[np.argsort(-s[idx], kind="stable")]
            return idx[np.isfinite(s[idx])].astype(np.int64), None
        graph_rows = np.frombuffer(self._graph_rows, np.int64) if len(self._graph_rows) else np.zeros(0, np.int64)
        if len(graph_rows) == 0:
            return np.zeros(0, np.int64), None
        params = None
        if len(ex):  # the excluded rows' graph ids: O(excluded log n) to find, a hash set to build; not O(n)
            at = np.minimum(np.searchsorted(graph_rows, ex), len(graph_rows) - 1)
            gid = at[graph_rows[at] == ex]
            if len(gid):
                params = faiss.SearchParametersHNSW(sel=faiss.IDSelectorNot(faiss.IDSelectorBatch(gid)),
                                                    efSearch=self.ef_search)
        _, idx = self._hnsw.search(q[None, :], min(kk, len(graph_rows)), params=params)
        idx = idx[0]
        return graph_rows[idx[idx >= 0]], None
