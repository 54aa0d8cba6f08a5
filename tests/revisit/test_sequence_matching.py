"""Sequence-aware scoring (semslam_core.sequence_matching) against a brute-force oracle, and in the detector."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semslam_core.sequence_matching import SequenceHistory, diagonal_offsets, diagonal_scores, window_ranks


def _oracle(windows, velocities, min_frames):
    """Loops over candidates, velocities and frames: the definition in the module docstring."""
    k, length, width = windows.shape
    score, best = np.full(k, np.nan), np.full(k, -1)
    for c in range(k):
        for vi, v in enumerate(velocities):
            vals = []
            for lag in range(length):
                o = math.floor(v * lag + 0.5)
                if o < width and np.isfinite(windows[c, lag, o]):
                    vals.append(windows[c, lag, o])
            if len(vals) >= max(min_frames, 1):
                m = sum(vals) / len(vals)
                if np.isnan(score[c]) or m > score[c]:
                    score[c], best[c] = m, vi
    return score, best


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), k=st.integers(0, 12), length=st.integers(1, 12), width=st.integers(1, 20),
       velocities=st.lists(st.sampled_from([0.5, 0.8, 1.0, 1.25, 1.5, 2.0]), min_size=1, max_size=4, unique=True),
       missing=st.floats(0.0, 0.6), min_frames=st.integers(0, 8))
def test_diagonal_scores_equal_brute_force(seed, k, length, width, velocities, missing, min_frames):
    rng = np.random.default_rng(seed)
    w = rng.normal(size=(k, length, width))
    w[rng.random(w.shape) < missing] = np.nan
    score, best = diagonal_scores(w, diagonal_offsets(velocities, length), min_frames)
    want_score, want_best = _oracle(w, velocities, min_frames)
    np.testing.assert_allclose(score, want_score, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(best, want_best)


def test_diagonal_finds_the_aligned_run_and_its_velocity():
    # 6 recent frames; candidate 0's stored route matches them one for one (v = 1), candidate 1 matches every
    # other stored frame (v = 2), candidate 2 matches only the current frame (a single look-alike)
    length, width = 6, 12
    w = np.zeros((3, length, width))
    for lag in range(length):
        w[0, lag, lag] = 1.0
        w[1, lag, 2 * lag] = 1.0
    w[2, 0, 0] = 1.0
    score, best = diagonal_scores(w, diagonal_offsets((1.0, 2.0), length), min_frames=3)
    np.testing.assert_allclose(score, [1.0, 1.0, 1.0 / 6])
    assert best.tolist() == [0, 1, 0]
    # candidate 0's route starts 3 stored frames before it: the pairs beyond are missing, the diagonal still scores
    w[0, :, 4:] = np.nan
    score, best = diagonal_scores(w, diagonal_offsets((1.0, 2.0), length), min_frames=4)
    assert score[0] == 1.0 and best[0] == 0
    score, best = diagonal_scores(w, diagonal_offsets((1.0, 2.0), length), min_frames=5)
    assert np.isnan(score[0]) and best[0] == -1 and score[1] == 1.0


def test_offsets_round_half_up_and_window_ranks():
    assert diagonal_offsets((0.5, 1.25), 4).tolist() == [[0, 1, 1, 2], [0, 1, 3, 4]]
    assert window_ranks(np.array([5, 1]), 3).tolist() == [[5, 4, 3], [1, 0, -1]]


def test_history_keeps_the_last_frames_newest_first():
    h = SequenceHistory(3)
    for i in range(5):
        h.push(np.full(2, float(i)), mean=i, std=0.0 if i == 4 else 2.0)
    assert len(h) == 3 and [f[1] for f in h.frames] == [4.0, 3.0, 2.0] and h.frames[0][2] == 1.0
    h.clear()
    assert len(h) == 0


def _detector(length=6, velocities=(1.0, 2.0), min_frames=3, **kw):
    from semslam_core.revisit_detector import RevisitConfig, RevisitDetector
    from semslam_core.sequence_matching import SequenceConfig

    return RevisitDetector(RevisitConfig(sequence=SequenceConfig(length, velocities, min_frames), **kw))


def test_detector_sequence_scores_equal_a_loop_over_the_index():
    """The detector's gathering (rows by rank on each robot's route, centred hog scores of several frames in one
    product) against a loop over ``row_at`` / ``row_scores`` of the definition."""
    from .synth import two_traversals

    frames, _ = two_traversals(20)
    det = _detector()
    for i, f in enumerate(frames[:20]):  # two robots' routes interleaved in the index
        det.add("a" if i % 3 else "b", i, i, det.describe(f))
    hist = SequenceHistory(6)
    rng = np.random.default_rng(0)
    stats = []
    for i in range(20, 26):
        v = det.describe(frames[i], learn=False)
        m, sd = float(rng.normal(0, 0.05)), float(rng.uniform(0.05, 0.2))
        hist.push(v.hog if i != 23 else None, m, sd)  # one frame without a vector
        stats.insert(0, (v.hog if i != 23 else None, m, sd))
    rows = np.arange(len(det))
    got = det.sequence_scores(rows, hist)
    ch = det.index.hog
    want = np.full(len(rows), np.nan)
    for k in rows:
        code, rank = int(det.index.robot_of(np.array([k]))[0]), int(det.index.rank_of(np.array([k]))[0])
        for v in (1.0, 2.0):
            vals = []
            for lag, (q, m, sd) in enumerate(stats):
                row = det.index.row_at(code, rank - math.floor(v * lag + 0.5))
                if q is not None and row is not None:
                    vals.append((float(ch.row_scores(q, np.array([row]))[0]) - m) / sd)
            if len(vals) >= 3 and (np.isnan(want[k]) or np.mean(vals) > want[k]):
                want[k] = np.mean(vals)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    assert np.isnan(got).any() and np.isfinite(got).any()  # routes' first frames have too few pairs


def test_sequence_evidence_finds_the_second_traversal():
    from .synth import two_traversals

    frames, truth = two_traversals(40)
    for length in (0, 8):
        det = _detector(length, (0.8, 1.0, 1.25), 4, sequence_min_lag=0)
        hits = claims = 0
        for i, f in enumerate(frames):
            v = det.describe(f)
            d = det.detect("r", i, v)
            if d.revisit is not None:
                claims += 1
                hits += d.revisit.key in truth[i]
            det.add("r", i, i, v)
        assert claims >= 30 and hits == claims, length


def test_own_recent_frames_get_no_sequence_evidence():
    from .synth import two_traversals

    frames, _ = two_traversals(30)
    for min_lag, boosted in ((0, True), (100, False)):
        det = _detector(8, (1.0,), 2, sequence_min_lag=min_lag)
        det.sequence_evidence = lambda rows, hist: np.full(len(rows), 1000.0)  # noqa: ARG005
        top = []
        for i, f in enumerate(frames):
            v = det.describe(f)
            d = det.detect("r", i, v)
            top.append(max((c.score for c in d.candidates), default=0.0))
            det.add("r", i, i, v)
        assert (max(top) >= 1000) is boosted  # every candidate here is < 60 frames back
        det.add("other", 0, 100, det.describe(frames[5]))
        d = det.detect("r", 60, det.describe(frames[5]))
        assert max(c.score for c in d.candidates) >= 1000  # another robot's keyframe always may


def test_recent_window_counts_moving_frames_and_dark_frames_add_no_evidence():
    from .synth import two_traversals

    frames, _ = two_traversals(30)
    for moving in (False, True):
        det = _detector(0, recent_moving=moving)
        for i in range(30):
            det.add("r", i, i, det.describe(frames[i]))
        for t in range(25):  # the robot stands at frame 29's spot for 25 frames: frame 29 is 25 frames back
            d = det.detect("r", 30 + t, det.describe(frames[29]))
        assert (29 in [c.key for c in d.candidates]) is not moving
    dark = (frames[5] // 40).astype(np.uint8)  # a near-black frame: no gradient vector, no evidence
    v = det.describe(dark)
    assert v.gradient is None
    assert all(c.score == 0 or c.score < 1e-9 for c in det.detect("q", 0, v).candidates)


def test_lookup_margin_is_the_score_minus_the_best_score_elsewhere():
    from .synth import two_traversals

    frames, _ = two_traversals(30)
    det = _detector(0)
    for i in range(30):
        det.add("a" if i < 25 else "b", i, i, det.describe(frames[i]))
    ranked = det.rank(det.describe(frames[35], learn=False), k=30)
    cands = ranked.candidates
    assert cands[0].key in (4, 5, 6) and cands[0].margin > 0
    rank_of = {c.key: (c.key >= 25, c.key - 25 * (c.key >= 25)) for c in cands}
    for c in cands:  # against the candidates reported (k covers every retrieved row here)
        far = [o.score for o in cands if rank_of[o.key][0] != rank_of[c.key][0]
               or abs(rank_of[o.key][1] - rank_of[c.key][1]) > det.config.lookup_margin_ranks]
        assert c.margin == pytest.approx(c.score - max(far, default=0.0), abs=1e-9)


def test_route_margin_shifts_every_score_by_the_best_one_elsewhere():
    from .synth import two_traversals

    frames, _ = two_traversals(30)
    plain, margin = _detector(0), _detector(0, route_margin_ranks=2)
    for i, f in enumerate(frames):
        v = plain.describe(f)
        a, b = plain.detect("r", i, v, k=500), margin.detect("r", i, v, k=500)
        assert [c.key for c in a.candidates] == [c.key for c in b.candidates]  # the order stays
        if a.candidates:
            top = a.candidates[0].key
            shift = max((c.score for c in a.candidates if abs(c.key - top) > 2), default=0.0)
            np.testing.assert_allclose([c.score for c in b.candidates], [c.score - shift for c in a.candidates],
                                       atol=1e-9)
        plain.add("r", i, i, v)
        margin.add("r", i, i, v)
