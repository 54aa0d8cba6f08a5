"""Exact score statistics of an uncentred dense channel beyond its exact limit (issue 16, cost flat in map size).

The fusion (``retrieval_index``) turns a channel's scores into z-scores with the mean and standard deviation of
the scores ``q . x`` over the allowed rows. Below ``exact_limit`` every row is scored anyway; above it the HNSW
graph scores only a few rows, and the statistics came from a random sample of 1024 rows (~0.7 ms a query at 100k
rows, and a sample's error). For inner products they need no rows at all:

    sum_x q . x = q . S          sum_x (q . x)^2 = q^T M q          S = sum_x x,  M = sum_x x x^T

over the rows counted (valid and not removed), so the mean and deviation over every allowed row are exact, from
O(d^2) work per query: S and M are kept in float64, rows folded in and removed rows dropped in batches (one BLAS
product of ``fold_rows`` rows); rows not folded yet, excluded rows (the robot's recent window) and removed rows not
dropped yet are scored directly. Centred channels (the hog: cosines of ``x - mean`` with a per-row norm) are not
linear in the rows and keep the sample.
"""

from __future__ import annotations

import numpy as np

from .dense_channel import DenseChannel


class ScoreMoments:
    """Sums of the rows (``S``) and of their outer products (``M``) of ``channel`` over the rows counted: those
    folded (``[0, folded)``, valid and not removed at their fold) and not dropped since. A removed row is dropped
    in a batch of ``fold_rows`` (until then it is subtracted per query, like the excluded rows)."""

    def __init__(self, channel: DenseChannel, fold_rows: int = 128) -> None:
        if channel.centred:
            raise ValueError("score moments need an uncentred channel (scores linear in the rows)")
        self.channel = channel
        self.fold_rows = int(fold_rows)
        self.folded = 0
        self.count = 0
        self._s = np.zeros(channel.dim, np.float64)
        self._m = np.zeros((channel.dim, channel.dim), np.float64)
        self._counted = np.zeros(1024, bool)
        self._to_drop: list[int] = []  # removed rows still counted

    def _add(self, rows: np.ndarray, sign: float) -> None:
        for a in range(0, len(rows), 4096):  # bounded temporaries on the first fold of a large map
            r = rows[a : a + 4096]
            x = self.channel.decoded(r).astype(np.float64)
            self._s += sign * x.sum(axis=0)
            self._m += sign * (x.T @ x)
        self.count += int(sign) * len(rows)
        self._counted[rows] = sign > 0

    def fold(self, removed: np.ndarray, force: bool = False) -> None:
        """Count the rows added since the last fold (once there are ``fold_rows`` of them, or ``force``) and drop
        the removed rows (once there are ``fold_rows``)."""
        ch = self.channel
        if ch.n - self.folded >= (1 if force else self.fold_rows):
            if len(self._counted) < ch.n:
                grown = np.zeros(max(ch.n, 2 * len(self._counted)), bool)
                grown[: len(self._counted)] = self._counted
                self._counted = grown
            rows = np.arange(self.folded, ch.n, dtype=np.int64)
            self._add(rows[ch.valid[self.folded :] & ~removed[self.folded : ch.n]], 1.0)
            self.folded = ch.n
        if len(self._to_drop) >= (1 if force else self.fold_rows):
            rows = np.unique(np.array(self._to_drop, np.int64))
            self._add(rows[self._counted[rows]], -1.0)
            self._to_drop.clear()

    def remove(self, row: int) -> None:
        """A row removed from the index: no longer counted (rows not folded yet are skipped at their fold by the
        removed mask)."""
        if row < self.folded and self._counted[row]:
            self._to_drop.append(int(row))

    def sums(self, q: np.ndarray, excluded: np.ndarray, removed: np.ndarray) -> tuple[int, float, float]:
        """(count, sum, sum of squares) of the scores ``q . x`` over the valid rows neither removed nor in
        ``excluded`` (sorted unique rows; removed rows may be among them)."""
        self.fold(removed)
        ch = self.channel
        q64 = np.asarray(q, np.float64)
        count, total, sq = self.count, float(q64 @ self._s), float(q64 @ self._m @ q64)
        out = excluded[excluded < self.folded]
        if self._to_drop:
            out = np.union1d(out, np.array(self._to_drop, np.int64))
        out = out[self._counted[out]]  # counted in S, M: out again
        tail = np.arange(self.folded, ch.n, dtype=np.int64)
        tail = tail[ch.valid[tail] & ~removed[tail]]
        if len(tail) and len(excluded):
            tail = tail[~np.isin(tail, excluded, assume_unique=True)]
        if len(out):
            p = ch.row_scores(q, out).astype(np.float64)
            count, total, sq = count - len(out), total - float(p.sum()), sq - float(p @ p)
        if len(tail):
            p = ch.row_scores(q, tail).astype(np.float64)
            count, total, sq = count + len(tail), total + float(p.sum()), sq + float(p @ p)
        return count, total, sq
