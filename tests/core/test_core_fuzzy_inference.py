import numpy as np
import pytest

from semslam_core.comparison import Differences
from semslam_core.fuzzy_inference import MAX_SIMILARITY, MIN_SIMILARITY, SimilarityFIS, trapmf

# scikit-fuzzy 0.5 calls np.maximum with three positional arguments (deprecated in numpy 2.x)
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

THESIS = [((0, 0, 0), 8.31), ((0, 10, 0), 8.31), ((10, 10, 10), 8.31), ((95, 95, 95), 1.69), ((50, 50, 50), 5.00)]


@pytest.mark.parametrize("x,expected", THESIS)
def test_thesis_figures(x, expected):
    assert SimilarityFIS().evaluate(x) == pytest.approx(expected, abs=0.01)


def test_constants_and_vectorised_shape():
    assert pytest.approx(8.3066, abs=1e-4) == MAX_SIMILARITY
    assert pytest.approx(1.6934, abs=1e-4) == MIN_SIMILARITY
    fis = SimilarityFIS()
    x = np.array([t for t, _ in THESIS], dtype=float)
    out = fis.evaluate(x.reshape(1, 5, 3))
    assert out.shape == (1, 5)
    assert np.allclose(out[0], [fis.evaluate(t) for t in x])
    assert isinstance(fis.evaluate(Differences(0, 0, 0)), float)


def test_score_falls_monotonically_with_equal_differences():
    d = np.linspace(0, 100, 201)
    s = SimilarityFIS().evaluate(np.stack([d, d, d], axis=1))
    assert np.all(np.diff(s) <= 1e-12)


def test_bad_input_and_weights():
    with pytest.raises(ValueError):
        SimilarityFIS().evaluate([1.0, 2.0])
    with pytest.raises(ValueError):
        SimilarityFIS().evaluate([np.nan, 0, 0])
    with pytest.raises(ValueError):
        SimilarityFIS(size_weight=-1)
    assert SimilarityFIS(0, 0, 0).evaluate([0, 0, 0]) == 5.0


def test_trapmf_shoulders():
    assert trapmf(np.array([0, 5, 10, 50, 90, 100]), 0, 0, 10, 90).tolist() == [1, 1, 1, 0.5, 0, 0]
    assert trapmf(np.array([0, 10, 50, 90, 100]), 10, 90, 100, 100).tolist() == [0, 0, 0.5, 1, 1]


def _skfuzzy_system(weights):
    fuzz = pytest.importorskip("skfuzzy")
    from skfuzzy import control as ctrl

    names = ["size", "quadrant", "relationship"]
    ins = [ctrl.Antecedent(np.linspace(0, 100, 101), n) for n in names]
    for a in ins:
        a["similar"] = fuzz.trapmf(a.universe, [0, 0, 10, 90])
        a["different"] = fuzz.trapmf(a.universe, [10, 90, 100, 100])
    out = ctrl.Consequent(np.linspace(0, 10, 101), "similarity", defuzzify_method="centroid")
    out["dissimilar"] = fuzz.trapmf(out.universe, [0, 0, 1, 5])
    out["similar"] = fuzz.trapmf(out.universe, [5, 9, 10, 10])
    rules = [ctrl.Rule(a["different"], out["dissimilar"] % weights[i]) for i, a in enumerate(ins)]
    rules += [ctrl.Rule(a["similar"], out["similar"] % weights[i]) for i, a in enumerate(ins)]
    sim = ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules))
    return fuzz, names, rules, out, sim


@pytest.mark.parametrize("weights", [(1.0, 1.0, 1.0), (1.0, 0.5, 0.7)])
def test_rule_firing_and_aggregate_match_scikit_fuzzy(weights):
    """Oracle: scikit-fuzzy's rule firing, clipped output terms and its own (exact) centroid of our aggregate.

    The thesis' figures are MATLAB's 101-sample centroid sum; scikit-fuzzy integrates the piecewise-linear
    aggregate exactly (8.2778 instead of 8.3066 at (0, 0, 0)), so the defuzzified values differ by that offset."""
    fuzz, names, rules, out, sim = _skfuzzy_system(weights)
    ours = SimilarityFIS(*weights)
    rng = np.random.default_rng(0)
    xs = np.concatenate([rng.uniform(0, 100, (250, 3)), rng.choice([0.0, 10.0, 50.0, 90.0, 100.0], (50, 3))])
    f_diff, f_sim = ours.firing(xs)
    agg = ours.aggregate(xs)
    y = np.linspace(0, 10, 101)
    for i, x in enumerate(xs):
        for name, v in zip(names, x, strict=True):
            sim.input[name] = v
        sim.compute()
        firing = np.array([r.aggregate_firing[sim] for r in rules]) * np.array(weights * 2)
        assert np.allclose(firing, np.concatenate([f_diff[i], f_sim[i]]), atol=1e-12)
        assert out["dissimilar"].membership_value[sim] == pytest.approx(f_diff[i].max(), abs=1e-12)
        assert out["similar"].membership_value[sim] == pytest.approx(f_sim[i].max(), abs=1e-12)
        # skfuzzy adds the clipping points to the universe before integrating; same aggregate otherwise
        assert fuzz.defuzz(y, agg[i], "centroid") == pytest.approx(sim.output["similarity"], abs=1e-3)
        assert abs(ours.evaluate(x) - sim.output["similarity"]) < 0.035
