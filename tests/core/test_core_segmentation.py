"""Place segmentation beyond the thesis: fixed texture-category bags, category difference, the 4-input FIS, the
category resolver (place model + hysteresis) and its configuration; the thesis mode stays exactly the thesis."""

import numpy as np
import pytest
from core_images import checkerboard, halves, noise, stripes
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.distance import cityblock

from semslam_core.comparison import CATEGORY_BINS, Differences, category_difference, row_category_bags
from semslam_core.fuzzy_inference import MAX_SIMILARITY, MIN_SIMILARITY, SimilarityFIS
from semslam_core.location_resolver import LocationResolver
from semslam_core.pipeline import CoreConfig, SemanticPipeline
from semslam_core.semantic_descriptor import describe

GRID = (5, 8)
N_CAT = CATEGORY_BINS**3


def _sigs(values, rows=5, cols=8):
    """(rows*cols, 3) signatures, every patch of row r set to values[r]."""
    return np.repeat(np.asarray(values, dtype=np.float64), cols, axis=0).reshape(rows * cols, 3)


def test_row_bags_count_fixed_categories_per_row():
    s = _sigs([[0.0, 0.0, 0.0], [0.99, 0.99, 0.99], [0.3, 0.6, 0.9], [1.0, 0.0, 0.25], [0.5, 0.5, 0.5]])
    b = row_category_bags(s, GRID)
    assert b.shape == (5, N_CAT) and b.sum() == 40 and np.all(b.sum(axis=1) == 8)
    # bins of 0.25: 0.3 -> 1, 0.6 -> 2, 0.9 -> 3; 1.0 falls into the last bin
    codes = [0, 63, (1 * 4 + 2) * 4 + 3, (3 * 4 + 0) * 4 + 1, (2 * 4 + 2) * 4 + 2]
    assert [int(np.argmax(r)) for r in b] == codes
    # only the first three values count (extra channels are ignored)
    assert np.array_equal(row_category_bags(np.hstack([s, np.random.default_rng(0).random((40, 3))]), GRID), b)
    with pytest.raises(ValueError):
        row_category_bags(s[:39], GRID)
    with pytest.raises(ValueError):
        row_category_bags(s[:, :2], GRID)


def test_row_bags_match_a_per_patch_count():
    rng = np.random.default_rng(1)
    s = rng.random((40, 3))
    want = np.zeros((5, N_CAT))
    for p, (a, b, c) in enumerate(s):
        q = [min(int(v * CATEGORY_BINS), CATEGORY_BINS - 1) for v in (a, b, c)]
        want[p // 8, (q[0] * CATEGORY_BINS + q[1]) * CATEGORY_BINS + q[2]] += 1
    assert np.array_equal(row_category_bags(s, GRID), want)


def test_category_difference_known_values():
    a = row_category_bags(_sigs([[0.1, 0.1, 0.1]] * 5), GRID)
    b = row_category_bags(_sigs([[0.9, 0.9, 0.9]] * 5), GRID)
    assert category_difference(a, a) == 0.0
    assert category_difference(a, b) == 100.0
    assert category_difference(3 * a, a) == 0.0  # the place model is a sum of frames: only proportions count
    half = row_category_bags(_sigs([[0.1, 0.1, 0.1]] * 2 + [[0.9, 0.9, 0.9]] * 3), GRID)
    assert category_difference(a, half) == pytest.approx(60.0)  # 3 of 5 rows fully different
    assert category_difference(np.zeros_like(a), a) == 0.0  # nothing to compare with
    with pytest.raises(ValueError):
        category_difference(a, a[:4])


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, (2, 5, N_CAT), elements=st.floats(0, 20)))
def test_category_difference_is_mean_half_l1_like_scipy(bags):
    m, b = bags
    ok = (m.sum(axis=1) > 0) & (b.sum(axis=1) > 0)
    got = category_difference(m, b)
    assert 0.0 <= got <= 100.0
    if ok.any():
        want = np.mean([cityblock(x / x.sum(), y / y.sum()) / 2 for x, y in zip(m[ok], b[ok], strict=True)]) * 100
        assert got == pytest.approx(want, abs=1e-9)
    assert category_difference(m, m) == pytest.approx(0.0, abs=1e-12)


