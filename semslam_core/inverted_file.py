"""Inverted file of the sparse retrieval channels (visual words, ART layout terms; beyond the thesis): tf-idf scores
of a query against every stored row, summed by a numba kernel over the postings of the query's own terms only.

Per term, the rows that hold it in one growable C array (``array.array`` of uint32, created when the term is first
used: adding a row appends to its own terms' postings only, never a merge). A posting is 4 bytes (issue 16,
memory; it was an int32 row and a float32 tf, 8 bytes): ``row << 8 | count``, the row's count of the term (1..255;
0: more, its tf is in a small side table), and each row's norm (float32) is kept once; the kernel computes the tf
as ``float32(count) / norm``, the very float32 division the previous representation stored, so scores are the same
to the bit. Rows are 24-bit: a channel holds up to 2^24 rows. A query hands the kernel the
addresses of its terms' arrays (no gather of the postings into one array first: that copy cost more than the
sums), the kernel adds them into a reused float32 buffer and takes the allowed rows' statistics and top k (a size-k
heap) from the rows its postings touched (all rows when the postings outnumber them), so nothing of size n is
allocated or sorted per query. The channel's lock keeps adds (which may reallocate a term's array) from running
between a query's taking the addresses and the end of its kernel; the kernel releases the GIL (each query sums into
a buffer of its own), so another robot's pixel work runs on the other core meanwhile.
Checked against the scipy implementation it replaces (tests/revisit/reference_index.py).
"""

from __future__ import annotations

import threading
from array import array

import numba
import numpy as np
from numba import types
from numba.extending import intrinsic

from .jit import kernel

_njit = kernel  # compiled at import with a signature, else on first use (semslam_core/jit.py)


def _pointer(dtype):
    """An intrinsic casting an address (int64) to a pointer to ``dtype`` (for ``numba.carray``)."""

    @intrinsic
    def cast(typingctx, addr):
        sig = types.CPointer(dtype)(types.int64)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(types.CPointer(dtype)))

        return sig, codegen

    return cast


_uint32_at = _pointer(types.uint32)

ROW_BITS = 24  # a posting: row << 8 | count
MAX_ROWS = 1 << ROW_BITS
MAX_COUNT = 255  # a higher count is posted as 0, its tf kept in the channel's side table


@_njit()
def _wide_tf(keys, tfs, key):  # pragma: no cover (compiled)
    """The tf of (term << 32 | row) ``key`` in the sorted side table of counts above MAX_COUNT."""
    lo, hi = 0, keys.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return tfs[lo]


@_njit()
def _heap_push(hv, hr, size, k, v, r):  # pragma: no cover (compiled)
    """Keep the k best (score, then lowest row) in a min-heap whose root is the worst kept; returns its size."""
    if size < k:
        i = size
        size += 1
    elif v > hv[0] or (v == hv[0] and r < hr[0]):
        i = 0  # replace the root, sift down
        while True:
            c = 2 * i + 1
            if c >= size:
                break
            if c + 1 < size and (hv[c + 1] < hv[c] or (hv[c + 1] == hv[c] and hr[c + 1] > hr[c])):
                c += 1
            if hv[c] < v or (hv[c] == v and hr[c] > r):
                hv[i], hr[i] = hv[c], hr[c]
                i = c
            else:
                break
        hv[i], hr[i] = v, r
        return size
    else:
        return size
    while i > 0:  # sift up the new leaf
        p = (i - 1) // 2
        if hv[p] > v or (hv[p] == v and hr[p] < r):
            hv[i], hr[i] = hv[p], hr[p]
            i = p
        else:
            break
    hv[i], hr[i] = v, r
    return size


@_njit(inline="always")
def _posting(v, q, norm, wide_keys, wide_tf, high):  # pragma: no cover (compiled)
    """(row, tf * q) of posting ``v`` of a term whose id is ``high >> 32``: tf = float32(count) / norm[row], the
    float32 division ``SparseChannel._weights`` makes, or the side table's tf for a count above MAX_COUNT."""
    r = np.int64(v >> 8)
    c = v & 255
    tf = np.float32(np.float32(c) / norm[r]) if c else _wide_tf(wide_keys, wide_tf, high | r)
    return r, np.float32(tf * q)


