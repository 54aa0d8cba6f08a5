"""The networkx view: queries, incremental updates, refresh across stores, export."""

from __future__ import annotations

import json

import networkx as nx
import pytest

from storage import NotFoundError, PlaceGraph, open_map_store


def _chain(store, robot, n, t0=0.0):
    with store.write() as w:
        ids = [w.add_place(robot, t0 + i) for i in range(n)]
        for a, b in zip(ids, ids[1:], strict=False):
            w.add_edge(a, b, "traversal", score=6.0, robot_id=robot, stamp=t0)
    return ids


def test_queries(store):
    a = _chain(store, "r1", 5)
    b = _chain(store, "r2", 3, t0=100.0)
    g = store.graph()
    assert len(g) == 8 and g.number_of_edges == 6
    assert g.neighbours(a[2]) == [a[1], a[3]]
    assert g.shortest_path(a[0], b[2]) is None
    with store.write() as w:
        w.add_edge(a[4], b[0], "revisit", score=7.5, robot_id="r1")
    # the store's own view follows its commits without a refresh
    assert g.shortest_path(a[0], b[2]) == a + b
    assert g.shortest_path(a[0], b[2], kinds=["traversal"]) is None
    assert g.neighbours(a[4], kinds=["revisit"]) == [b[0]]
    oracle = nx.Graph(g.to_networkx())
    assert len(g.shortest_path(a[0], b[2])) - 1 == nx.shortest_path_length(oracle, a[0], b[2])
    sub = g.subgraph(robot="r2")
    assert sorted(sub.nodes) == b and sub.number_of_edges() == 2
    assert sorted(g.subgraph(since=3.0, until=100.5).nodes) == [a[3], a[4], b[0]]
    assert sorted(g.ego(a[2], 1).nodes) == a[1:4]
    assert sorted(g.ego(a[4], 2).nodes) == [a[2], a[3], a[4], b[0], b[1]]
    with pytest.raises(NotFoundError):
        g.neighbours(10**9)


def test_labels_removals_and_attrs_follow(store):
    a = _chain(store, "r1", 3)
    g = store.graph()
    store.set_label(a[1], "lab")
    assert g.place(a[1])["label"] == "lab"
    op = store.add_operator_edge(a[0], a[2])
    assert g.neighbours(a[0]) == [a[1], a[2]]
    store.remove_edge(op)
    assert g.neighbours(a[0]) == [a[1]]
    with store.write() as w:
        w.touch_place(a[0], 50.0, robot_id="r9", visit=True)
    d = g.place(a[0])
    assert (d["visit_count"], d["last_seen"], d["robots"]) == (2, 50.0, ("r1", "r9"))


def test_refresh_sees_other_stores_writes(db_url):
    s1, s2 = open_map_store(db_url), open_map_store(db_url)
    try:
        a = _chain(s1, "r1", 3)
        g2 = PlaceGraph(s2)
        assert len(g2) == 3
        b = _chain(s2, "r2", 2)
        with s1.write() as w:
            w.add_edge(a[2], b[0], "revisit", score=7.0, robot_id="r1")
        g1 = s1.graph()
        assert len(g1) == 5  # loaded after s2's writes
        store_b_new = _chain(s2, "r2", 1, t0=9.0)
        assert store_b_new[0] not in g1
        assert g1.refresh() >= 1 and store_b_new[0] in g1
        assert g2.refresh() >= 1
        assert g2.shortest_path(a[0], b[1]) == [a[0], a[1], a[2], b[0], b[1]]
        assert g2.refresh() == 0
        g2.reload()
        assert len(g2) == 6 and g2.rev == s1.current_rev()
    finally:
        s1.close()
        s2.close()


def test_export_graphml_and_node_link(store, tmp_path):
    a = _chain(store, "r1", 4)
    store.set_label(a[0], "dock")
    g = store.graph()
    path = tmp_path / "map.graphml"
    g.write_graphml(path)
    back = nx.read_graphml(path, node_type=int, edge_key_type=int, force_multigraph=True)
    assert sorted(back.nodes) == a and back.number_of_edges() == 3
    assert back.nodes[a[0]]["label"] == "dock" and back.nodes[a[1]]["robots"] == "r1"
    data = json.loads(g.node_link_json())
    again = nx.node_link_graph(data, edges="edges")
    assert sorted(again.nodes) == a and again.number_of_edges() == 3
    assert data["nodes"][0]["robots"] == ["r1"]
    assert "<graphml" in g.graphml(g.subgraph(robot="r1"))
