"""The retrieval index (numba inverted file, allowed rows as an exclusion list) against the plain implementation it
replaced (tests/revisit/reference_index.py): the same candidate rows with the same scores, the same allowed rows,
the same sparse scores to the bit. The reference shares the index's dense channels (their storage is not what is
compared) and draws the same statistics samples from an equally seeded generator. Rows that tie at a sparse
channel's k-th score may go either way (the reference's ``np.argpartition`` picks any of them; the index the lowest
rows): only they may differ."""

from __future__ import annotations

import numpy as np
import pytest

from semslam_core.inverted_file import SparseChannel
from semslam_core.retrieval_index import Allowed, ChannelWeights, Query, RetrievalIndex, Retrieved
from tests.revisit.reference_index import ReferenceIndex
from tests.revisit.reference_index import SparseChannel as ReferenceSparse


def _zipf_docs(rng, n, vocabulary, low, high, a=0.8):
    p = 1.0 / np.arange(1, vocabulary + 1) ** a
    p /= p.sum()
    return [rng.choice(vocabulary, int(rng.integers(low, high)), p=p) for _ in range(n)]


def _unit(rng, n, dim):
    x = rng.standard_normal((n, dim)).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def _maps(seed, n, exact_limit, bulk, stats_sample=64):
    """(index, reference) holding the same rows: robots a (seqs ascending), b, c (a seq reset midway); some rows
    without a gradient or hog vector; a few removed rows."""
    rng = np.random.default_rng(seed)
    words = _zipf_docs(rng, n, 3000, 20, 120)
    layout = [rng.integers(0, 400, int(rng.integers(5, 40))) for _ in range(n)]
    grad, hog = _unit(rng, n, 16), _unit(rng, n, 24)
    robots = rng.choice(["a", "b", "c"], n, p=[0.6, 0.25, 0.15]).tolist()
    seqs, last = [], {}
    for i, r in enumerate(robots):
        last[r] = 0 if (r == "c" and i == n // 2) else last.get(r, -1) + int(rng.integers(1, 3))
        seqs.append(last[r])
    qs = [Query(words[i], None if i % 11 == 3 else grad[i], layout[i], None if i % 7 == 2 else hog[i])
          for i in range(n)]
    idx = RetrievalIndex(16, exact_limit=exact_limit, stats_sample=stats_sample, hog_dim=24)
    ref = ReferenceIndex(16, exact_limit=exact_limit, stats_sample=stats_sample, hog_dim=24)
    for ix in (idx, ref):
        if bulk:
            ix.bulk_add(robots[: n // 2], seqs[: n // 2], qs[: n // 2])
            for i in range(n // 2, n):
                ix.add(robots[i], seqs[i], qs[i])
        else:
            for i in range(n):
                ix.add(robots[i], seqs[i], qs[i])
    ref.gradient, ref.hog = idx.gradient, idx.hog  # one set of dense channels (one HNSW graph)
    for row in rng.choice(n, 5, replace=False).tolist():
        idx.remove(row)
        ref.remove(row)
    return idx, ref, (words, layout, grad, hog, robots, seqs), rng


def _ties(ref, q, mask, k, w):
    """Allowed rows whose score equals a sparse channel's k-th highest allowed score (when it is > 0)."""
    w = w or ref.weights
    out = set()
    for ch, terms, weight in ((ref.words, q.words, w.words), (ref.layout, q.layout, w.layout)):
        s = ch.scores(terms) if terms is not None and weight > 0 else None
        if s is not None and mask.sum() > k:
            kth = np.sort(s[mask])[-k]
            if kth > 0:
                out |= set(np.flatnonzero(mask & (s == kth)).tolist())
    return out


def _same(got, want, ties=frozenset()):
    a, b = set(got.rows.tolist()), set(want.rows.tolist())
    assert a ^ b <= ties, (a - b, b - a)
    order = {r: i for i, r in enumerate(want.rows.tolist())}
    keep = np.array([r in b for r in got.rows.tolist()], bool)
    at = np.array([order[r] for r in got.rows[keep].tolist()], np.int64)
    got = Retrieved(got.rows[keep], got.fused[keep], {n: z[keep] for n, z in got.channels.items()})
    np.testing.assert_allclose(got.fused, want.fused[at], rtol=1e-4, atol=1e-5)
    assert set(got.channels) == set(want.channels)
    for name, z in got.channels.items():
        np.testing.assert_allclose(z, want.channels[name][at], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize(("seed", "n", "exact_limit", "bulk", "sample"),
                         [(0, 60, 8192, False, 64), (1, 400, 8192, True, 64), (2, 600, 100, False, 200),
                          (3, 1500, 200, True, 64)])
def test_query_equals_the_reference(seed, n, exact_limit, bulk, sample):
    """Route detection (a robot's recent window, predicted rows), lookups (every row, one excluded), both sparse
    statistics, the hog channel, exact and HNSW dense channels, small and larger maps (whole-vector and touched-rows
    regimes of the reference), statistics from every valid row, a sample without and one with replacement."""
    idx, ref, (words, layout, grad, hog, robots, seqs), rng = _maps(seed, n, exact_limit, bulk, sample)
    weights = [None, ChannelWeights(words=1.0, gradient=1.0, layout=0.0, hog=3.0, sparse_stats="shared"),
               ChannelWeights(words=1.0, gradient=0.0, layout=1.0, hog=1.0, normalise=True)]
    for t in range(12):
        i = int(rng.integers(n))
        cut = int(rng.integers(3, 40))  # few terms (few rows touched) or many
        q = Query(words[i][:cut], grad[i] + 0.1 * _unit(rng, 1, 16)[0], layout[i][: cut // 2 + 1],
                  hog[i] + 0.2 * _unit(rng, 1, 24)[0])
        w = weights[t % 3]
        extra = rng.integers(-2, n + 2, 4)
        for robot, seq, window in ((robots[i], seqs[i], 20), ("c", 3, 30), (None, None, 0), ("zz", 5, 20)):
            got_a, want_a = idx.allowed(robot, seq, window), ref.allowed(robot, seq, window)
            np.testing.assert_array_equal(got_a.mask(), want_a)
            _same(idx.query(q, got_a, k=10, extra_rows=extra, weights=w),
                  ref.query(q, want_a, k=10, extra_rows=extra, weights=w), _ties(ref, q, want_a, 10, w))
        lookup = idx.allowed(None, None, 0).without([i])
        mask = ref.allowed(None, None, 0)
        mask[i] = False
        _same(idx.query(q, lookup, k=10, weights=w), ref.query(q, mask, k=10, weights=w), _ties(ref, q, mask, 10, w))
        for name in ("hog", "gradient"):
            top, m, sd = idx.dense_top(name, q.hog if name == "hog" else q.gradient, got_a, 10)
            top_r, m_r, sd_r = ref.dense_top(name, q.hog if name == "hog" else q.gradient, want_a, 10)
            assert sorted(top.tolist()) == sorted(top_r.tolist())
            np.testing.assert_allclose([m, sd], [m_r, sd_r], rtol=1e-5, atol=1e-7)


def test_query_on_tiny_maps_and_edge_cases():
    """At most k allowed rows (all are candidates), few rows sharing a term on a tiny map (the reference's
    zero-score fill), no allowed row, no known term, a term in every row (idf 0)."""
    rng = np.random.default_rng(9)
    for n in (1, 3, 12, 25, 40):
        idx, ref = RetrievalIndex(4), ReferenceIndex(4)
        g = _unit(rng, n, 4)
        docs = [np.r_[7, rng.integers(100 + 10 * i, 110 + 10 * i, 4)] for i in range(n)]
        for ix in (idx, ref):
            for i in range(n):
                ix.add("a", i, Query(docs[i], g[i], None))
        ref.gradient = idx.gradient
        for terms in ([7], [7, 101, 102, 205], [99999], [105, 116, 127]):
            q = Query(np.array(terms), g[0], None)
            for robot, seq, window in (("a", n - 1, 3), (None, None, 0), ("a", n - 1, n + 5)):
                for w in (None, ChannelWeights(words=1.0, gradient=0.5, sparse_stats="shared")):
                    a, m = idx.allowed(robot, seq, window), ref.allowed(robot, seq, window)
                    _same(idx.query(q, a, k=10, weights=w), ref.query(q, m, k=10, weights=w),
                          _ties(ref, q, m, 10, w))


@pytest.mark.parametrize("n", [50, 700])
def test_sparse_scores_equal_the_scipy_products_bit_for_bit(n):
    """Same float32 sums in the same term order as the reference's sparse product; incremental and bulk adds."""
    rng = np.random.default_rng(n)
    docs = _zipf_docs(rng, n, 500, 1, 90)
    ch, want = SparseChannel(), ReferenceSparse()
    ch.bulk_add(docs[: n // 3])
    want.bulk_add(docs[: n // 3])
    for d in docs[n // 3 :]:
        ch.add(d)
        want.add(d)
    for _ in range(20):
        q = docs[int(rng.integers(n))][: int(rng.integers(1, 60))]
        a, b = ch.scores(q), want.scores(q)
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a, b)
    assert ch.scores(np.array([-1, 10**6])) is None


def test_allowed_rows():
    a = Allowed(10, np.array([2, 5]))
    assert a.count == 8 and a.any() and a.mask().tolist() == [i not in (2, 5) for i in range(10)]
    assert a.contains(np.array([0, 2, 5, 9])).tolist() == [True, False, False, True]
    assert a.without([5, 7, 12]).excluded.tolist() == [2, 5, 7]
    assert Allowed.from_mask(a.mask()).excluded.tolist() == [2, 5]
    assert not Allowed(2, np.array([0, 1])).any() and Allowed(3, np.zeros(0, np.int64)).contains([1]).all()


def test_sparse_kernel_releases_the_gil_and_concurrent_queries_and_adds_stay_exact():
    """The kernel runs without the GIL: queries from two threads (each summing into a buffer of its own) while a
    third thread adds rows give, for the rows that existed when the adding stopped, the scores of a serial run."""
    import threading

    from semslam_core import inverted_file

    assert inverted_file._search.targetoptions["nogil"] is True
    rng = np.random.default_rng(7)
    docs = _zipf_docs(rng, 1200, 500, 1, 90)
    ch = SparseChannel()
    ch.bulk_add(docs[:600])
    queries = [docs[int(i)][:40] for i in rng.integers(0, 600, 30)]
    errors: list[BaseException] = []

    def ask() -> None:
        try:
            for _ in range(20):
                for q in queries:
                    s = ch.scores(q)
                    assert s is None or (len(s) >= 600 and np.isfinite(s).all())  # None: stop words only
        except BaseException as exc:  # noqa: BLE001 - reported by the main thread
            errors.append(exc)

    def grow() -> None:
        for d in docs[600:]:
            ch.add(d)

    threads = [threading.Thread(target=ask), threading.Thread(target=ask), threading.Thread(target=grow)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors, errors
    serial = SparseChannel()
    serial.bulk_add(docs[:600])
    for d in docs[600:]:
        serial.add(d)
    answered = 0
    for q in queries:
        a, b = ch.scores(q), serial.scores(q)
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a, b)
            answered += 1
    assert answered >= 10


def test_compact_postings_keep_counts_above_255_and_the_scores_to_the_bit(monkeypatch):
    """A posting is 4 bytes (row << 8 | count, the tf recomputed from the row's float32 norm): counts above 255 go
    to the side table, rows with no term, incremental and bulk adds all give the reference's scores bit for bit."""
    from semslam_core import inverted_file

    rng = np.random.default_rng(3)
    docs = _zipf_docs(rng, 300, 200, 1, 60)
    docs[5] = np.concatenate([np.full(300, 7), np.full(256, 11), docs[5]])  # counts 300+ and 256+ of two terms
    docs[9] = np.zeros(0, np.int64)  # no term
    docs[200] = np.concatenate([np.full(1000, 7), docs[200]])
    ch, bulk, want = SparseChannel(), SparseChannel(), ReferenceSparse()
    bulk.bulk_add(docs[:250])
    for d in docs[:250]:
        ch.add(d)
    for d in docs[:250]:
        want.add(d)
    for d in docs[250:]:
        for c in (ch, bulk, want):
            c.add(d)
    assert ch._wide_keys.tolist() == bulk._wide_keys.tolist() == [(7 << 32) | 5, (7 << 32) | 200, (11 << 32) | 5]
    for q in [docs[5][:600], docs[200][:50], np.array([7, 11, 3]), *docs[10:40]]:
        a, b, c = ch.scores(q), bulk.scores(q), want.scores(q)
        assert (a is None) == (c is None) and (b is None) == (c is None)
        if c is not None:
            np.testing.assert_array_equal(a, c)
            np.testing.assert_array_equal(b, c)
    postings = sum(len(set(d.tolist()) - {-1}) for d in docs)
    assert sum(len(a) * a.itemsize for a in ch._post if a is not None) == 4 * postings
    monkeypatch.setattr(inverted_file, "MAX_ROWS", ch.n + 1)
    ch.add(docs[0])
    with pytest.raises(OverflowError):
        ch.add(docs[0])
