"""Revisit algorithms on generated data: vocabulary, retrieval index (against numpy oracles), verification,
temporal filter, detector."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semslam_core.place_recognition import FilterConfig, TemporalFilter
from semslam_core.retrieval_descriptor import FeatureExtractor, Features, gradient_grid, layout_terms
from semslam_core.retrieval_index import ChannelWeights, DenseChannel, Query, RetrievalIndex, SparseChannel
from semslam_core.revisit_detector import RevisitDetector
from semslam_core.verification import GeometricVerifier, ratio_matches, word_matches
from semslam_core.visual_vocabulary import VisualVocabulary

from .synth import route, two_traversals, world


def _hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.unpackbits(a[:, None, :] ^ b[None, :, :], axis=2).sum(axis=2)


def test_vocabulary_quantises_to_nearest_word_like_numpy():
    rng = np.random.default_rng(0)
    voc = VisualVocabulary(new_word_distance=40)
    base = rng.integers(0, 256, (50, 32), dtype=np.uint8)
    ids = voc.quantize(base)
    assert len(voc) == 50 and sorted(set(ids.tolist())) == list(range(50))  # random 256-bit codes: all far apart
    noisy = base.copy()
    noisy[:, :2] ^= rng.integers(0, 256, (50, 2), dtype=np.uint8)  # <= 16 bits flipped
    again = voc.quantize(noisy)
    np.testing.assert_array_equal(again, ids)
    assert len(voc) == 50
    q = rng.integers(0, 256, (20, 32), dtype=np.uint8)
    nearest, dist = voc.nearest(q)
    d = _hamming(q, voc.words)
    np.testing.assert_array_equal(dist, d.min(axis=1))
    np.testing.assert_array_equal(d[np.arange(20), nearest], d.min(axis=1))


def test_vocabulary_batch_dedup_cap_and_state_round_trip():
    rng = np.random.default_rng(1)
    a = rng.integers(0, 256, (1, 32), dtype=np.uint8)
    twin = a.copy()
    twin[0, 0] ^= 1
    voc = VisualVocabulary(new_word_distance=40, max_words=3)
    ids = voc.quantize(np.vstack([a, twin]))
    assert ids[0] == ids[1] == 0 and len(voc) == 1  # close descriptors of one frame share a new word
    voc.quantize(rng.integers(0, 256, (10, 32), dtype=np.uint8))
    assert len(voc) == 3  # capped
    assert (voc.quantize(rng.integers(0, 256, (5, 32), dtype=np.uint8), learn=False) == -1).all()
    back = VisualVocabulary.from_state(voc.to_state())
    np.testing.assert_array_equal(back.words, voc.words)
    q = rng.integers(0, 256, (7, 32), dtype=np.uint8)
    np.testing.assert_array_equal(back.nearest(q)[0], voc.nearest(q)[0])
    with pytest.raises(ValueError):
        voc.quantize(np.zeros((3, 16), np.uint8))


def _tfidf_oracle(docs: list[np.ndarray], q: np.ndarray) -> np.ndarray:
    n_terms = max(max((d.max() for d in docs if len(d)), default=0), q.max()) + 1
    tf = np.zeros((len(docs), n_terms))
    for i, d in enumerate(docs):
        np.add.at(tf[i], d, 1)
    tf /= np.maximum(np.linalg.norm(tf, axis=1, keepdims=True), 1e-12)
    df = (tf > 0).sum(axis=0)
    idf = np.where(df > 0, np.log(len(docs) / np.maximum(df, 1)), 0.0)
    qt = np.zeros(n_terms)
    np.add.at(qt, q, 1)
    qt /= np.linalg.norm(qt)
    qt[df == 0] = 0
    qw = qt * idf
    return tf @ (qw * idf) / max(np.linalg.norm(qw), 1e-12)


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 60), st.integers(0, 2**31 - 1), st.sampled_from([0, 1, 7]))
def test_sparse_channel_matches_dense_tfidf_oracle(n_docs, seed, bulk):
    """Incremental adds, one bulk add, or a bulk add followed by incremental ones: the dense numpy tf-idf."""
    rng = np.random.default_rng(seed)
    docs = [rng.integers(0, 80, rng.integers(0, 30)) for _ in range(n_docs)]
    ch = SparseChannel()
    if bulk:
        ch.bulk_add(docs[: max(1, n_docs // bulk)])
    for d in docs[max(1, n_docs // bulk) if bulk else 0 :]:
        ch.add(d)
    q = rng.integers(0, 100, 25)
    got = ch.scores(q)
    want = _tfidf_oracle(docs, q)
    if got is None:
        assert np.allclose(want, 0)
    else:
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)


def test_dense_channel_exact_and_hnsw_agree_with_numpy():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(600, 16)).astype(np.float32)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    exact = DenseChannel(16, exact_limit=10_000)
    approx = DenseChannel(16, exact_limit=100)
    for v in x:
        exact.add(v)
        approx.add(v)
    q = x[17] + 0.05 * rng.normal(size=16).astype(np.float32)
    want = np.argsort(-(x @ q))[:10]
    top, _ = exact.top(q, 10)
    assert set(top.tolist()) == set(want.tolist())
    np.testing.assert_allclose(exact.row_scores(q, top), x[top] @ q, rtol=1e-5)
    top_a, none = approx.top(q, 10)
    assert none is None and top_a[0] == want[0] and len(set(top_a.tolist()) & set(want.tolist())) >= 8
    np.testing.assert_allclose(approx.row_scores(q, top_a), x[top_a] @ q, rtol=1e-5)  # graph: same vectors
    bulk = DenseChannel(16, exact_limit=100)
    bulk.bulk_add([None, *x[:50]])
    bulk.bulk_add(list(x[50:200]))  # crosses the limit: the graph is built from the flat vectors
    assert bulk.n == 201 and not bulk.valid[0] and bulk.valid[1:].all()
    np.testing.assert_allclose(bulk.row_scores(q, np.arange(201)), np.concatenate([[0.0], x[:200] @ q]),
                               rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("n_terms", [20, 3])  # many rows touched (whole-vector path) / few (touched rows only)
def test_index_query_against_a_brute_force_fusion(n_terms):
    """RetrievalIndex.query against the plain computation: every row scored by every channel, z-scores over the
    allowed rows, the top k of each channel (a row sharing no query term is no candidate of a sparse channel)."""
    rng = np.random.default_rng(5)
    idx = RetrievalIndex(8, ChannelWeights(1.0, 2.0, 0.5))
    docs, lay = [rng.integers(0, 2000, 30) for _ in range(300)], [rng.integers(0, 600, 12) for _ in range(300)]
    g = rng.normal(size=(300, 8)).astype(np.float32)
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    for i in range(300):
        idx.add("a" if i < 250 else "b", i, Query(docs[i], g[i], lay[i]))
    q = Query(docs[40][:n_terms], g[40], lay[40][:n_terms])
    ok = idx.allowed("a", 249, window=20).mask()
    got = idx.query(q, ok, k=10)
    per, thr = {}, {}
    for name, ch, terms, wt in (("words", idx.words, q.words, 1.0), ("layout", idx.layout, q.layout, 0.5)):
        s = ch.scores(terms).astype(np.float64)
        v = s[ok]
        per[name] = (s, v.mean(), v.std() + 1e-6, wt)
        thr[name] = max(np.sort(v)[-10], 1e-12)
    gs = (g @ g[40]).astype(np.float64)
    per["gradient"] = (gs, gs[ok].mean(), gs[ok].std() + 1e-6, 2.0)
    thr["gradient"] = np.sort(gs[ok])[-10]
    top = {n: ok & (per[n][0] >= thr[n] - 1e-6) for n in per}  # ties at the k-th score may go either way
    sure = {n: ok & (per[n][0] > thr[n] + 1e-6) for n in per}
    got_rows = got.rows
    assert all(any(top[n][r] for n in per) for r in got_rows)
    assert set(np.flatnonzero(np.logical_or.reduce(list(sure.values())))) <= set(got_rows.tolist())
    fused = sum(wt * (s[got_rows] - m) / sd for s, m, sd, wt in per.values())
    np.testing.assert_allclose(got.fused, fused, rtol=1e-4, atol=1e-4)


def test_index_excludes_recent_window_of_same_robot_and_removed_rows():
    rng = np.random.default_rng(3)
    idx = RetrievalIndex(8, ChannelWeights(1.0, 1.0, 0.0))
    vecs = rng.normal(size=(40, 8)).astype(np.float32)
    vecs /= np.linalg.norm(vecs, axis=1, keepdims=True)
    for i in range(30):
        idx.add("a", i, Query(rng.integers(0, 50, 10), vecs[i]))
    for i in range(10):
        idx.add("b", i, Query(rng.integers(0, 50, 10), vecs[30 + i]))
    ok = idx.allowed("a", 29, window=20).mask()
    assert ok[:10].all() and not ok[10:30].any() and ok[30:].all()
    got = idx.query(Query(None, vecs[25]), ok, k=5)
    assert 25 not in got.rows.tolist() and len(got.rows) >= 5
    got_b = idx.query(Query(None, vecs[35]), idx.allowed("a", 29, 20), k=5)
    assert got_b.rows[0] == 35  # another robot's recent frames are candidates
    idx.remove(35)
    assert 35 not in idx.query(Query(None, vecs[35]), idx.allowed("a", 29, 20), k=5).rows.tolist()


def test_word_matches_and_geometric_check():
    i, j = word_matches(np.array([5, 7, 7, 9, 1]), np.array([9, 5, 3, 7]))
    assert sorted(zip(i.tolist(), j.tolist(), strict=True)) == [(0, 1), (3, 0)]  # 7 is not unique in the first
    w = world(width=800, seed=4)
    a, b = route(w, 1, shift=100)[0], route(w, 1, shift=106, gain=0.9, noise=3.0, seed=9)[0]
    other = route(world(width=800, seed=5), 1, shift=100)[0]
    ext = FeatureExtractor()
    fa, fb, fo = ext.features(a), ext.features(b), ext.features(other)
    assert len(fa) > 50
    back = Features.from_bytes(fa.to_bytes())
    np.testing.assert_array_equal(back.descriptors, fa.descriptors)
    np.testing.assert_allclose(back.points, fa.points)
    ver = GeometricVerifier()
    same, diff = ver.inliers(fa, fb), ver.inliers(fa, fo)
    assert same > 30 and same > 3 * max(diff, 1)


def test_ratio_matches_equal_opencv_knn_match():
    """The vectorised 2-NN ratio test gives exactly the pairs of OpenCV's BFMatcher.knnMatch + Lowe's test, on
    real ORB descriptors (many ties) and on random ones."""
    w = world(width=800, seed=4)
    ext = FeatureExtractor()
    rng = np.random.default_rng(1)
    sets = [(ext.features(route(w, 1, shift=s)[0]).descriptors, ext.features(route(w, 1, shift=s + 9, seed=3)[0])
             .descriptors) for s in (100, 300)]
    sets.append((rng.integers(0, 256, (200, 32), dtype=np.uint8), rng.integers(0, 256, (150, 32), dtype=np.uint8)))
    sets.append((sets[0][0], sets[0][0][:1]))  # one train descriptor: no second neighbour, no match
    bf = cv2.BFMatcher(cv2.NORM_HAMMING)
    for qd, td in sets:
        want = [(p[0].queryIdx, p[0].trainIdx) for p in bf.knnMatch(qd, td, k=2)
                if len(p) == 2 and p[0].distance < 0.8 * p[1].distance]
        qi, ti = ratio_matches(qd, td, 0.8)
        assert list(zip(qi.tolist(), ti.tolist(), strict=True)) == want


def test_gradient_grid_and_layout_terms():
    assert gradient_grid(np.zeros((32, 64), np.uint8)) is None  # flat (tunnel) frame: no vector
    v = gradient_grid(world(width=200)[:, :160])
    assert v.shape == (288,) and abs(float(np.linalg.norm(v)) - 1) < 1e-5
    terms = layout_terms(np.array([[0, 0, 1], [2, -1, 1]]))
    assert set((terms // 10).tolist()) == {0, 1, 2} and (terms % 10 == 0).sum() == 5


def test_temporal_filter_accumulates_consistent_hypotheses_only():
    cfg = FilterConfig(gamma=0.9, threshold=1.5)
    f = TemporalFilter(cfg)
    rows = np.arange(10)
    robot = np.zeros(10, np.int64)
    scores = []
    for t in range(5):  # the hypothesis advances one stored frame per query frame, evidence 0.5 each time
        e = np.zeros(10)
        e[t] = 0.5
        e[9 - t] = 0.45  # a competitor moving backwards along the route: no support
        h = f.update(rows, robot, rows, rows, e, query_seq=100 + t)
        scores.append((h[t], h[9 - t]))
    assert scores[-1][0] > cfg.threshold > scores[-1][1]
    f.reset()
    e = np.zeros(10)
    e[3] = 1.2  # one odd frame does not make a revisit
    assert f.update(rows, robot, rows, rows, e, query_seq=0).max() < cfg.threshold


def test_detector_finds_the_second_traversal():
    frames, truth = two_traversals(24)
    det = RevisitDetector()
    hits = claims = 0
    for i, f in enumerate(frames):
        v = det.describe(f)
        d = det.detect("r", i, v)
        if i < 24:
            assert d.revisit is None  # nothing to revisit on the first traversal (recent window excluded)
        elif d.revisit is not None:
            claims += 1
            hits += d.revisit.key in truth[i]
        det.add("r", i, i, v)
    assert claims >= 18 and hits == claims
    # read-only ranking: the same frame is found again with its own key excluded
    v = det.describe(frames[30], learn=False)
    n_words = len(det.vocabulary)
    ranked = det.rank(v, k=3, exclude_key=30)
    assert ranked.candidates[0].key in truth[30] and len(det.vocabulary) == n_words and len(det) == 48


def test_a_tracked_revisit_verifies_fewer_candidates():
    from semslam_core.revisit_detector import RevisitConfig

    frames, truth = two_traversals(24)
    det = RevisitDetector(RevisitConfig(verify_top=8, verify_top_tracking=2))
    verified, hits, claims, tracking_frames = [], 0, 0, 0
    for i, f in enumerate(frames):
        v = det.describe(f)
        filt = det._filters.get("r")
        tracking = filt is not None and len(filt.prev.score) and filt.prev.score.max() >= det.config.filter.threshold
        r = det.begin_detect("r", i, v)
        verified.append(len(r.keys))
        assert len(r.keys) <= (2 if tracking else 8)
        tracking_frames += bool(tracking)
        det.verify(v, r)
        d = det.finish_detect("r", i, v, r)
        if d.revisit is not None:
            claims += 1
            hits += d.revisit.key in truth[i]
        det.add("r", i, i, v)
    assert tracking_frames >= 10 and max(verified) > 2  # both regimes were exercised
    assert claims >= 18 and hits == claims


def test_standing_still_adds_no_evidence():
    frames, _ = two_traversals(24)
    det = RevisitDetector()
    for i, f in enumerate(frames[:24]):
        det.add("r", i, i, det.describe(f))
    scores = []
    for t in range(8):  # the robot parks at a mapped spot: the first frame is evidence, the rest only decay
        d = det.detect("r", 100 + t, det.describe(frames[24 + 5]))
        scores.append(d.candidates[0].score)
    assert scores[0] > 0 and all(b < a for a, b in zip(scores[1:], scores[2:], strict=False))


def test_robust_estimators_agree_and_degenerate_points_give_no_verdict():
    from semslam_core.verification import GeometryConfig

    w = world(width=800, seed=4)
    a, b = route(w, 1, shift=100)[0], route(w, 1, shift=106, gain=0.9, noise=3.0, seed=9)[0]
    other = route(world(width=800, seed=5), 1, shift=100)[0]
    ext = FeatureExtractor()
    fa, fb, fo = ext.features(a), ext.features(b), ext.features(other)
    usac, classic = GeometricVerifier(), GeometricVerifier(GeometryConfig(method="ransac"))
    accurate = GeometricVerifier(GeometryConfig(method="usac_accurate"))
    assert usac.config.method == "usac_fast"
    for ver in (usac, accurate, classic):
        assert ver.inliers(fa, fb) > 3 * max(ver.inliers(fa, fo), 1)
    assert abs(usac.inliers(fa, fb) - classic.inliers(fa, fb)) <= 0.5 * classic.inliers(fa, fb)
    assert abs(usac.inliers(fa, fb) - accurate.inliers(fa, fb)) <= 0.1 * accurate.inliers(fa, fb)
    same = np.zeros((40, 2), np.float32)  # every point identical: no model, no exception
    for ver in (usac, accurate):
        assert ver._ransac(same, same + 1) == 0
    with pytest.raises(ValueError, match="robust estimator"):
        GeometricVerifier(GeometryConfig(method="lmeds"))


def test_words_a_search_may_hold_are_never_changed():
    """snapshot_nearest searches without a lock: words appended meanwhile (add_known beyond max_words: other
    daemons') go past the rows a search holds, or into a grown copy; the held rows keep their words, and the next
    snapshot finds the new ones."""
    rng = np.random.default_rng(3)
    voc = VisualVocabulary(new_word_distance=40, max_words=50)
    first = rng.integers(0, 256, (50, 32), dtype=np.uint8)
    voc.add_known(np.arange(50), first)
    held, n = voc._lanes, len(voc)
    held_copy = held[:, :n].copy()
    extra = rng.integers(0, 256, (2000, 32), dtype=np.uint8)  # beyond the capacity: the arrays grow
    assert voc.add_known(np.arange(100, 2100), extra) == 2000 and len(voc) == 2050
    np.testing.assert_array_equal(held[:, :n], held_copy)
    assert voc._lanes is not held
    ids, dist, n = voc.snapshot_nearest(extra[:5])
    assert n == 2050 and ids.tolist() == [50, 51, 52, 53, 54] and dist.tolist() == [0] * 5
    assert voc.global_ids(ids).tolist() == [100, 101, 102, 103, 104]
    np.testing.assert_array_equal(voc.nearest(first[:3])[0], [0, 1, 2])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n_words=st.integers(0, 60), n_between=st.integers(0, 40),
       learn=st.booleans())
def test_snapshot_nearest_then_quantize_equals_quantize(seed, n_words, n_between, learn):
    """Vocabulary search outside the lock: a snapshot taken before other frames added words, completed under the
    lock, gives exactly what quantize alone gives (and leaves the same vocabulary)."""
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (n_words, 32), dtype=np.uint8)
    between = rng.integers(0, 256, (n_between, 32), dtype=np.uint8)
    pool = np.concatenate([base, between, rng.integers(0, 256, (5, 32), dtype=np.uint8)])
    q = pool[rng.integers(0, len(pool), 30)].copy()
    q[:, :1] ^= rng.integers(0, 4, (30, 1), dtype=np.uint8)  # near duplicates of existing / later words
    a, b = VisualVocabulary(new_word_distance=40), VisualVocabulary(new_word_distance=40)
    for v in (a, b):
        v.quantize(base)
    prior = a.snapshot_nearest(q)
    for v in (a, b):
        v.quantize(between)  # another robot's frame, between the snapshot and the lock
    np.testing.assert_array_equal(a.quantize(q, learn=learn, prior=prior), b.quantize(q, learn=learn))
    np.testing.assert_array_equal(a.words, b.words)
    with pytest.raises(ValueError, match="prior"):
        a.quantize(q[:3], prior=prior)


def test_snapshot_of_a_full_vocabulary_is_exact():
    rng = np.random.default_rng(2)
    voc = VisualVocabulary(new_word_distance=40, max_words=30)
    voc.quantize(rng.integers(0, 256, (40, 32), dtype=np.uint8))
    q = rng.integers(0, 256, (25, 32), dtype=np.uint8)
    prior = voc.snapshot_nearest(q)
    assert len(voc) == 30 and prior[2] == 30
    d = _hamming(q, voc.words)
    np.testing.assert_array_equal(prior[1], d.min(axis=1))
    np.testing.assert_array_equal(voc.quantize(q, prior=prior), voc.quantize(q))
