import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from semslam_core.fuzzy_art import FuzzyART


def _blobs(n: int, dim: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0.1, 0.9, (6, dim))
    x = centres[rng.integers(0, 6, n)] + rng.normal(0, 0.05, (n, dim))
    return np.clip(x, 0.0, 1.0)


def test_first_patch_creates_category_zero_with_complement_coded_weight():
    art = FuzzyART(3)
    assert art.learn(np.array([[0.2, 0.5, 0.9]])).tolist() == [0]
    assert np.allclose(art.weights, [[0.2, 0.5, 0.9, 0.8, 0.5, 0.1]])
    assert art.counts.tolist() == [1]


def test_vigilance_test_and_fast_learning_by_hand():
    art = FuzzyART(2, vigilance=0.8)
    art.learn(np.array([[0.5, 0.5]]))  # w0 = [.5 .5 .5 .5]
    # I = [.6 .5 .4 .5]: |I ^ w0| = .5+.5+.4+.5 = 1.9 -> 1.9 / 2 = .95 >= .8 -> joins, w0 = [.5 .5 .4 .5]
    assert art.learn(np.array([[0.6, 0.5]])).tolist() == [0]
    assert np.allclose(art.weights[0], [0.5, 0.5, 0.4, 0.5])
    # far away: |I ^ w0| = .1+.1+.1+.1 -> match .2 < .8 -> new category
    assert art.learn(np.array([[0.9, 0.9]])).tolist() == [1]
    assert art.counts.tolist() == [2, 1]


def test_slow_learning_beta():
    art = FuzzyART(1, vigilance=0.0, beta=0.5)
    art.learn(np.array([[0.5]]))
    art.learn(np.array([[0.1]]))  # I = [.1 .9]; I ^ w = [.1 .5] -> w = .5 [.1 .5] + .5 [.5 .5] = [.3 .5]
    assert np.allclose(art.weights[0], [0.3, 0.5])


def test_later_patch_of_a_frame_joins_category_created_earlier_in_that_frame():
    art = FuzzyART(3)
    x = np.array([[0.3, 0.3, 0.3], [0.31, 0.3, 0.3], [0.9, 0.1, 0.5]])
    assert art.learn(x).tolist() == [0, 0, 1]


def test_categorize_does_not_learn_and_returns_minus_one():
    art = FuzzyART(3)
    art.learn(_blobs(200, 3, 1))
    state = art.to_state()
    probe = np.array([[0.0, 1.0, 0.0], *art.weights[:2, :3]])
    cats = art.categorize(probe)
    assert cats[0] == -1
    assert cats[1] == 0 and cats[2] == 1
    assert art.to_state() == state


def test_category_ids_never_change():
    art = FuzzyART(3)
    x = _blobs(400, 3, 2)
    first = art.learn(x[:200])
    w_before = art.weights.copy()
    art.learn(x[200:])
    # the ids given to the first 200 still name categories whose boxes contain those inputs
    again = art.categorize(x[:200])
    assert np.all(again >= 0)
    assert art.n_categories >= len(w_before)
    assert np.all(art.weights[: len(w_before)] <= w_before + 1e-15)  # fast learning only shrinks weights
    assert len(first) == 200


def test_state_round_trip_is_exact_through_json():
    art = FuzzyART(3, vigilance=0.9, alpha=1e-3, beta=0.7)
    art.learn(_blobs(300, 3, 3))
    state = json.loads(json.dumps(art.to_state()))
    back = FuzzyART.from_state(state)
    assert back.n_categories == art.n_categories
    assert np.array_equal(back.weights, art.weights)
    assert np.array_equal(back.counts, art.counts)
    x = _blobs(100, 3, 4)
    assert np.array_equal(back.learn(x), art.learn(x))
    assert np.array_equal(back.weights, art.weights)


def test_bad_input_raises():
    art = FuzzyART(3)
    with pytest.raises(ValueError):
        art.learn(np.zeros((2, 4)))
    with pytest.raises(ValueError):
        art.learn(np.array([[0.1, np.nan, 0.2]]))
    with pytest.raises(ValueError):
        art.learn(np.array([[0.1, 1.5, 0.2]]))
    with pytest.raises(ValueError):
        FuzzyART(3, vigilance=1.5)
    with pytest.raises(ValueError):
        FuzzyART.from_state({"version": 99})


