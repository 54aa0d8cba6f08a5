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


@pytest.mark.parametrize("storage", ["int16", "int8"])
def test_codes_round_trip_within_half_a_step_and_products_equal_numpy(storage):
    x = _unit_rows(50, 37)
    x[3] = 0.0  # a zero row: scale 0, codes 0
    codes, scale = dense_channel.encode(x, storage)
    assert codes.dtype == np.dtype(storage) and scale.dtype == np.float32 and scale[3] == 0
    back = dense_channel.decode(codes, scale)
    assert np.all(np.abs(back - x) <= scale[:, None] / 2 + 1e-7)
    assert np.abs(codes).max() <= dense_channel.QMAX[storage]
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
