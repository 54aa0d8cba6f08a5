"""The vocabulary's exact Hamming search (semslam_core/hamming.py) against faiss' binary flat search (k=1) as the
oracle: distances, and the lowest row among ties."""

from __future__ import annotations

import faiss
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semslam_core import hamming


def _columns(words: np.ndarray, spare: int = 0) -> np.ndarray:
    cols = np.zeros((hamming.LANES, len(words) + spare), np.uint64)
    cols[:, : len(words)] = hamming.as_lanes(words).T
    return cols


def _oracle(q: np.ndarray, words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dist, rows = faiss.knn_hamming(np.ascontiguousarray(q), np.ascontiguousarray(words), 1)
    return rows[:, 0].astype(np.int64), dist[:, 0].astype(np.int64)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n_words=st.integers(1, 300), n_queries=st.integers(1, 41),
       distinct=st.integers(1, 40), flips=st.floats(0.0, 0.5), chunk=st.sampled_from([1, 7, 64, hamming.CHUNK_ROWS]))
def test_nearest_equals_faiss_flat(seed, n_words, n_queries, distinct, flips, chunk):
    """Words drawn from few distinct codes (many exact ties), queries near them (odd and even counts); the rows
    reduced in chunks (2**23 in use; small ones here: ties across chunks go to the earlier one)."""
    rng = np.random.default_rng(seed)
    codes = rng.integers(0, 256, (distinct, 32), dtype=np.uint8)
    words = codes[rng.integers(0, distinct, n_words)]
    bits = rng.random((n_queries, 256)) < flips
    q = codes[rng.integers(0, distinct, n_queries)] ^ np.packbits(bits, axis=1)
    rows, dist = hamming.nearest(q, _columns(words, spare=7), 0, n_words, chunk_rows=chunk)
    o_rows, o_dist = _oracle(q, words)
    np.testing.assert_array_equal(dist, o_dist)
    np.testing.assert_array_equal(rows, o_rows)


def test_nearest_on_orb_like_codes_and_sub_ranges():
    rng = np.random.default_rng(0)
    words = rng.integers(0, 256, (5000, 32), dtype=np.uint8)
    q = words[rng.integers(0, 5000, 301)] ^ np.packbits(rng.random((301, 256)) < 0.1, axis=1)
    q[:50] = rng.integers(0, 256, (50, 32), dtype=np.uint8)  # far from every word
    cols = _columns(words)
    for start, stop in [(0, 5000), (0, 1), (1234, 4321), (4999, 5000)]:
        rows, dist = hamming.nearest(q, cols, start, stop)
        o_rows, o_dist = _oracle(q, words[start:stop])
        np.testing.assert_array_equal(dist, o_dist)
        np.testing.assert_array_equal(rows, o_rows)


def test_empty_ranges_and_queries():
    cols = _columns(np.zeros((3, 32), np.uint8))
    rows, dist = hamming.nearest(np.zeros((4, 32), np.uint8), cols, 3, 3)
    assert rows.tolist() == [-1] * 4 and dist.tolist() == [hamming.NO_WORD] * 4 == [257] * 4
    rows, dist = hamming.nearest(np.zeros((0, 32), np.uint8), cols, 0, 3)
    assert rows.shape == dist.shape == (0,)


def test_unaligned_and_strided_queries():
    rng = np.random.default_rng(1)
    words = rng.integers(0, 256, (100, 32), dtype=np.uint8)
    buf = np.zeros(33 * 10 + 1, np.uint8)[1:].reshape(10, 33)[:, :32]  # odd offset, row stride 33
    buf[:] = words[:10]
    rows, dist = hamming.nearest(buf, _columns(words), 0, 100)
    assert rows.tolist() == list(range(10)) and dist.tolist() == [0] * 10
    with pytest.raises(ValueError):
        hamming.nearest(np.zeros((2, 16), np.uint8), _columns(words), 0, 100)
    with pytest.raises(ValueError, match="chunk_rows"):
        hamming.nearest(buf, _columns(words), 0, 100, chunk_rows=hamming.CHUNK_ROWS + 1)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n_train=st.integers(2, 300), n_queries=st.integers(0, 41),
       distinct=st.integers(1, 40), flips=st.floats(0.0, 0.5))
def test_two_nearest_equals_faiss_flat_k2(seed, n_train, n_queries, distinct, flips):
    """The verification's 2-NN (Lowe's ratio test): both distances as faiss' k=2 search, the nearest row wherever
    it is unique (the ratio test only keeps those), the lowest row among equals otherwise."""
    rng = np.random.default_rng(seed)
    codes = rng.integers(0, 256, (distinct, 32), dtype=np.uint8)
    train = codes[rng.integers(0, distinct, n_train)]
    bits = rng.random((n_queries, 256)) < flips
    q = codes[rng.integers(0, distinct, n_queries)] ^ np.packbits(bits, axis=1)
    rows, d1, d2 = hamming.two_nearest(q, train)
    index = faiss.IndexBinaryFlat(256)
    index.add(train)
    dist, ids = index.search(np.ascontiguousarray(q).reshape(-1, 32), 2)
    np.testing.assert_array_equal(d1, dist[:, 0])
    np.testing.assert_array_equal(d2, dist[:, 1])
    unique = d1 < d2
    np.testing.assert_array_equal(rows[unique], ids[unique, 0])
    full = np.unpackbits(q[:, None, :] ^ train[None, :, :], axis=2).sum(axis=2)
    if len(q):
        np.testing.assert_array_equal(rows, np.argmin(full, axis=1))  # lowest row among equals


def test_two_nearest_needs_two_train_rows():
    with pytest.raises(ValueError, match="train rows"):
        hamming.two_nearest(np.zeros((3, 32), np.uint8), np.zeros((1, 32), np.uint8))
