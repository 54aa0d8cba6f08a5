"""Exact nearest 256-bit binary word by Hamming distance: the visual vocabulary's search (issue 16), and the
2-NN of the revisit verification's ratio test (``two_nearest``, below).

The same answer as faiss' binary flat search with k=1 (``faiss.knn_hamming``; the tests use it as the oracle):
the smallest Hamming distance over all words and, among words at that distance, the lowest row. The words are
held column-wise (``columns[j]``: the j-th 64-bit lane of every word), so the scan over the words is four
xor + popcount streams that LLVM vectorises (AVX-512 VPOPCNTQ / AVX2 where the CPU has them), reduced to their
minimum as one uint32 key per word (distance, then row): ~2.5x faster than the faiss wheel's flat search at 20k
words (measured in one process: benchmarks/bench_vocabulary.py, docs/revisits.md). Compiled once by numba at
import (cached beside this module); the kernel releases the GIL, so two robots' searches run on two cores.
"""

from __future__ import annotations

import llvmlite.ir as ir
import numpy as np
from numba import types
from numba.extending import intrinsic

from .jit import kernel

LANES = 4  # 64-bit lanes of a 256-bit ORB descriptor
NO_WORD = 8 * 8 * LANES + 1  # distance reported when there is no word at all (257)


@intrinsic
def _popcount(typingctx, x):
    """LLVM's ``ctpop`` on a uint64 (numba has no popcount of its own)."""
    sig = types.uint64(types.uint64)

    def codegen(context, builder, signature, args):
        fn = builder.module.declare_intrinsic("llvm.ctpop", [ir.IntType(64)])
        return builder.call(fn, args)

    return sig, codegen


_SIGNATURE = "void(uint64[:, ::1], uint64[::1], uint64[::1], uint64[::1], uint64[::1], int64, int64[::1], int64[::1])"
CHUNK_ROWS = 1 << 23  # a key = distance (9 bits) << 23 | row within a chunk of 2**23 rows: one uint32


def _nearest_py(q, c0, c1, c2, c3, chunk, out_row, out_dist):  # pragma: no cover (compiled)
    """Two queries per pass over the words (each word's lanes loaded once for both). The minimum of
    ``distance << 23 | row`` is the smallest distance and, among its words, the lowest row: one vectorised min
    reduction, no distance array and no scan for the row (1.3x faster than both). Rows in chunks of ``chunk``
    (<= 2**23); ``q`` has an even number of rows."""
    n = c0.shape[0]
    shift = np.uint32(23)
    mask = np.uint32(CHUNK_ROWS - 1)
    for a in range(0, q.shape[0], 2):
        a0, a1, a2, a3 = q[a, 0], q[a, 1], q[a, 2], q[a, 3]
        b0, b1, b2, b3 = q[a + 1, 0], q[a + 1, 1], q[a + 1, 2], q[a + 1, 3]
        row_a, dist_a, row_b, dist_b = -1, NO_WORD, -1, NO_WORD
        base = 0
        while base < n:
            m = min(n - base, chunk)
            d0, d1, d2, d3 = c0[base : base + m], c1[base : base + m], c2[base : base + m], c3[base : base + m]
            key_a = np.uint32(0xFFFFFFFF)
            key_b = np.uint32(0xFFFFFFFF)
            for w in range(m):  # the vectorised stream (on slices from 0: LLVM vectorises this form, not base + w)
                w0, w1, w2, w3 = d0[w], d1[w], d2[w], d3[w]
                x = np.uint32(_popcount(a0 ^ w0) + _popcount(a1 ^ w1) + _popcount(a2 ^ w2) + _popcount(a3 ^ w3))
                y = np.uint32(_popcount(b0 ^ w0) + _popcount(b1 ^ w1) + _popcount(b2 ^ w2) + _popcount(b3 ^ w3))
                r = np.uint32(w)
                key_a = min(key_a, (x << shift) | r)
                key_b = min(key_b, (y << shift) | r)
            if np.int64(key_a >> shift) < dist_a:  # strictly: an earlier chunk's row wins a tie
                dist_a, row_a = np.int64(key_a >> shift), base + np.int64(key_a & mask)
            if np.int64(key_b >> shift) < dist_b:
                dist_b, row_b = np.int64(key_b >> shift), base + np.int64(key_b & mask)
            base += m
        out_row[a], out_dist[a] = row_a, dist_a
        out_row[a + 1], out_dist[a + 1] = row_b, dist_b


_nearest_kernel = kernel(_SIGNATURE)(_nearest_py)  # compiled now (~1 s) or loaded from its cache (jit.py)