@_njit("void(int64[::1], int64[::1], int64[::1], float32[::1], float32[::1], int64, int32[::1], int64[::1], "
       "int64, int64[::1], float64[::1], float32[::1], int64[::1], float32[::1])")
def _search(post_at, terms, df, qv, acc, n, touched, excluded, k, top, out, norm, wide_keys,
            wide_tf):  # pragma: no cover (compiled)
    """acc[d] = sum_t qv_t tf_d(t) over the query's terms, term ``terms[t]``'s ``df[t]`` postings at the address
    ``post_at[t]`` (row << 8 | count; tf = float32(count) / norm[row], count 0: the side table ``wide_keys`` /
    ``wide_tf``; float32, in term order: the scipy product's sums),
    then the excluded rows zeroed; over the allowed rows with a score: count, sum, sum of squares (float64) and
    the top ``k`` rows into ``top``. ``touched`` (len >= the postings, or len 0: scan all n rows instead) collects
    the rows the postings reached. out = [touched count or -1, allowed scored rows, excluded scored rows, kept,
    sum, sum of squares]."""
    track = touched.shape[0] > 0
    m = 0
    for j in range(qv.shape[0]):
        q = qv[j]
        post = numba.carray(_uint32_at(post_at[j]), (df[j],))
        high = np.int64(terms[j]) << 32
        if track:
            for i in range(df[j]):
                r, p = _posting(post[i], q, norm, wide_keys, wide_tf, high)
                if p > 0:  # (a zero product would leave the row unscored: no second entry in ``touched``)
                    if acc[r] == 0:
                        touched[m] = r
                        m += 1
                    acc[r] += p
        else:
            for i in range(df[j]):
                r, p = _posting(post[i], q, norm, wide_keys, wide_tf, high)
                acc[r] += p
    hit_ex = 0
    for i in range(excluded.shape[0]):
        r = excluded[i]
        if acc[r] > 0:
            hit_ex += 1
            acc[r] = 0
    hv = np.empty(max(k, 1), np.float32)
    size = 0
    count = 0
    total = 0.0
    sq = 0.0
    if track:
        for i in range(m):
            r = touched[i]
            v = acc[r]
            if v > 0:
                count += 1
                total += v
                sq += np.float64(v) * v
                if size < k or v > hv[0] or (v == hv[0] and r < top[0]):
                    size = _heap_push(hv, top, size, k, v, r)
    else:  # every row: sums in four independent chains (unscored rows add 0), rows ascending (a tie never wins)
        t1 = t2 = t3 = s1 = s2 = s3 = 0.0
        c1 = c2 = c3 = 0
        stop = n - n % 4
        for i in range(0, stop, 4):
            v0, v1, v2, v3 = acc[i], acc[i + 1], acc[i + 2], acc[i + 3]
            total += v0
            t1 += v1
            t2 += v2
            t3 += v3
            sq += np.float64(v0) * v0
            s1 += np.float64(v1) * v1
            s2 += np.float64(v2) * v2
            s3 += np.float64(v3) * v3
            count += v0 > 0
            c1 += v1 > 0
            c2 += v2 > 0
            c3 += v3 > 0
            if k > 0 and max(max(v0, v1), max(v2, v3)) > (hv[0] if size == k else 0):
                for r in range(i, i + 4):
                    v = acc[r]
                    if v > 0 and (size < k or v > hv[0]):
                        size = _heap_push(hv, top, size, k, v, r)
        for r in range(stop, n):
            v = acc[r]
            total += v
            sq += np.float64(v) * v
            count += v > 0
            if v > 0 and k > 0 and (size < k or v > hv[0]):
                size = _heap_push(hv, top, size, k, v, r)
        total += t1 + t2 + t3
        sq += s1 + s2 + s3
        count += c1 + c2 + c3
    out[0] = m if track else -1
    out[1] = count
    out[2] = hit_ex
    out[3] = size
    out[4] = total
    out[5] = sq


