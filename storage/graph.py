"""``PlaceGraph``: an in-memory networkx view of the place graph.

A ``networkx.MultiGraph`` (undirected: a robot can drive an edge both ways; multi: two places can be joined by
a traversal and a revisit edge at once). Nodes are place ids with the place's fields as attributes; edges are
keyed by edge id and carry ``src`` / ``dst`` (the direction first recorded), kind, score, robot, times, count.

Loaded from the database on creation; ``refresh()`` applies what transactions committed since the last one
(rows with ``rev`` above the high-water mark, see ``storage.store``), which is exact across processes: two
daemons on one PostgreSQL database see each other's places and edges after a refresh. The store's own view
(``store.graph()``) refreshes after each of the store's commits. Thread-safe: queries take a lock and return
copies or plain lists.
"""

from __future__ import annotations

import io
import json
import threading
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import networkx as nx

from .records import NotFoundError


class PlaceGraph:
    """The place graph in memory. ``PlaceGraph(store)`` loads it; ``store.graph()`` gives the store's shared one."""

    def __init__(self, store, *, follow: bool = False) -> None:
        self._store = store
        self._lock = threading.RLock()
        self._g = nx.MultiGraph()
        self._hw = 0
        self.refresh()
        if follow:
            store.add_commit_listener(lambda _rev: self.refresh())

    # ------------------------------------------------------------------ keeping current
    @property
    def rev(self) -> int:
        """High-water mark: every transaction with ``rev <= this`` is in the view."""
        return self._hw

    def refresh(self) -> int:
        """Apply the changes committed since the last refresh; returns how many places + edges changed."""
        with self._lock:
            places, edges, top = self._store.change_rows(self._hw)
            self._apply(places, edges)
            self._hw = max(self._hw, top)
            return len(places) + len(edges)

    def reload(self) -> None:
        """Drop everything and load the whole graph again."""
        with self._lock:
            self._g = nx.MultiGraph()
            self._hw = 0
            self.refresh()

    def _apply(self, places: list[tuple], edges: list[tuple]) -> None:
        """Rows in ``MapStore.PLACE_COLUMNS`` / ``EDGE_COLUMNS`` order."""
        g = self._g
        if places:
            g.add_nodes_from((r[0], {"first_seen": r[1], "last_seen": r[2], "visit_count": r[3],
                                     "reference_frame_id": r[4], "label": r[5], "note": r[6], "created_by": r[7],
                                     "robots": r[9], "pose_x": r[10], "pose_y": r[11], "pose_z": r[12],
                                     "pose_yaw": r[13]}) for r in places)
        g.add_edges_from((r[1], r[2], r[0], {"id": r[0], "src": r[1], "dst": r[2], "kind": r[3], "score": r[4],
                                             "robot_id": r[5], "created_at": r[6], "updated_at": r[7],
                                             "count": r[8], "note": r[9]})
                         for r in edges if not r[10])
        for r in edges:
            if r[10] and g.has_edge(r[1], r[2], key=r[0]):
                g.remove_edge(r[1], r[2], key=r[0])

    # ------------------------------------------------------------------ queries
    def __contains__(self, place_id: object) -> bool:
        with self._lock:
            return place_id in self._g

    def __len__(self) -> int:
        with self._lock:
            return self._g.number_of_nodes()

    @property
    def number_of_places(self) -> int:
        return len(self)

    @property
    def number_of_edges(self) -> int:
        with self._lock:
            return self._g.number_of_edges()

    def place(self, place_id: int) -> dict[str, Any]:
        with self._lock:
            self._need(place_id)
            return dict(self._g.nodes[place_id])

    def _need(self, place_id: int) -> None:
        if place_id not in self._g:
            raise NotFoundError(f"no place {place_id} in the graph")

    def _view(self, kinds: Iterable[str] | None) -> nx.MultiGraph:
        if kinds is None:
            return self._g
        wanted = set(kinds)
        return nx.subgraph_view(self._g, filter_edge=lambda u, v, k: self._g.edges[u, v, k]["kind"] in wanted)

    def neighbours(self, place_id: int, *, kinds: Iterable[str] | None = None) -> list[int]:
        """Places joined to ``place_id`` by an edge (of one of ``kinds``), sorted."""
        with self._lock:
            self._need(place_id)
            return sorted(self._view(kinds).neighbors(place_id))

    def edges_of(self, place_id: int) -> list[dict[str, Any]]:
        with self._lock:
            self._need(place_id)
            return [dict(d) for _, _, d in self._g.edges(place_id, data=True)]

    def shortest_path(self, src: int, dst: int, *, kinds: Iterable[str] | None = None) -> list[int] | None:
        """Fewest-edges path of place ids from ``src`` to ``dst`` (networkx BFS), None when they are not joined."""
        with self._lock:
            self._need(src)
            self._need(dst)
            try:
                return list(nx.shortest_path(self._view(kinds), src, dst))
            except nx.NetworkXNoPath:
                return None

    def hops_from(self, src: int, *, kinds: Iterable[str] | None = None) -> dict[int, int]:
        """Fewest edges from ``src`` to every place it is joined to (itself 0; networkx BFS)."""
        with self._lock:
            self._need(src)
            return dict(nx.single_source_shortest_path_length(self._view(kinds), src))

    def subgraph(self, *, robot: str | None = None, since: float | None = None, until: float | None = None,
                 kinds: Iterable[str] | None = None) -> nx.MultiGraph:
        """A copy of the places seen by ``robot`` / in [since, until] (same rule as ``MapStore.list_places``)
        and the edges among them."""
        with self._lock:
            nodes = [n for n, d in self._g.nodes(data=True)
                     if (robot is None or robot in d["robots"])
                     and (since is None or d["last_seen"] >= since)
                     and (until is None or d["first_seen"] <= until)]
            return self._view(kinds).subgraph(nodes).copy()

    def ego(self, place_id: int, radius: int = 1, *, kinds: Iterable[str] | None = None) -> nx.MultiGraph:
        """A copy of the places within ``radius`` edges of ``place_id`` and the edges among them."""
        with self._lock:
            self._need(place_id)
            return nx.ego_graph(self._view(kinds), place_id, radius=radius).copy()

    def to_networkx(self) -> nx.MultiGraph:
        with self._lock:
            return self._g.copy()

    # ------------------------------------------------------------------ export
    def _word_attributes(self, g: nx.MultiGraph) -> dict[int, dict[str, Any]]:
        with self._lock:
            whole = g.number_of_nodes() == self._g.number_of_nodes()
        return word_attributes(self._store, None if whole else list(g.nodes))

    def node_link(self, graph: nx.MultiGraph | None = None) -> dict[str, Any]:
        """Node-link JSON (``networkx.node_link_data``, edges under ``"edges"``); robots as a list; each place's
        ``words`` (best first) and ``description`` (``word_attributes``)."""
        g = self.to_networkx() if graph is None else graph
        data = nx.node_link_data(g, edges="edges")
        add_words(data["nodes"], self._word_attributes(g))
        return data

    def write_graphml(self, path: str | Path | io.BufferedIOBase, graph: nx.MultiGraph | None = None) -> None:
        """GraphML (``networkx.write_graphml``): missing values dropped, robots joined with commas, the place's
        words joined with ", " and its description (``word_attributes``)."""
        g = self.to_networkx() if graph is None else graph
        words = self._word_attributes(g)
        out = nx.MultiGraph()
        for n, d in g.nodes(data=True):
            attrs = {k: v for k, v in d.items() if v is not None}
            attrs["robots"] = ",".join(d.get("robots", ()))
            w = words.get(n)
            if w is not None:
                if w["words"]:
                    attrs["words"] = ", ".join(w["words"])
                if w["description"]:
                    attrs["description"] = w["description"]
            out.add_node(n, **attrs)
        for u, v, k, d in g.edges(keys=True, data=True):
            out.add_edge(u, v, key=k, **{a: b for a, b in d.items() if b is not None})
        nx.write_graphml(out, path)

    def graphml(self, graph: nx.MultiGraph | None = None) -> str:
        buf = io.BytesIO()
        self.write_graphml(buf, graph)
        return buf.getvalue().decode("utf-8")

    def node_link_json(self, graph: nx.MultiGraph | None = None) -> str:
        return json.dumps(self.node_link(graph))


def word_attributes(store, place_ids: Iterable[int] | None = None) -> dict[int, dict[str, Any]]:
    """Per place (None: every place) that has words: ``words``, its listed words best first, and
    ``description``, their layout phrase (``semslam_core.place_words.listed`` / ``describe``), from one read."""
    from semslam_core.place_words import LISTED_SCORE, describe, listed  # (OpenCV: only when exporting)

    out: dict[int, dict[str, Any]] = {}
    for pid, rec in store.place_words_of(place_ids, min_score=LISTED_SCORE).items():
        scores = rec.scores()
        hidden = [w for w, st in rec.states.items() if st == "hidden"]
        out[pid] = {"words": [w for w, _s, _st in listed(scores, rec.states)], "description": describe(scores, hidden)}
    return out


def add_words(nodes: list[dict[str, Any]], words: dict[int, dict[str, Any]]) -> None:
    """Node-link nodes in place: robots as a list, ``words`` (a list, empty without) and ``description``."""
    for n in nodes:
        n["robots"] = list(n.get("robots", ()))
        w = words.get(n["id"], {})
        n["words"] = list(w.get("words", ()))
        n["description"] = w.get("description")