def test_differences_with_and_without_category():
    d3 = Differences(1.0, 2.0, 3.0)
    assert d3.as_array().tolist() == [1.0, 2.0, 3.0] and "category" not in d3.to_dict()
    d4 = Differences(1.0, 2.0, 3.0, 4.0)
    assert d4.as_array().tolist() == [1.0, 2.0, 3.0, 4.0] and d4.to_dict()["category"] == 4.0


def test_fis_thesis_figures_hold_and_the_category_input_has_its_own_rules():
    thesis = SimilarityFIS()
    for x, want in (((0, 0, 0), 8.31), ((0, 10, 0), 8.31), ((10, 10, 10), 8.31), ((95, 95, 95), 1.69),
                    ((50, 50, 50), 5.00)):
        assert thesis.evaluate(x) == pytest.approx(want, abs=0.01)
    assert thesis.n_inputs == 3
    cat = SimilarityFIS(0, 0, 0, category_weight=1.0)
    assert cat.n_inputs == 4
    assert cat.evaluate([100, 100, 100, 0]) == pytest.approx(MAX_SIMILARITY)  # layout rules weigh nothing
    assert cat.evaluate([0, 0, 0, 100]) == pytest.approx(MIN_SIMILARITY)
    xs = np.linspace(0, 100, 201)
    ys = cat.evaluate(np.column_stack([np.zeros((201, 3)), xs]))
    assert np.all(np.diff(ys) <= 1e-12) and ys[0] > ys[-1]  # monotone in the category difference
    assert cat.evaluate([0, 0, 0, 70]) == pytest.approx(3.607, abs=1e-3)  # the default threshold 3.6 ~ 70
    # with the layout rules at full weight, "layout similar" fires as hard as "category different": 5.0, so a
    # category change alone can never score below the thesis threshold (why layout_weight defaults to 0)
    both = SimilarityFIS(1, 1, 1, category_weight=1.0)
    assert both.evaluate([0, 0, 0, 100]) == pytest.approx(5.0)
    assert both.evaluate([0, 0, 0, 0]) == pytest.approx(MAX_SIMILARITY)
    with pytest.raises(ValueError):
        cat.evaluate([0, 0, 0])
    with pytest.raises(ValueError):
        thesis.evaluate([0, 0, 0, 0])
    with pytest.raises(ValueError):
        SimilarityFIS(category_weight=1.5)


A = _sigs([[0.1, 0.2, 0.3]] * 5)
B = _sigs([[0.8, 0.7, 0.9]] * 5)
DESC = describe(np.repeat([[0, 0, 0, 0, 1, 1, 1, 1]], 5, axis=0))


def _run(resolver, sigs):
    return [resolver.update(DESC, s) for s in sigs]


def test_category_resolver_hysteresis_starts_a_place_on_the_kth_frame():
    r = LocationResolver(3.6, mode="category", hysteresis_frames=3)
    out = _run(r, [A] * 5 + [B] * 6)
    assert [i for i, d in enumerate(out) if d.new_place] == [0, 7]  # B from 5: 5, 6 below the threshold, 7 new
    assert [d.low_run for d in out[4:9]] == [0, 1, 2, 3, 0]
    assert out[5].differences.category == 100.0 and out[5].similarity == pytest.approx(MIN_SIMILARITY)
    assert out[8].differences.category == 0.0  # the new place's model is the run of B frames
    assert out[1].similarity == pytest.approx(MAX_SIMILARITY)


def test_category_resolver_ignores_short_glimpses_and_learns_the_place():
    r = LocationResolver(3.6, mode="category", hysteresis_frames=3)
    out = _run(r, [A] * 8 + [B, B] + [A] * 8 + [B] * 3)
    # two odd frames do not start a place; they join the place model (the place "contains" some B: 2 of 18),
    # so later B frames differ less than 100 but still enough
    assert [i for i, d in enumerate(out) if d.new_place] == [0, 20]
    assert out[18].differences.category == pytest.approx(100 * 16 / 18)
    k1 = LocationResolver(3.6, mode="category", hysteresis_frames=1)
    assert [i for i, d in enumerate(_run(k1, [A] * 4 + [B] + [A] * 3)) if d.new_place] == [0, 4, 5]