_TWO_SIGNATURE = ("void(uint64[:, ::1], uint64[::1], uint64[::1], uint64[::1], uint64[::1], int64[::1], int64[::1], "
                  "int64[::1])")


def _two_nearest_py(q, c0, c1, c2, c3, out_row, out_d1, out_d2):  # pragma: no cover (compiled)
    """Per query: the nearest train row (lowest row among equals), its distance and the second smallest distance
    (the next train row's; equal to the first on a tie). One vectorised pass stores the distances and reduces
    ``distance << 23 | row`` to its minimum, a second pass takes the minimum without the nearest row."""
    n = c0.shape[0]
    dist = np.empty(n, np.uint32)
    shift = np.uint32(23)
    mask = np.uint32(CHUNK_ROWS - 1)
    for a in range(q.shape[0]):
        a0, a1, a2, a3 = q[a, 0], q[a, 1], q[a, 2], q[a, 3]
        key = np.uint32(0xFFFFFFFF)
        for w in range(n):
            x = np.uint32(_popcount(a0 ^ c0[w]) + _popcount(a1 ^ c1[w]) + _popcount(a2 ^ c2[w])
                          + _popcount(a3 ^ c3[w]))
            dist[w] = x
            key = min(key, (x << shift) | np.uint32(w))
        best = np.int64(key & mask)
        dist[best] = np.uint32(NO_WORD)
        second = np.uint32(NO_WORD)
        for w in range(n):
            second = min(second, dist[w])
        out_row[a], out_d1[a], out_d2[a] = best, np.int64(key >> shift), np.int64(second)


_two_nearest_kernel = kernel(_TWO_SIGNATURE)(_two_nearest_py)


def as_lanes(descriptors: np.ndarray) -> np.ndarray:
    """(n, 32) uint8 descriptors -> (n, 4) uint64 lanes (a copy: aligned whatever the input's offset)."""
    d = np.ascontiguousarray(descriptors, dtype=np.uint8)
    if d.ndim != 2 or d.shape[1] != 8 * LANES:
        raise ValueError(f"descriptors must be (n, {8 * LANES}) uint8, got {d.shape}")
    out = np.empty((len(d), LANES), np.uint64)
    out.view(np.uint8).reshape(len(d), 8 * LANES)[:] = d
    return out


def nearest(queries: np.ndarray, columns: np.ndarray, start: int, stop: int,
            chunk_rows: int = CHUNK_ROWS) -> tuple[np.ndarray, np.ndarray]:
    """Nearest word of each query among rows ``start:stop`` of ``columns`` ((4, capacity) uint64, one row per
    lane): (rows relative to ``start``, int64 distances); rows -1 / distance 257 when the range is empty.
    ``queries``: (n, 32) uint8. ``chunk_rows`` (<= 2**23): rows per min-reduction (small in tests)."""
    if not 0 < chunk_rows <= CHUNK_ROWS:
        raise ValueError(f"chunk_rows must be in 1..{CHUNK_ROWS}, got {chunk_rows}")
    q = as_lanes(queries)
    nq = len(q)
    if nq % 2:  # the kernel takes queries in pairs: the last one twice
        q = np.concatenate([q, q[-1:]])
    rows = np.empty(len(q), np.int64)
    dist = np.empty(len(q), np.int64)
    if nq:
        c = [columns[j, start:stop] for j in range(LANES)]
        _nearest_kernel(q, c[0], c[1], c[2], c[3], int(chunk_rows), rows, dist)
    return rows[:nq], dist[:nq]


def two_nearest(queries: np.ndarray, train: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hamming 2-NN of each query among ``train`` (both (n, 32) uint8): (nearest row, its distance, the second
    smallest distance), int64; the same as faiss' binary flat search with k=2 (``IndexBinaryFlat.search``) and
    OpenCV's ``BFMatcher(NORM_HAMMING).knnMatch(k=2)`` up to the order of equal distances. Needs >= 2 train rows.
    Releases the GIL (Lowe's ratio test of the revisit verification, ``verification.ratio_matches``)."""
    t = as_lanes(train)
    if not 2 <= len(t) < CHUNK_ROWS:
        raise ValueError(f"two_nearest needs 2..{CHUNK_ROWS - 1} train rows, got {len(t)}")
    q = as_lanes(queries)
    cols = np.ascontiguousarray(t.T)
    rows, d1, d2 = (np.empty(len(q), np.int64) for _ in range(3))
    if len(q):
        _two_nearest_kernel(q, cols[0], cols[1], cols[2], cols[3], rows, d1, d2)
    return rows, d1, d2
