"""Exact score statistics of an uncentred HNSW channel (semslam_core.score_moments) against the scores of every
row: through adds, folds, removals before and after a fold, excluded windows and rows without a vector."""

from __future__ import annotations

import numpy as np
import pytest

from semslam_core.dense_channel import DenseChannel
from semslam_core.retrieval_index import Query, RetrievalIndex
from semslam_core.score_moments import ScoreMoments


def _unit(rng, n, dim):
    x = np.abs(rng.standard_normal((n, dim))).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def _brute(ch: DenseChannel, q, keep: np.ndarray) -> tuple[int, float, float]:
    s = ch.row_scores(q, np.arange(ch.n)).astype(np.float64)[keep & ch.valid]
    return len(s), float(s.sum()), float(s @ s)


@pytest.mark.parametrize("storage", ["float32", "int16"])
def test_sums_equal_the_scores_of_every_counted_row(storage):
    rng = np.random.default_rng(3)
    ch = DenseChannel(24, exact_limit=50, storage=storage)
    mom = ScoreMoments(ch, fold_rows=16)
    removed = np.zeros(2000, bool)
    x = _unit(rng, 700, 24)
    for i, v in enumerate(x):
        ch.add(None if i % 13 == 5 else v)
        if i % 37 == 11:  # a removal, of a folded row or of one not folded yet
            row = int(rng.integers(0, ch.n))
            if not removed[row]:
                mom.remove(row)
                removed[row] = True
        if i % 29 == 0:
            q = x[int(rng.integers(0, i + 1))] + 0.1 * _unit(rng, 1, 24)[0]
            window = np.arange(max(0, ch.n - 20), ch.n)  # the recent window, removed rows among the excluded
            excluded = np.union1d(np.flatnonzero(removed[: ch.n]), window)
            keep = np.ones(ch.n, bool)
            keep[excluded] = False
            got = mom.sums(q, excluded, removed[: ch.n])
            want = _brute(ch, q, keep)
            assert got[0] == want[0]
            np.testing.assert_allclose(got[1:], want[1:], rtol=1e-5, atol=1e-6)
    assert 0 < mom.folded <= ch.n and mom.count <= mom.folded


def test_centred_channels_are_refused():
    with pytest.raises(ValueError, match="uncentred"):
        ScoreMoments(DenseChannel(8, centred=True))


def test_the_index_statistics_beyond_the_limit_are_those_of_every_allowed_row():
    """``dense_top``'s mean / deviation past the exact limit equal the ones of all allowed rows (what the exact
    path computes below the limit); a restored (bulk-added) large map has them folded at restore."""
    rng = np.random.default_rng(5)
    n = 900
    grads = _unit(rng, n, 16)
    qs = [Query(np.array([i % 50]), grads[i], None) for i in range(n)]
    idx = RetrievalIndex(16, exact_limit=200, stats_sample=64)
    idx.bulk_add(["a"] * (n // 2), list(range(n // 2)), qs[: n // 2])
    assert idx._score_moments["gradient"].folded == n // 2
    for i in range(n // 2, n):
        idx.add("a", i, qs[i])
    for row in (3, 500, 899):
        idx.remove(row)
    allowed = idx.allowed("a", n - 1, 20)
    q = grads[100] + 0.05 * _unit(rng, 1, 16)[0]
    _, m, sd = idx.dense_top("gradient", q, allowed, 10)
    s = idx.gradient.row_scores(q, allowed.rows())
    np.testing.assert_allclose([m, sd], [s.mean(), s.std() + 1e-6], rtol=1e-5)


def test_a_centred_channel_keeps_its_statistics_sample_until_enough_rows_were_added():
    """The hog channel past the limit estimates its statistics from a sample drawn once per ``stats_sample`` rows
    added (the same rows query after query), leaving out the rows a query excludes."""
    rng = np.random.default_rng(9)
    hog = _unit(rng, 800, 12)
    idx = RetrievalIndex(4, exact_limit=100, stats_sample=64, hog_dim=12)
    for i in range(600):
        idx.add("a", i, Query(None, None, None, hog[i]))
    allowed = idx.allowed(None, None, 0)
    first = idx._stats_pool("hog", idx.hog, allowed)
    assert len(first) == 64 and np.array_equal(first, idx._stats_pool("hog", idx.hog, allowed))
    window = idx.allowed("a", 599, 600)  # every row of robot a excluded but the first
    assert set(idx._stats_pool("hog", idx.hog, window).tolist()) <= {0}
    for i in range(600, 663):
        idx.add("a", i, Query(None, None, None, hog[i]))
    assert np.array_equal(idx._stats_pool("hog", idx.hog, allowed), first)  # 63 rows added: the same sample
    idx.add("a", 663, Query(None, None, None, hog[663]))
    again = idx._stats_pool("hog", idx.hog, idx.allowed(None, None, 0))
    assert len(again) == 64 and not np.array_equal(again, first)
