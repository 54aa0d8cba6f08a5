"""Exact nearest 256-bit binary word by Hamming distance: the visual vocabulary's search (issue 16).

The same answer as faiss' binary flat search with k=1 (``faiss.knn_hamming``; the tests use it as the oracle):
the smallest Hamming distance over all words and, among words at that distance, the lowest row. The words are
held column-wise (``columns[j]``: the j-th 64-bit lane of every word), so the scan over the words is four
xor + popcount streams that LLVM vectorises (AVX-512 VPOPCNTQ / AVX2 where the CPU has them): ~2x faster than
the faiss wheel's flat search at 20k words (~0.55 vs ~1.1 ns per 256-bit pair, measured in one process;
docs/revisits.md). Compiled once by numba at import (cached beside this module); the kernel releases the GIL,
so two robots' searches run on two cores.
"""

from __future__ import annotations

import llvmlite.ir as ir
import numba
import numpy as np
from numba import types
from numba.extending import intrinsic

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


_SIGNATURE = "void(uint64[:, ::1], uint64[::1], uint64[::1], uint64[::1], uint64[::1], int64[::1], int64[::1])"


def _nearest_py(q, c0, c1, c2, c3, out_row, out_dist):  # pragma: no cover (compiled)
    """Two queries per pass over the words (each word's lanes loaded once for both; ~15 % faster than one);
    ``q`` has an even number of rows."""
    n = c0.shape[0]
    dist_a = np.empty(n, np.uint32)
    dist_b = np.empty(n, np.uint32)
    for a in range(0, q.shape[0], 2):
        a0, a1, a2, a3 = q[a, 0], q[a, 1], q[a, 2], q[a, 3]
        b0, b1, b2, b3 = q[a + 1, 0], q[a + 1, 1], q[a + 1, 2], q[a + 1, 3]
        best_a = np.uint32(NO_WORD)
        best_b = np.uint32(NO_WORD)
        for w in range(n):  # the vectorised stream: distances, and their minimum
            w0, w1, w2, w3 = c0[w], c1[w], c2[w], c3[w]
            x = np.uint32(_popcount(a0 ^ w0) + _popcount(a1 ^ w1) + _popcount(a2 ^ w2) + _popcount(a3 ^ w3))
            y = np.uint32(_popcount(b0 ^ w0) + _popcount(b1 ^ w1) + _popcount(b2 ^ w2) + _popcount(b3 ^ w3))
            dist_a[w] = x
            dist_b[w] = y
            best_a = min(best_a, x)
            best_b = min(best_b, y)
        row = 0
        while row < n and dist_a[row] != best_a:  # the first (lowest) row at the minimum, as faiss returns it
            row += 1
        out_row[a] = row if n else -1
        out_dist[a] = best_a
        row = 0
        while row < n and dist_b[row] != best_b:
            row += 1
        out_row[a + 1] = row if n else -1
        out_dist[a + 1] = best_b


try:  # compiled now (~1 s), or loaded from numba's cache beside this module / in the user's cache folder
    _nearest_kernel = numba.njit(_SIGNATURE, nogil=True, cache=True, boundscheck=False)(_nearest_py)
except RuntimeError:  # no writable cache location (a read-only install without a home): compile in memory
    _nearest_kernel = numba.njit(_SIGNATURE, nogil=True, cache=False, boundscheck=False)(_nearest_py)


def as_lanes(descriptors: np.ndarray) -> np.ndarray:
    """(n, 32) uint8 descriptors -> (n, 4) uint64 lanes (a copy: aligned whatever the input's offset)."""
    d = np.ascontiguousarray(descriptors, dtype=np.uint8)
    if d.ndim != 2 or d.shape[1] != 8 * LANES:
        raise ValueError(f"descriptors must be (n, {8 * LANES}) uint8, got {d.shape}")
    out = np.empty((len(d), LANES), np.uint64)
    out.view(np.uint8).reshape(len(d), 8 * LANES)[:] = d
    return out


def nearest(queries: np.ndarray, columns: np.ndarray, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
    """Nearest word of each query among rows ``start:stop`` of ``columns`` ((4, capacity) uint64, one row per
    lane): (rows relative to ``start``, int64 distances); rows -1 / distance 257 when the range is empty.
    ``queries``: (n, 32) uint8."""
    q = as_lanes(queries)
    nq = len(q)
    if nq % 2:  # the kernel takes queries in pairs: the last one twice
        q = np.concatenate([q, q[-1:]])
    rows = np.empty(len(q), np.int64)
    dist = np.empty(len(q), np.int64)
    if nq:
        c = [columns[j, start:stop] for j in range(LANES)]
        _nearest_kernel(q, c[0], c[1], c[2], c[3], rows, dist)
    return rows[:nq], dist[:nq]
