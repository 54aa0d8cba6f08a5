"""Compact dense-channel rows (semslam_core.dense_channel): the codes against their definition, the numba products
against numpy on the decoded rows (the oracle), and a coded DenseChannel against a float32 one."""

from __future__ import annotations

import numpy as np
import pytest

from semslam_core import dense_channel
from semslam_core.retrieval_index import DenseChannel


def _unit_rows(n, d, seed=0, offset=0.0):
    x = np.random.default_rng(seed).normal(size=(n, d)).astype(np.float32) + offset
    return x / np.linalg.norm(x, axis=1, keepdims=True)


@pytest.mark.parametrize("storage", ["int16", "int8", "uint8"])
def test_codes_round_trip_within_half_a_step_and_products_equal_numpy(storage):
    x = _unit_rows(50, 37)
    x = np.abs(x) if storage == "uint8" else x  # unsigned codes: non-negative rows (as the channels' rows are)
    x[3] = 0.0  # a zero row: scale 0, codes 0
    codes, scale = dense_channel.encode(x, storage)
    assert codes.dtype == np.dtype(storage) and scale.dtype == np.float32 and scale[3] == 0
    back = dense_channel.decode(codes, scale)
    assert np.all(np.abs(back - x) <= scale[:, None] / 2 + 1e-7)
    assert np.abs(codes.astype(np.int64)).max() <= dense_channel.QMAX[storage]
    if storage == "uint8":  # the whole 0..255 range: each row's peak is code 255, the step max / 255
        assert codes.max(axis=1)[scale > 0].tolist() == [255] * int((scale > 0).sum())
        np.testing.assert_allclose(scale, x.max(axis=1) / 255, rtol=1e-6)
    qs = _unit_rows(3, 37, seed=1)
    rows = np.array([5, 0, 3, 49, 5], np.int64)
    got = dense_channel.products(codes, scale, rows, qs)
    np.testing.assert_allclose(got, back[rows] @ qs.T, rtol=1e-5, atol=1e-6)
    assert dense_channel.products(codes, scale, np.zeros(0, np.int64), qs).shape == (0, 3)


@pytest.mark.parametrize("centred", [False, True])
def test_int16_channel_scores_equal_the_float32_channel(centred):
    x = _unit_rows(400, 64, seed=2, offset=0.3 if centred else 0.0)
    ref = DenseChannel(64, exact_limit=10_000, centred=centred)
    ch = DenseChannel(64, exact_limit=10_000, centred=centred, storage="int16")
    for i, v in enumerate(x):
        ref.add(None if i == 7 else v)
        ch.add(None if i == 7 else v)
    q = x[11] + 0.05 * _unit_rows(1, 64, seed=3)[0]
    np.testing.assert_allclose(ch.all_scores(q), ref.all_scores(q), atol=1e-4)
    rows = np.array([0, 7, 11, 399])
    np.testing.assert_allclose(ch.scores_many(x[:3], rows), ref.scores_many(x[:3], rows), atol=1e-4)
    assert np.isnan(ch.scores_many(x[:3], rows)[:, 1]).all()
    top, _ = ch.top(q, 5)
    assert top.tolist() == ref.top(q, 5)[0].tolist() and top[0] == 11
    np.testing.assert_allclose(ch.matrix, ref.matrix, atol=1e-4)
    assert ch._x.nbytes * 2 == ref._x.nbytes
    bulk = {st: DenseChannel(64, exact_limit=100, centred=centred, storage=st) for st in ("float32", "int16")}
    for b in bulk.values():
        b.bulk_add([None, *x[:50]])
        b.bulk_add(list(x[50:200]))  # crosses the limit: the graph is built from the (decoded) rows
    b = bulk["int16"]
    assert b.n == 201 and not b.valid[0] and b.valid[1:].all() and b._hnsw.ntotal == 200  # row 0: no node
    np.testing.assert_allclose(b.row_scores(q, np.arange(201)), bulk["float32"].row_scores(q, np.arange(201)),
                               atol=1e-4)
    assert b.top(q, 5)[0][0] == bulk["float32"].top(q, 5)[0][0] == 12  # row 12 holds x[11]


def test_unknown_storage_is_refused():
    with pytest.raises(ValueError, match="storage"):
        DenseChannel(8, storage="float16")
    from service.config import load_settings

    assert load_settings(revisit={"dense_storage": "uint8"}).revisit.dense_storage == "uint8"
    with pytest.raises(ValueError, match="dense_storage"):
        load_settings(revisit={"dense_storage": "uint4"})


def _rounding_bounds(ch: DenseChannel, x: np.ndarray, qs: np.ndarray, rows: np.ndarray, centred: bool) -> np.ndarray:
    """(len(qs), len(rows)) bounds on |coded score - float32 score| from the rounding alone: each component of a
    coded row is within e = scale / 2 of its value. Uncentred, |e . q| <= e * |q|_1. Centred (cos(x - mu, q - mu),
    computed with |x| = 1 assumed, mu exact): the numerator moves by <= |e|_2 |q - mu| and |x - mu|^2 by
    <= 2 |e|_2 |mu|, so the cosine by <= |e|_2 / xn * (1 + |mu| / xn) * (1 + 1e-3) (second order), xn = |x - mu|.
    Plus 1e-5 for float32 sums."""
    half = ch._scale[rows] / 2  # the channel's own scales
    if not centred:
        return half[None, :] * np.abs(qs).sum(axis=1)[:, None] + 1e-5
    mu = ch.mean.astype(np.float64)
    e2 = half * np.sqrt(ch.dim)
    xn = np.linalg.norm(x[rows] - mu, axis=1)
    return (e2 / xn * (1 + np.linalg.norm(mu) / xn) * (1 + 1e-3))[None, :].repeat(len(qs), 0) + 1e-5


