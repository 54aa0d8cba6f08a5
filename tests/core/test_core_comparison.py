import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from semslam_core.comparison import angle_difference, compare, greedy_claim, size_difference
from semslam_core.semantic_descriptor import describe


def halves(cols_left=4):
    g = np.zeros((5, 8), int)
    g[:, cols_left:] = 1
    return g


def test_identical_and_empty_descriptors():
    d = describe(halves())
    assert compare(d, d).as_array().tolist() == [0, 0, 0]
    empty = describe(np.arange(40).reshape(5, 8))
    assert compare(empty, empty).as_array().tolist() == [0, 0, 0]
    assert compare(empty, d).as_array().tolist() == [100, 100, 100]
    assert compare(d, empty).as_array().tolist() == [100, 100, 100]


def test_size_difference_is_the_difference_eq_4_21_means():
    assert size_difference(40, 40) == 0
    assert size_difference(10, 40) == 75
    assert size_difference(40, 10) == 75
    assert size_difference(0, 0) == 0


def test_greedy_claim_thesis_example():
    # Fig. 4.12: Quadrants_S = [1 2; 1 3], Quadrants_L = [2 2; 3 3; 1 3]
    from scipy.spatial.distance import cdist

    d = cdist([[1, 2], [1, 3]], [[2, 2], [3, 3], [1, 3]])
    assert np.allclose(d, [[1.0, 2.2361, 1.0], [1.4142, 2.0, 0.0]], atol=1e-4)
    assert greedy_claim(d).tolist() == [0, 2]
    assert greedy_claim(np.array([[0.0, 1.0], [0.0, 5.0]])).tolist() == [0, 1]  # row 2 cannot reuse column 0


def test_angle_difference_eq_4_27_wraps():
    assert angle_difference(np.array([0.0, 315.0, 180.0, 90.0]), np.array([315.0, 0.0, 0.0, 270.0])).tolist() == [
        45,
        45,
        180,
        180,
    ]


def test_left_right_swapped_and_shifted_layouts():
    a = describe(halves())
    swapped = describe(1 - halves())  # same layout, other categories: comparison ignores category ids
    assert compare(a, swapped).as_array().tolist() == [0, 0, 0]
    top_bottom = np.zeros((5, 8), int)
    top_bottom[3:] = 1  # clusters in quadrants (2, 1) and (2, 3), related top / bottom
    d = compare(a, describe(top_bottom))
    assert d.size == 0
    assert d.quadrant == pytest.approx(math.sqrt(2) / math.sqrt(8) * 100)
    assert d.relationship == pytest.approx(50.0)  # left vs top and right vs bottom: 90 degrees each


def test_one_cluster_has_no_relations():
    one = np.arange(40).reshape(5, 8)
    one[:2, :2] = 100
    three = one.copy()
    three[3:, 6:] = 101
    three[3:, :2] = 102
    d = compare(describe(one), describe(three))
    assert d.relationship == 0.0
    assert d.size == pytest.approx(100 - 4 / 12 * 100)
    assert d.quadrant == 0.0


grids = arrays(np.int64, st.just((5, 8)), elements=st.integers(0, 3))


@settings(max_examples=100, deadline=None)
@given(grids)
def test_compare_with_itself_is_zero(g):
    d = describe(g)
    assert compare(d, d).as_array().tolist() == [0.0, 0.0, 0.0]


@settings(max_examples=100, deadline=None)
@given(grids, grids)
def test_differences_in_range(g1, g2):
    v = compare(describe(g1), describe(g2)).as_array()
    assert np.all(v >= 0) and np.all(v <= 100)
