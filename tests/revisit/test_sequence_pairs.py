"""The detector's sequence scores from the pairs the diagonals read (``RevisitDetector.sequence_scores`` over
``DenseChannel.scores_each``) against the whole-window gathering they replace (semslam 6928277, kept here as the
oracle): the same scores to the bit, for every storage, centred or not, with rows and frames lacking a vector,
windows that overlap (neighbouring candidates) and windows far apart (a large map's look-alikes)."""

from __future__ import annotations

import numpy as np
import pytest

from semslam_core.dense_channel import DenseChannel, encode, pair_products, products
from semslam_core.retrieval_index import Query
from semslam_core.revisit_detector import RevisitConfig, RevisitDetector
from semslam_core.sequence_matching import (
    SequenceConfig,
    SequenceHistory,
    diagonal_offsets,
    diagonal_scores,
    window_ranks,
)


def whole_window_scores(det: RevisitDetector, rows: np.ndarray, history: SequenceHistory) -> np.ndarray:
    """``sequence_scores`` as of 6928277: every stored frame of every window against every recent frame."""
    c = det.config
    offs = diagonal_offsets(c.sequence.velocities, c.sequence.length)
    width = int(offs.max()) + 1
    rows = np.asarray(rows, np.int64)
    wrows = det.index.rows_at(np.repeat(det.index.robot_of(rows)[:, None], width, axis=1),
                              window_ranks(det.index.rank_of(rows), width))
    frames = list(history.frames)
    have = [i for i, f in enumerate(frames) if f[0] is not None]
    found = wrows >= 0
    if not have or not found.any():
        return np.full(len(rows), np.nan)
    uniq, pos = np.unique(wrows[found], return_inverse=True)
    q = np.stack([frames[i][0] for i in have])
    mean = np.array([frames[i][1] for i in have])[:, None]
    std = np.array([frames[i][2] for i in have])[:, None]
    z = np.full((len(frames), len(uniq)), np.nan)
    z[have] = (det.index.dense(c.sequence_channel).scores_many(q, uniq) - mean) / std
    col = np.zeros(wrows.shape, np.int64)
    col[found] = pos
    windows = np.where(found[:, None, :], z[:, col].transpose(1, 0, 2), np.nan)
    return diagonal_scores(windows, offs, c.sequence.min_frames)[0]


def _unit(rng, n, dim, storage="float32"):
    """Unit rows; non-negative for unsigned storage (uint8 codes hold no negative value, as the channels' rows)."""
    x = rng.standard_normal((n, dim)).astype(np.float32)
    x = np.abs(x) if storage == "uint8" else x
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def _detector(seed, storage, channel, n, length, velocities, min_frames):
    rng = np.random.default_rng(seed)
    det = RevisitDetector(RevisitConfig(sequence=SequenceConfig(length, velocities, min_frames),
                                        sequence_channel=channel, dense_storage=storage, exact_limit=64))
    ix = det.index
    grad, hog = _unit(rng, n, ix.gradient.dim, storage), _unit(rng, n, ix.hog.dim, storage)
    robots = rng.choice(["a", "b", "c"], n, p=[0.5, 0.3, 0.2]).tolist()
    for i in range(n):  # some rows without a vector of the channel (restored maps, synthetic rows)
        ix.add(robots[i], i, Query(None, None if i % 13 == 5 else grad[i], None, None if i % 7 == 3 else hog[i]))
    hist = SequenceHistory(length)
    for i in range(length):
        v = (grad if channel == "gradient" else hog)[int(rng.integers(0, n))] + 0.1 * _unit(rng, 1, (
            ix.gradient if channel == "gradient" else ix.hog).dim)[0]
        hist.push(None if i % 5 == 2 else (v / np.linalg.norm(v)).astype(np.float32),
                  float(rng.normal(0, 0.05)), float(rng.uniform(0.05, 0.2)))
    return det, hist, rng


@pytest.mark.parametrize("storage", ["int16", "int8", "uint8", "float32"])
@pytest.mark.parametrize("channel", ["hog", "gradient"])
@pytest.mark.parametrize("seed, length, velocities, min_frames", [
    (0, 10, (0.8, 1.0, 1.25), 5), (1, 6, (1.0, 2.0), 3), (2, 3, (1.0,), 1), (3, 12, (0.5, 1.5), 4)])
def test_sequence_scores_equal_the_whole_windows(storage, channel, seed, length, velocities, min_frames):
    det, hist, rng = _detector(seed, storage, channel, 300, length, velocities, min_frames)
    for rows in (rng.choice(len(det.index), 60, replace=False),  # far apart
                 np.arange(100, 140), np.array([0, 1, 2]), np.zeros(0, np.int64), rng.integers(0, 300, 50)):
        got = det.sequence_scores(rows, hist)
        want = whole_window_scores(det, rows, hist)
        np.testing.assert_array_equal(got, want)
    assert np.isfinite(got).any()


def test_sequence_scores_with_a_short_or_empty_history():
    det, hist, rng = _detector(4, "int16", "hog", 120, 10, (0.8, 1.0, 1.25), 2)
    short = SequenceHistory(10)
    for vec, m, sd in list(hist.frames)[:3][::-1]:
        short.push(vec, m, sd)
    rows = rng.choice(120, 40, replace=False)
    np.testing.assert_array_equal(det.sequence_scores(rows, short), whole_window_scores(det, rows, short))
    assert np.isnan(det.sequence_scores(rows, SequenceHistory(10))).all()
    blank = SequenceHistory(10)
    blank.push(None)
    assert np.isnan(det.sequence_scores(rows, blank)).all()


@pytest.mark.parametrize("storage", ["int16", "int8", "uint8", "float32"])
@pytest.mark.parametrize("centred", [True, False])
def test_scores_pairs_equal_scores_many(storage, centred):
    rng = np.random.default_rng(7)
    ch = DenseChannel(40, storage=storage, centred=centred)
    x = _unit(rng, 200, 40, storage)
    for i in range(200):
        ch.add(None if i % 9 == 4 else x[i])
    qs = _unit(rng, 5, 40)
    qidx, rows = rng.integers(0, 5, 120), rng.integers(0, 200, 120)
    got = ch.scores_pairs(qs, qidx, rows)
    span = np.unique(rows) if storage == "float32" else rows  # float32: BLAS over the rows asked for
    want = ch.scores_many(qs, span)[qidx, np.searchsorted(span, rows) if storage == "float32" else np.arange(120)]
    np.testing.assert_array_equal(got, want)
    np.testing.assert_allclose(got, ch.scores_many(qs, rows)[qidx, np.arange(120)], rtol=1e-5, atol=1e-6)
    assert np.isnan(got).any() and np.isfinite(got).any()
    assert len(ch.scores_pairs(qs, np.zeros(0, np.int64), np.zeros(0, np.int64))) == 0


@pytest.mark.parametrize("storage", ["int16", "int8", "uint8"])
@pytest.mark.parametrize("dim", [1, 7, 16, 17, 40, 576, 1620, 1621])
def test_pair_products_equal_products_to_the_bit(storage, dim):
    rng = np.random.default_rng(dim)
    x = rng.standard_normal((50, dim)).astype(np.float32)
    codes, scale = encode(np.abs(x) if storage == "uint8" else x, storage)
    qs = rng.standard_normal((11, dim)).astype(np.float32)
    rows, qidx = rng.integers(0, 50, 200), rng.integers(0, 11, 200)
    np.testing.assert_array_equal(pair_products(codes, scale, rows, qidx, qs),
                                  products(codes, scale, rows, qs)[np.arange(200), qidx])
