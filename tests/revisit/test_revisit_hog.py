"""The condition-robust hog channel: the descriptor against scikit-image, the centred dense channel against numpy,
the sparse channels' shared-term statistics, and maps made before the channel existed."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from semslam_core.retrieval_descriptor import FeatureConfig, half_from_bytes, half_to_bytes, hog_blocks
from semslam_core.retrieval_index import ChannelWeights, DenseChannel, Query, RetrievalIndex
from service.config import load_settings
from service.mapper import Mapper
from service.mapper_index import CH_HOG
from storage import open_map_store

from .synth import two_traversals


@pytest.mark.parametrize("size,cell", [((120, 80), 12), ((128, 96), 8), ((64, 48), 8)])
def test_hog_blocks_equal_scikit_image(size, cell):
    from skimage.feature import hog

    cfg = FeatureConfig(hog_size=size, hog_cell=cell)
    rng = np.random.default_rng(3)
    for shape in ((120, 160), (32, 64)):
        img = cv2.GaussianBlur((rng.random(shape) * 255).astype(np.uint8), (5, 5), 1.5)
        ours = hog_blocks(img, cfg)
        g = cv2.resize(img, size, interpolation=cv2.INTER_LINEAR).astype(np.float32)
        ref = hog(g, orientations=9, pixels_per_cell=(cell, cell), cells_per_block=(2, 2), block_norm="L2-Hys")
        assert ours.shape == (cfg.hog_dim,) == ref.shape
        np.testing.assert_allclose(ours, ref / np.linalg.norm(ref), atol=1e-5)
    assert hog_blocks(np.zeros((32, 64), np.uint8), cfg) is None  # a black (tunnel) frame has no vector
    v = hog_blocks(img, cfg)
    assert abs(float(half_from_bytes(half_to_bytes(v)) @ v) - 1.0) < 1e-3 and half_from_bytes(b"") is None


def test_centred_dense_channel_equals_numpy_and_survives_bulk_restore():
    rng = np.random.default_rng(0)
    x = rng.random((300, 40)).astype(np.float32) + 0.5  # a strong shared component, as a season gives
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    a = DenseChannel(40, centred=True)
    for v in x[:150]:
        a.add(v)
    a.add(None)  # a frame without a vector: not in the mean, never a candidate
    a.bulk_add(list(x[150:]))
    q = x[7] + 0.005 * rng.standard_normal(40).astype(np.float32)
    q /= np.linalg.norm(q)
    mu = x.mean(axis=0)
    xc, qc = x - mu, q - mu
    ref = (xc @ qc) / (np.linalg.norm(xc, axis=1) * np.linalg.norm(qc))
    got = a.all_scores(q)
    assert got[150] == -np.inf
    np.testing.assert_allclose(np.delete(got, 150), ref, atol=1e-4)
    assert int(np.argmax(got)) == 7
    # several queries against some rows at once (the sequence evidence): the same scores, invalid rows NaN
    qs = np.stack([q, x[20], x[200]])
    rows = np.array([0, 7, 150, 151, 299])
    many = a.scores_many(qs, rows)
    assert np.isnan(many[:, 2]).all()
    for i, qi in enumerate(qs):
        np.testing.assert_allclose(np.delete(many[i], 2), np.delete(a.row_scores(qi, rows), 2), atol=1e-5)
    plain = DenseChannel(40)
    plain.bulk_add(list(x))
    np.testing.assert_allclose(plain.scores_many(qs, rows), np.stack([x[rows] @ qi for qi in qs]), atol=1e-5)


def test_shared_term_statistics_keep_chance_word_matches_from_outvoting_the_dense_channels():
    rng = np.random.default_rng(1)
    n, dim = 400, 32
    hog = rng.standard_normal((n, dim)).astype(np.float32)
    hog /= np.linalg.norm(hog, axis=1, keepdims=True)
    idx = RetrievalIndex(4, hog_dim=dim)
    words = [rng.integers(0, 5000, 50) for _ in range(n)]
    idx.bulk_add(["r"] * n, list(range(n)), [Query(w, None, None, h) for w, h in zip(words, hog, strict=True)])
    # the query looks like row 10 (hog) and shares a few chance words with row 300 only
    q = Query(np.concatenate([words[300][:3], rng.integers(10_000, 20_000, 47)]), None, None,
              hog[10] + 0.3 * rng.standard_normal(dim).astype(np.float32))
    allowed = idx.allowed(None, None, 0)
    over_all = idx.query(q, allowed, weights=ChannelWeights(words=1.0, gradient=0.0, layout=0.0, hog=1.0))
    shared = idx.query(q, allowed, weights=ChannelWeights(words=1.0, gradient=0.0, layout=0.0, hog=1.0,
                                                          sparse_stats="shared"))
    assert int(over_all.rows[0]) == 300  # one row sharing 3 words: a huge z against 399 zeros
    assert int(shared.rows[0]) == 10


def _settings():
    return load_settings(storage={"frame_sample_every": 1, "keep_last_frames": None},
                         core={"place_threshold": 6.5, "resolver_mode": "thesis"})


def test_a_map_made_before_the_hog_channel_opens_and_gains_it_for_new_frames(tmp_path, monkeypatch):
    frames, _ = two_traversals(16)
    url = f"sqlite:///{tmp_path / 'old.db'}"
    store = open_map_store(url)
    with monkeypatch.context() as m:  # the mapper of an older version: no hog vector stored
        m.setattr("semslam_core.retrieval_descriptor.FeatureExtractor.hog", lambda self, image: None)
        mapper = Mapper(store, _settings())
        for i, f in enumerate(frames[:16]):
            mapper.process_frame("r1", f, seq=i, stamp=float(i))
        mapper.close()
    assert CH_HOG not in store.retrieval_channels()
    mapper = Mapper(store, _settings())  # restores: the old rows have no hog vector (absent from the fusion)
    assert mapper.detector.index.hog.valid.sum() == 0 and len(mapper.detector) == 16
    got = mapper.lookup(image=frames[20], k=3)
    assert got and all(c.place_id > 0 for c in got)
    out = mapper.process_frame("r1", frames[16], seq=16, stamp=16.0)
    assert out.frame_id is not None and CH_HOG in store.get_frame(out.frame_id).vectors
    assert mapper.detector.index.hog.valid.sum() == 1
    mapper.close()
    store.close()


def test_stored_vectors_the_extractor_never_makes_are_left_out_and_the_map_still_opens(tmp_path):
    """A keyframe row whose gradient or hog holds a negative value or NaN (another writer, a damaged row) is left
    out of that channel when the map is restored: the map opens, the other keyframes are indexed, the channel's
    statistics stay finite (the uint8 codes refuse negative values; NaN would poison the z-scores)."""
    import sqlite3

    frames, _ = two_traversals(12)
    db = tmp_path / "map.db"
    store = open_map_store(f"sqlite:///{db}")
    mapper = Mapper(store, _settings())
    fids = [mapper.process_frame("r1", f, seq=i, stamp=float(i)).frame_id for i, f in enumerate(frames[:12])]
    mapper.close()
    store.close()
    with sqlite3.connect(db) as con:
        (grad,) = con.execute("SELECT data FROM frame_vector WHERE frame_id = ? AND channel = 'gradient'",
                              (fids[3],)).fetchone()
        bad = np.frombuffer(grad, np.float32).copy()
        bad[0] = -0.5
        con.execute("UPDATE frame_vector SET data = ? WHERE frame_id = ? AND channel = 'gradient'",
                    (bad.tobytes(), fids[3]))
        nan = bad.copy()
        nan[0] = np.nan
        con.execute("UPDATE frame_vector SET data = ? WHERE frame_id = ? AND channel = 'gradient'",
                    (nan.tobytes(), fids[5]))
        (h,) = con.execute("SELECT data FROM frame_vector WHERE frame_id = ? AND channel = ?",
                           (fids[4], CH_HOG)).fetchone()
        hb = half_from_bytes(h).copy()
        hb[7] = -1.0
        con.execute("UPDATE frame_vector SET data = ? WHERE frame_id = ? AND channel = ?",
                    (half_to_bytes(hb), fids[4], CH_HOG))
    store = open_map_store(f"sqlite:///{db}")
    mapper = Mapper(store, _settings())  # restores every keyframe
    idx = mapper.detector.index
    assert len(mapper.detector) == 12
    assert idx.gradient.valid.sum() == 10 and idx.hog.valid.sum() == 11
    row = mapper.detector.row_of
    assert not idx.gradient.valid[row(fids[3])] and not idx.hog.valid[row(fids[4])]
    assert np.isfinite(idx.gradient.matrix).all()
    got = mapper.lookup(image=frames[14], k=3)
    assert got and all(np.isfinite(c.score) for c in got)
    mapper.close()
    store.close()