class SparseChannel:
    """tf-idf inverted file. Score of row d for query q: ``sum_t tf_q(t) idf(t)^2 tf_d(t) / ||tf_q idf||``, with
    ``tf_d`` the L2-normalised term counts of d and ``idf(t) = log(N / df(t))`` at query time; terms in more than
    ``max_df`` of the rows are stop words (skipped by queries once the channel holds 200 rows)."""

    def __init__(self, max_df: float = 0.05):
        self.max_df = max_df  # terms in more than this share of the rows are stop words: skipped by queries
        self.n = 0
        self._post: list[array | None] = []  # term -> its postings, row << 8 | count (uint32, rows ascending)
        self._df = np.zeros(0, np.int64)
        self._norm = np.zeros(1024, np.float32)  # row -> the L2 norm of its counts (float32)
        self._wide_keys = np.zeros(0, np.int64)  # term << 32 | row of the postings with a count > MAX_COUNT, sorted
        self._wide_tf = np.zeros(0, np.float32)  # ... and their tf
        self._buffers: list[np.ndarray] = []  # free score buffers (float32, zero)
        self._lock = threading.Lock()  # adds vs a query's array addresses

    @staticmethod
    def _counts(terms: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.float32]:
        """(unique terms, their counts, the float32 L2 norm of the counts) of a bag of terms (negative ids
        ignored)."""
        t = np.asarray(terms, np.int64)
        t = t[t >= 0]
        if len(t) == 0:
            return t, np.zeros(0, np.int64), np.float32(0)
        u, c = np.unique(t, return_counts=True)
        return u, c, np.float32(np.linalg.norm(c.astype(np.float32)))

    @classmethod
    def _weights(cls, terms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(unique terms, L2-normalised counts as float32) of a bag of terms (negative ids ignored)."""
        u, c, norm = cls._counts(terms)
        if len(u) == 0:
            return u, np.zeros(0, np.float32)
        return u, c.astype(np.float32) / norm

    def _grow(self, top_term: int, rows: int) -> None:
        """Room for terms below ``top_term`` (their arrays made when first used) and ``rows`` more rows."""
        if top_term > len(self._df):
            self._df = np.concatenate([self._df, np.zeros(max(top_term, 2 * len(self._df)) - len(self._df), np.int64)])
        if len(self._post) < top_term:
            self._post.extend([None] * (top_term - len(self._post)))
        need = self.n + rows
        if need > MAX_ROWS:
            raise OverflowError(f"a sparse channel holds at most {MAX_ROWS} rows")
        if need > len(self._norm):
            norm = np.zeros(max(need, 2 * len(self._norm)), np.float32)
            norm[: self.n] = self._norm[: self.n]
            self._norm = norm

    def _postings(self, t: int) -> array:
        a = self._post[t]
        if a is None:
            a = self._post[t] = array("I")
        return a

    def _widen(self, keys: np.ndarray, tfs: np.ndarray) -> None:
        """Counts above MAX_COUNT (rare: a term more than 255 times in one row): their exact tf by key."""
        k = np.concatenate([self._wide_keys, keys])
        order = np.argsort(k, kind="stable")
        self._wide_keys, self._wide_tf = k[order], np.concatenate([self._wide_tf, tfs])[order]

    def add(self, terms: np.ndarray) -> int:
        got = self._counts(terms)
        with self._lock:
            return self._add(*got)

    def _add(self, u: np.ndarray, c: np.ndarray, norm: np.float32) -> int:
        row = self.n
        self._grow(int(u[-1]) + 1 if len(u) else 0, 1)
        if len(u):
            self._df[u] += 1
            self._norm[row] = norm
            wide = c > MAX_COUNT
            if wide.any():
                self._widen((u[wide] << 32) | row, c[wide].astype(np.float32) / norm)
            posts = ((np.int64(row) << 8) | np.where(wide, 0, c)).tolist()
            for t, v in zip(u.tolist(), posts, strict=True):  # this row's terms, not the stored rows
                self._postings(t).append(v)
        self.n += 1
        return row

    def bulk_add(self, rows_terms: list[np.ndarray]) -> None:
        """Add many rows at once (rebuilding the index from stored vectors): postings sorted by term in one go."""
        counts = [self._counts(t) for t in rows_terms]
        with self._lock:
            self._bulk_add(counts)

    def _bulk_add(self, counts: list[tuple[np.ndarray, np.ndarray, np.float32]]) -> None:
        lengths = np.array([len(u) for u, _, _ in counts], np.int64)
        self._grow(max((int(u[-1]) + 1 for u, _, _ in counts if len(u)), default=0), len(counts))
        self._norm[self.n : self.n + len(counts)] = [nrm for _, _, nrm in counts]
        if lengths.sum():
            terms = np.concatenate([u for u, _, _ in counts])
            c = np.concatenate([c for _, c, _ in counts])
            rows = np.repeat(np.arange(self.n, self.n + len(counts), dtype=np.int64), lengths)
            wide = c > MAX_COUNT
            if wide.any():
                self._widen((terms[wide] << 32) | rows[wide], c[wide].astype(np.float32) / self._norm[rows[wide]])
            posts = ((rows << 8) | np.where(wide, 0, c)).astype(np.uint32)
            order = np.argsort(terms, kind="stable")  # stable: rows stay ascending within a term
            terms, posts = terms[order], posts[order]
            starts = np.flatnonzero(np.r_[True, terms[1:] != terms[:-1]])
            ends = np.r_[starts[1:], len(terms)]
            for s0, e0 in zip(starts.tolist(), ends.tolist(), strict=True):  # one step per distinct term
                t = int(terms[s0])
                self._postings(t).frombytes(posts[s0:e0].tobytes())
                self._df[t] += e0 - s0
        self.n += len(counts)

    def nbytes(self) -> int:
        """Bytes of the postings held (their arrays' capacity included) and the per-row norms."""
        return (sum(a.buffer_info()[1] * a.itemsize for a in self._post if a is not None) + self._norm.nbytes
                + self._df.nbytes + self._wide_keys.nbytes + self._wide_tf.nbytes)

    def _query_weights(self, terms: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(query terms that are no stop word, their ``tf_q idf^2 / ||tf_q idf||``), None without a known term."""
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
        qv = (qw * idf) / np.float32(qn) if qn > 0.0 else np.zeros(len(u), np.float32)
        nz = qv > 0  # a term in every row (idf 0) adds nothing
        return u[nz], qv[nz]

    def search(self, terms: np.ndarray, excluded: np.ndarray, k: int) -> SparseHits | None:
        """The query's scores (``None`` when it has no known term) with the statistics and top ``k`` (0: none)
        of the rows not in ``excluded`` (sorted rows) that share a term with it. ``release()`` the result."""
        qw = self._query_weights(terms)
        if qw is None:
            return None
        u, qv = qw
        acc = self._buffers.pop() if self._buffers else np.zeros(0, np.float32)
        if len(acc) < self.n:
            acc = np.zeros(max(1024, self.n + self.n // 4), np.float32)
        df = self._df[u]
        postings = int(df.sum())
        touched = np.empty(postings if 2 * postings < self.n else 0, np.int32)
        top = np.empty(max(k, 1), np.int64)
        out = np.zeros(6, np.float64)
        ts = u.tolist()
        excluded = np.ascontiguousarray(excluded, np.int64)
        with self._lock:
            post_at = np.array([self._post[t].buffer_info()[0] for t in ts], np.int64)
            _search(post_at, u, df, qv, acc, self.n, touched, excluded, int(k), top, out, self._norm,
                    self._wide_keys, self._wide_tf)
        m = int(out[0])
        return SparseHits(self, acc, touched[:m] if m >= 0 else None, self.n, int(out[1]), int(out[2]),
                          float(out[4]), float(out[5]), top[: int(out[3])])

    def scores(self, terms: np.ndarray) -> np.ndarray | None:
        """Similarity of the query to every stored row (n,), ``None`` when the query has no known term."""
        hits = self.search(terms, np.zeros(0, np.int64), 0)
        if hits is None:
            return None
        s = hits.acc[: self.n].copy()
        hits.release()
        return s


class SparseHits:
    """One sparse query's scores (``acc``, a borrowed buffer: excluded rows zeroed) and the kernel's figures."""

    def __init__(self, ch: SparseChannel, acc: np.ndarray, touched: np.ndarray | None, n: int, count: int,
                 hit_excluded: int, total: float, sq: float, top: np.ndarray):
        self._ch, self.acc, self._touched, self.n = ch, acc, touched, n
        self.count = count  # allowed rows with a score > 0
        self.hits = count + hit_excluded  # rows with a score > 0, excluded ones included
        self.total, self.sq, self.top = total, sq, top

    def release(self) -> None:
        """Zero the buffer where it was written and hand it back to the channel."""
        if self.acc is None:
            return
        if self._touched is None:
            self.acc[: self.n] = 0.0
        else:
            self.acc[self._touched] = 0.0
        self._ch._buffers.append(self.acc)
        self.acc = None
