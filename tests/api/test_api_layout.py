"""The viewer's server-side layout (PivotMDS) checked against networkx: drawn distances follow the hop distances
networkx computes, components do not overlap, output is deterministic and inside [0, 1]^2."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest
from scipy.stats import spearmanr

from api.layout import MARGIN, layout, layout_with_spacing, resolve_collisions

from .mapgen import loop_tour


@pytest.mark.parametrize("n", [5, 60, 400])
def test_distances_follow_graph_distances(n):
    g = loop_tour(n, loops=n // 40)
    pos = layout(g)
    hops = dict(nx.all_pairs_shortest_path_length(g))
    nodes = list(g.nodes)
    rng = np.random.default_rng(0)
    pairs = rng.integers(0, len(nodes), size=(min(3000, n * n), 2))
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    d_graph = [hops[nodes[a]][nodes[b]] for a, b in pairs]
    d_draw = [np.hypot(*np.subtract(pos[nodes[a]], pos[nodes[b]])) for a, b in pairs]
    assert spearmanr(d_graph, d_draw).statistic > 0.8


def test_bounds_determinism_and_components():
    g = loop_tour(50, 2)
    nx.add_path(g, range(100, 130))
    g.add_node(500)
    pos = layout(g)
    assert set(pos) == set(g.nodes)
    xy = np.array(list(pos.values()))
    assert xy.min() >= MARGIN - 1e-9 and xy.max() <= 1 - MARGIN + 1e-9
    assert layout(g) == pos
    # bounding boxes of the components do not overlap
    boxes = []
    for comp in nx.connected_components(g):
        pts = np.array([pos[v] for v in comp])
        boxes.append((pts.min(axis=0), pts.max(axis=0)))
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            (a0, a1), (b0, b1) = boxes[i], boxes[j]
            assert (a1 < b0).any() or (b1 < a0).any()


def test_degenerate_graphs():
    assert layout(nx.MultiGraph()) == {}
    one = nx.MultiGraph()
    one.add_node(3)
    assert set(layout(one)) == {3}
    two = nx.MultiGraph([(1, 2), (1, 2)])
    p = layout(two)
    assert p[1] != p[2]


def _min_gap(pos: dict) -> float:
    from scipy.spatial import cKDTree

    xy = np.array(list(pos.values()))
    return float(cKDTree(xy).query(xy, k=2)[0][:, 1].min())


@pytest.mark.parametrize("graph", [
    nx.star_graph(200),  # MDS puts every leaf on one spot
    nx.MultiGraph([(1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (6, 7), (7, 8), (8, 3), (6, 4), (2, 9), (9, 10)]),
    loop_tour(1500, 40),
    nx.disjoint_union_all([nx.path_graph(30), nx.star_graph(40), nx.complete_graph(12), nx.empty_graph(5)]),
], ids=["star", "demo-like", "tour-1500", "components"])
def test_no_two_places_closer_than_the_spacing(graph):
    """Collision resolution after MDS: every pair of nodes at least the returned spacing apart, inside the unit
    square, the spacing large enough to draw a node (>= 0.15 of the mean spacing of a grid of all nodes)."""
    pos, spacing = layout_with_spacing(graph)
    assert _min_gap(pos) >= spacing > 0.15 * (1 - 2 * MARGIN) / np.sqrt(graph.number_of_nodes())
    xy = np.array(list(pos.values()))
    assert xy.min() >= MARGIN - 1e-9 and xy.max() <= 1 - MARGIN + 1e-9


def test_resolve_collisions_oracle():
    """Against a brute-force pairwise check: stacked and crowded points end at least d apart, within their box,
    and points that were already apart do not move."""
    rng = np.random.default_rng(1)
    xy = np.vstack([np.full((50, 2), 0.5), rng.uniform(0.4, 0.6, (150, 2)), [[0.05, 0.05], [0.95, 0.95]]])
    lo, hi = np.zeros_like(xy), np.ones_like(xy)
    out = resolve_collisions(xy, 0.03, lo, hi)
    d = np.hypot(*(out[:, None] - out[None]).transpose(2, 0, 1))
    assert d[np.triu_indices(len(out), 1)].min() >= 0.03 * 0.999
    assert out.min() >= 0 and out.max() <= 1
    np.testing.assert_allclose(out[-2:], xy[-2:])