@pytest.mark.parametrize("rho,beta,seed", [(0.885, 1.0, 0), (0.75, 1.0, 1), (0.95, 1.0, 2), (0.885, 0.6, 3)])
def test_same_categories_as_artlib_oracle(rho, beta, seed):
    artlib = pytest.importorskip("artlib")
    x = _blobs(400, 3, seed)
    ours = FuzzyART(3, vigilance=rho, alpha=1e-6, beta=beta)
    oracle = artlib.FuzzyART(rho=rho, alpha=1e-6, beta=beta)
    oracle.set_data_bounds(np.zeros(3), np.ones(3))
    labels = []
    for batch in np.array_split(x, 10):  # frame by frame, in order
        labels.append(ours.learn(batch))
        oracle.partial_fit(oracle.prepare_data(batch))
    assert np.array_equal(np.concatenate(labels), oracle.labels_)
    assert ours.n_categories == len(oracle.W)
    assert np.allclose(ours.weights, np.array(oracle.W), atol=1e-12)


def test_vigilance_monotonicity_is_not_a_theorem_for_online_art():
    """"Higher vigilance never gives fewer categories" is false for online (order-dependent) Fuzzy ART:
    at rho = 0.39 the box [0.2, 0.8] swallows 0.2 and then can take neither 0.0 nor 0.9 (3 categories); at
    rho = 0.66 the inputs pair up as {0.8, 0.9} and {0.2, 0.0} (2 categories). artlib agrees label for label,
    so the property tests below check what does hold."""
    x = np.array([[0.8], [0.2], [0.0], [0.9]])
    low, high = FuzzyART(1, vigilance=0.39), FuzzyART(1, vigilance=0.66)
    assert low.learn(x).tolist() == [0, 0, 1, 2]
    assert high.learn(x).tolist() == [0, 1, 1, 0]
    artlib = pytest.importorskip("artlib")
    for rho, expected in ((0.39, [0, 0, 1, 2]), (0.66, [0, 1, 1, 0])):
        oracle = artlib.FuzzyART(rho=rho, alpha=1e-6, beta=1.0)
        oracle.set_data_bounds(np.zeros(1), np.ones(1))
        oracle.partial_fit(oracle.prepare_data(x))
        assert oracle.labels_.tolist() == expected


# signatures on a 1e-4 lattice: distinct inputs then differ by far more than the rounding of |I ^ w|
signature_sets = arrays(np.int64, st.tuples(st.integers(1, 60), st.just(3)), elements=st.integers(0, 10_000)).map(
    lambda a: a / 10_000.0
)


@settings(max_examples=60, deadline=None)
@given(signature_sets, st.floats(0.0, 1.0))
def test_vigilance_bounds_the_category_count(x, rho):
    """rho = 0 gives one category, rho = 1 one per distinct signature, anything between lies between them."""
    n_distinct = len(np.unique(x, axis=0))
    counts = []
    for r in (0.0, rho, 1.0):
        art = FuzzyART(3, vigilance=r)
        art.learn(x)
        counts.append(art.n_categories)
    assert counts[0] == 1
    assert counts[2] == n_distinct
    assert 1 <= counts[1] <= n_distinct


@settings(max_examples=60, deadline=None)
@given(signature_sets, st.floats(0.0, 1.0))
def test_fast_learning_keeps_every_member_inside_a_box_that_passes_vigilance(x, rho):
    art = FuzzyART(3, vigilance=rho)
    labels = art.learn(x)
    w = art.weights
    coded = FuzzyART.complement_code(x)
    assert np.all(w[labels] <= coded + 1e-12)  # each member lies in its category's box
    assert np.all(w.sum(axis=1) >= rho * 3 - 1e-9)  # |w_j| >= rho |I|: the box passes its own vigilance test
    assert np.all(art.categorize(x) >= 0)  # a learned signature is always recognised again
    assert art.counts.sum() == len(x)
