"""`semslam export`: GraphML and node-link JSON of a stored map."""

from __future__ import annotations

import json

import networkx as nx

from service.cli import main
from storage import open_map_store


def _map(tmp_path) -> tuple[str, list[int]]:
    url = f"sqlite:///{tmp_path / 'map.db'}"
    with open_map_store(url) as store, store.write() as w:
        a = [w.add_place("r1", float(i)) for i in range(4)]
        b = w.add_place("r2", 10.0)
        for x, y in zip(a, a[1:], strict=False):
            w.add_edge(x, y, "traversal", robot_id="r1")
        w.add_edge(a[3], b, "revisit", score=7.2, robot_id="r2")
        w.set_label(a[0], "dock")
    return url, [*a, b]


def test_export_graphml_and_json(tmp_path, capsys):
    url, ids = _map(tmp_path)
    out = tmp_path / "map.graphml"
    assert main(["export", url, "-o", str(out)]) == 0
    g = nx.read_graphml(out, node_type=int, force_multigraph=True)
    assert sorted(g.nodes) == ids and g.number_of_edges() == 4 and g.nodes[ids[0]]["label"] == "dock"
    assert main(["export", url, "--format", "json", "--robot", "r1", "--kinds", "traversal"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert sorted(n["id"] for n in data["nodes"]) == ids[:4] and len(data["edges"]) == 3
    assert main(["export", url, "-o", str(tmp_path / "m.json"), "--since", "2.5"]) == 0
    data = json.loads((tmp_path / "m.json").read_text())
    assert sorted(n["id"] for n in data["nodes"]) == ids[3:] and data["edges"][0]["kind"] == "revisit"


def test_export_errors(tmp_path, capsys):
    assert main(["export", f"sqlite:///{tmp_path / 'none.db'}"]) == 2
    assert "no semslam map" in capsys.readouterr().err
    url, _ = _map(tmp_path)
    assert main(["export", url, "--kinds", "teleport"]) == 2
    assert "unknown edge kind" in capsys.readouterr().err