def test_category_resolver_needs_signatures_and_resets():
    r = LocationResolver(3.6, mode="category")
    with pytest.raises(ValueError, match="signatures"):
        r.update(DESC)
    r.update(DESC, A)
    r.reset(DESC)  # no signatures: the model restarts from the next frame, which does not start a place
    assert not r.update(DESC, B).new_place
    assert r.score(DESC, B)[1].category == 0.0
    r.reset(DESC, A)
    assert r.score(DESC, B)[1].category == 100.0
    r.reset(None)
    assert r.update(DESC, B).new_place
    with pytest.raises(ValueError):
        LocationResolver(3.6, mode="nope")
    with pytest.raises(ValueError):
        LocationResolver(3.6, mode="category", fis=SimilarityFIS())  # needs the 4-input FIS
    with pytest.raises(ValueError):
        LocationResolver(5.0, hysteresis_frames=0)


def test_thesis_mode_is_the_thesis_resolver():
    """make_resolver() in thesis mode decides exactly like LocationResolver(threshold, fis), signatures or not."""
    rng = np.random.default_rng(3)
    grids = [rng.integers(0, 4, (5, 8)) for _ in range(40)]
    grids[10:20] = [np.repeat([[0, 0, 0, 0, 1, 1, 1, 1]], 5, axis=0)] * 10
    old = LocationResolver(5.0, SimilarityFIS())
    new = CoreConfig().make_resolver()
    assert new.mode == "thesis" and new.hysteresis_frames == 1 and new.threshold == 5.0
    for g in grids:
        d = describe(g)
        a, b = old.update(d), new.update(d, rng.random((40, 3)))
        assert (a.similarity, a.new_place, a.differences) == (b.similarity, b.new_place, b.differences)
        assert b.differences is None or b.differences.category is None


def test_core_config_resolver_fields():
    cfg = CoreConfig(resolver_mode="category")
    r = cfg.make_resolver()
    assert (r.mode, r.threshold, r.hysteresis_frames) == ("category", 3.6, 3)
    assert r.fis.weights.tolist() == [0.0, 0.0, 0.0, 1.0]
    r2 = CoreConfig(resolver_mode="category", layout_weight=0.5, size_weight=0.5, hysteresis_frames=2,
                    category_weight=0.8).make_resolver()
    assert r2.fis.weights.tolist() == [0.25, 0.5, 0.5, 0.8] and r2.hysteresis_frames == 2
    assert CoreConfig(hysteresis_frames=2).make_resolver().hysteresis_frames == 2
    for bad in ({"resolver_mode": "x"}, {"category_threshold": 11}, {"layout_weight": 2}, {"hysteresis_frames": 0},
                {"category_weight": -1}):
        with pytest.raises(ValueError):
            CoreConfig(**bad)


def test_service_settings_default_to_the_measured_category_resolver():
    config = pytest.importorskip("service.config")
    s = config.CoreSettings()
    assert s.resolver_mode == "category"
    c = CoreConfig(resolver_mode=s.resolver_mode)
    assert (s.category_weight, s.layout_weight, s.category_threshold) == (c.category_weight, c.layout_weight,
                                                                           c.category_threshold)
    assert s.hysteresis_frames == c.hysteresis_frames


def _frame(kind: str, i: int, h: int = 240, w: int = 320) -> np.ndarray:
    if kind == "a":  # stripes | noise
        return halves(np.roll(stripes(h, w, period=12), i, axis=1), noise(h, w, seed=i))
    return halves(np.roll(checkerboard(h, w, square=4), i, axis=0), np.full((h, w), 90, np.uint8))


def test_pipeline_category_mode_on_generated_frames():
    frames = [_frame("a", i) for i in range(6)] + [_frame("b", i) for i in range(6)]
    pipe = SemanticPipeline(CoreConfig(resolver_mode="category"))
    out = [pipe.step(f, source=i).decision for i, f in enumerate(frames)]
    assert [i for i, d in enumerate(out) if d.new_place] == [0, 8]
    thesis = SemanticPipeline(CoreConfig())
    assert thesis.resolver.mode == "thesis"