@pytest.mark.parametrize("centred", [False, True])
def test_uint8_channel_scores_are_the_float32_scores_within_the_rounding(centred):
    """Non-negative unit rows (the gradient grid's and hog's are) in uint8 against a float32 channel: every score
    within the bound the per-component rounding (scale / 2) gives, in all_scores, scores_many and scores_pairs;
    the bound is not vacuous and the top row is the same."""
    d = 64
    x = np.abs(_unit_rows(400, d, seed=2))
    ref = DenseChannel(d, exact_limit=10_000, centred=centred)
    ch = DenseChannel(d, exact_limit=10_000, centred=centred, storage="uint8")
    for i, v in enumerate(x):
        ref.add(None if i == 7 else v)
        ch.add(None if i == 7 else v)
    assert ch._x.dtype == np.uint8 and ch._x.nbytes * 4 == ref._x.nbytes
    qs = np.concatenate([x[11:12] + 0.05 * _unit_rows(1, d, seed=3), _unit_rows(3, d, seed=4)])  # signed queries
    every = np.flatnonzero(ref.valid)
    bound = _rounding_bounds(ch, x, qs, every, centred)
    assert bound.max() < 0.05  # a bound that says something (the scores spread over ~[-0.3, 1])
    for j, q in enumerate(qs):
        err = np.abs(ch.all_scores(q)[every] - ref.all_scores(q)[every])
        assert np.all(err <= bound[j]), float((err - bound[j]).max())
    err = np.abs(ch.scores_many(qs, every) - ref.scores_many(qs, every))
    assert np.all(err <= bound) and err.max() > 0  # coded: not the float32 values
    rng = np.random.default_rng(5)
    qidx, pick = rng.integers(0, len(qs), 300), rng.integers(0, len(every), 300)
    got = ch.scores_pairs(qs, qidx, every[pick])
    assert np.all(np.abs(got - ref.scores_pairs(qs, qidx, every[pick])) <= bound[qidx, pick])
    assert np.isnan(ch.scores_pairs(qs, np.zeros(2, np.int64), np.array([7, 7]))).all()
    assert ch.top(qs[0], 5)[0][0] == ref.top(qs[0], 5)[0][0] == 11


def test_uint8_restore_and_the_graph_hold_the_decoded_rows():
    """bulk_add (restore) gives the rows add gives; past exact_limit the HNSW graph holds the decoded rows."""
    x = np.abs(_unit_rows(200, 32, seed=6))
    one, bulk = (DenseChannel(32, exact_limit=100, storage="uint8") for _ in range(2))
    for v in [None, *x]:
        one.add(v)
    bulk.bulk_add([None, *x[:50]])
    bulk.bulk_add(list(x[50:]))
    for ch in (one, bulk):
        assert ch.n == 201 and not ch.valid[0] and ch._hnsw.ntotal == 200  # the rows with a vector
        assert np.all(np.abs(ch.matrix[1:] - x) <= ch._scale[1:201, None] / 2 + 1e-7)
        assert list(ch._graph_rows) == list(range(1, 201))
        # the graph's copy: the decoded rows as float16 (graph_storage)
        half = ch.matrix[1:].astype(np.float16).astype(np.float32)
        np.testing.assert_array_equal(ch._hnsw.reconstruct_n(0, 200), half)
        assert ch.top(x[20], 1)[0][0] == 21
    np.testing.assert_array_equal(one._x[:201], bulk._x[:201])
    np.testing.assert_array_equal(one._scale[:201], bulk._scale[:201])


def test_uint8_refuses_a_row_with_a_negative_value_and_stays_consistent():
    """A negative value has no unsigned code: ValueError at add / bulk_add, nothing stored (no wrapped code), the
    channel (and the index, whose other channels are not a row ahead) usable afterwards. Signed storages keep it."""
    from semslam_core.retrieval_index import Query, RetrievalIndex

    x = np.abs(_unit_rows(5, 16, seed=8))
    bad = x[0].copy()
    bad[3] = -1e-3
    ch = DenseChannel(16, storage="uint8", centred=True)
    ch.add(x[1])
    ch.add(x[2])
    before = ch.row_scores(x[4], np.arange(2))
    with pytest.raises(ValueError, match="uint8.*negative"):
        ch.add(bad)
    with pytest.raises(ValueError, match="negative"):
        ch.bulk_add([x[3], bad])
    assert ch.n == 2 and ch._count == 2
    np.testing.assert_array_equal(ch.row_scores(x[4], np.arange(2)), before)  # the mean is unchanged
    assert ch.add(x[3]) == 2
    for storage in ("int16", "float32"):
        signed = DenseChannel(16, storage=storage)
        signed.add(bad)
        assert abs(float(signed.matrix[0, 3]) + 1e-3) < 1e-4
    ix = RetrievalIndex(16, dense_storage="uint8", hog_dim=16)
    ix.add("r", 0, Query(np.array([1, 2], np.int64), x[0], None, x[1]))
    for q in (Query(np.array([3], np.int64), bad, None, x[1]), Query(np.array([3], np.int64), x[0], None, bad)):
        with pytest.raises(ValueError, match="negative"):
            ix.add("r", 1, q)
        with pytest.raises(ValueError, match="negative"):
            ix.bulk_add(["r"], [1], [q])
    assert len(ix) == ix.words.n == ix.layout.n == ix.gradient.n == ix.hog.n == 1
    assert ix.add("r", 1, Query(None, x[2], None, None)) == 1
