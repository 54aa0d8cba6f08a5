import json

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy import ndimage

from semslam_core.clusters import find_clusters, label_components, quadrant_of
from semslam_core.semantic_descriptor import CompassTag, SemanticDescriptor, describe, relation_tags


def test_two_halves_give_two_clusters_in_the_right_quadrants_with_left_right_tags():
    g = np.zeros((5, 8), int)
    g[:, 4:] = 1
    d = describe(g)
    assert [c.category for c in d.clusters] == [0, 1]
    left, right = d.clusters
    assert left.size == right.size == 20
    assert left.centroid == (1.5, 2.0) and right.centroid == (5.5, 2.0)
    assert left.quadrant == (1, 2) and right.quadrant == (3, 2)
    assert d.relations[0, 1] == CompassTag.LEFT and d.relations[1, 0] == CompassTag.RIGHT
    assert d.relations[0, 0] == -1


def test_four_connectivity_single_patches_dropped_and_unknown_ignored():
    g = np.array(
        [
            [1, 1, 2, 0],
            [3, 1, 0, 1],
            [-1, -1, 0, 1],
        ]
    )
    clusters = find_clusters(g)
    by_cat = {c.category: c for c in clusters}
    assert set(by_cat) == {0, 1}
    assert [c.category for c in clusters] == [1, 0, 1]  # order of first patch: (0,0), (1,2), (1,3)
    assert clusters[0].patches == (0, 1, 5)
    assert clusters[1].patches == (6, 10)
    assert clusters[2].patches == (7, 11)
    assert label_components(g)[2, 0] == -1
    # diagonal neighbours are not connected (Fig. 4.5)
    diag = np.array([[1, 0], [0, 1]])
    assert find_clusters(diag) == []
    assert len(find_clusters(diag, min_size=1)) == 4


def test_quadrants_split_8x5_grid_3_2_3_by_2_1_2():
    qx = [quadrant_of(x, 0, 5, 8)[0] for x in range(8)]
    qy = [quadrant_of(0, y, 5, 8)[1] for y in range(5)]
    assert qx == [1, 1, 1, 2, 2, 3, 3, 3]
    assert qy == [1, 1, 2, 3, 3]


def test_compass_tags_all_eight_directions():
    centre = (4.0, 2.0)
    others = {
        CompassTag.LEFT: (6.0, 2.0),  # centre is left of a cluster to its right
        CompassTag.RIGHT: (2.0, 2.0),
        CompassTag.TOP: (4.0, 4.0),
        CompassTag.BOTTOM: (4.0, 0.0),
        CompassTag.TOP_LEFT: (6.0, 4.0),
        CompassTag.TOP_RIGHT: (2.0, 4.0),
        CompassTag.BOTTOM_LEFT: (6.0, 0.0),
        CompassTag.BOTTOM_RIGHT: (2.0, 0.0),
    }
    for tag, other in others.items():
        assert relation_tags(np.array([centre, other]))[0, 1] == tag
    assert CompassTag.LEFT.angle == 180 and CompassTag.BOTTOM_RIGHT.angle == 315 and CompassTag.RIGHT.angle == 0


def test_relations_are_opposite():
    rng = np.random.default_rng(0)
    c = rng.uniform(0, 8, (12, 2))
    t = relation_tags(c).astype(int)
    off = ~np.eye(12, dtype=bool)
    assert np.all((t[off] - t.T[off]) % 8 == 4)


def test_descriptor_json_round_trip():
    g = np.zeros((5, 8), int)
    g[:2, :3] = 1
    g[3:, 5:] = 2
    d = describe(g)
    back = SemanticDescriptor.from_dict(json.loads(json.dumps(d.to_dict())))
    assert back == d
    assert back.relations.dtype == np.int8
    empty = describe(np.arange(40).reshape(5, 8))
    assert empty.n_clusters == 0 and empty.relations.shape == (0, 0)
    assert SemanticDescriptor.from_dict(json.loads(json.dumps(empty.to_dict()))) == empty


@settings(max_examples=150, deadline=None)
@given(arrays(np.int64, st.tuples(st.integers(1, 7), st.integers(1, 9)), elements=st.integers(-1, 3)))
def test_components_match_scipy_ndimage_label(g):
    """Oracle: the same partition as scipy.ndimage.label (4-connectivity) run per category."""
    ours = label_components(g)
    ref = np.full(g.shape, -1)
    offset = 0
    for cat in np.unique(g[g >= 0]):
        lab, n = ndimage.label(g == cat)  # default structure: 4-connectivity
        ref[lab > 0] = lab[lab > 0] - 1 + offset
        offset += n
    assert np.array_equal(ours < 0, ref < 0)
    pairs = set(zip(ours[ours >= 0].tolist(), ref[ref >= 0].tolist(), strict=True))
    assert len(pairs) == len(set(ours[ours >= 0].tolist())) == len(set(ref[ref >= 0].tolist()))
    for c in find_clusters(g, min_size=1):
        assert c.size == len(c.patches) and len({int(g.flat[p]) for p in c.patches}) == 1
