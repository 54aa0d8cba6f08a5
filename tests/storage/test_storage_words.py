"""Place words in the map (storage.words): per-frame increments (exact under two concurrent writers), operator
pins / hides, word searches (ranking, fuzzy AND, labels win), reads of many places and the graph exports."""

from __future__ import annotations

import threading

import networkx as nx
import pytest

from storage import PlaceGraph, PlaceWordsRecord, StorageError, open_map_store


def _places(store, n: int, robot: str = "r1") -> list[int]:
    with store.write() as w:
        return [w.add_place(robot, float(i)) for i in range(n)]


def test_frames_add_up_to_means(store):
    [a, b] = _places(store, 2)
    assert store.place_words(a) == PlaceWordsRecord(a, 0, {}, {})
    with store.write() as w:
        w.add_place_words(a, {"red": 1.0, "grey floor": 0.5, "blue": 0.0})
    with store.write() as w:
        w.add_place_words(a, {"red": 0.5, "striped": 0.25})
        w.add_place_words(b, {"blue": 1.0})
    rec = store.place_words(a)
    assert (rec.frames, rec.totals, rec.states) == (2, {"red": 1.5, "grey floor": 0.5, "striped": 0.25}, {})
    assert rec.scores() == {"red": 0.75, "grey floor": 0.25, "striped": 0.125}
    assert store.place_words(b).scores() == {"blue": 1.0}
    assert store.get_place(a).rev == store.current_rev() == 3  # the place row changed with its words


@pytest.mark.parametrize("bad", [{"red": 1.5}, {"red": -0.1}, {"red": float("nan")}, {"": 0.5}, {"x" * 65: 0.5}])
def test_bad_scores_abort_the_block(store, bad):
    [a] = _places(store, 1)
    with pytest.raises(ValueError), store.write() as w:
        w.touch_place(a, 5.0)
        w.add_place_words(a, bad)
    assert store.place_words(a).frames == 0 and store.get_place(a).last_seen == 0.0


def test_two_writers_lose_no_frame(db_url, tmp_path):
    """Two stores (as two daemons) adding to the same place at once: the database adds, nothing is lost."""
    first = open_map_store(db_url)
    [a] = _places(first, 1)
    second = open_map_store(db_url)
    errors: list[BaseException] = []

    def run(store, word: str) -> None:
        try:
            for _ in range(40):
                with store.write() as w:
                    w.add_place_words(a, {"red": 0.5, word: 1.0})
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(s, word)) for s, word in ((first, "blue"), (second, "green"))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    try:
        assert not errors, errors
        rec = first.place_words(a)
        assert rec.frames == 80 and rec.totals == {"red": 40.0, "blue": 40.0, "green": 40.0}
    finally:
        first.close()
        second.close()


def test_pins_and_hides(store):
    [a] = _places(store, 1)
    store.set_word_state(a, "blue", "pinned")  # a word the frames never gave
    with store.write() as w:
        w.add_place_words(a, {"red": 0.8, "blue": 0.2})
    store.set_word_state(a, "red", "hidden")
    with store.write() as w:
        w.add_place_words(a, {"red": 0.4})  # increments keep the operator's state
    rec = store.place_words(a)
    assert rec.states == {"blue": "pinned", "red": "hidden"} and rec.totals == pytest.approx({"red": 1.2, "blue": 0.2})
    store.set_word_state(a, "red", None)
    store.set_word_state(a, "green", "pinned")
    store.set_word_state(a, "green", None)  # no frame score: the row goes
    assert store.place_words(a).states == {"blue": "pinned"} and "green" not in store.place_words(a).totals
    with pytest.raises(ValueError, match="word state"):
        store.set_word_state(a, "red", "loved")
    with pytest.raises(StorageError, match="no place"):
        store.set_word_state(999, "red", "pinned")


def _search(store, words, **kw):
    return store.search_places_by_words(words, min_score=kw.pop("min_score", 0.2), **kw)


def test_search_ranks_by_score_and_needs_every_word(store):
    ids = _places(store, 5)
    frames = {ids[0]: {"red": 0.9, "striped": 0.3}, ids[1]: {"red": 0.5, "striped": 0.8},
              ids[2]: {"red": 0.19, "striped": 0.9}, ids[3]: {"blue": 1.0}}
    with store.write() as w:
        for pid, scores in frames.items():
            w.add_place_words(pid, scores)
    assert _search(store, ["red"]) == ([(ids[0], 0.9), (ids[1], 0.5)], 2)  # 0.19 is below min_score
    assert _search(store, ["red"], min_score=0.1)[1] == 3
    # fuzzy AND: the weakest word of each place decides its rank
    assert _search(store, ["red", "striped"]) == ([(ids[1], 0.5), (ids[0], 0.3)], 2)
    assert _search(store, ["red", "blue"]) == ([], 0)
    assert _search(store, ["red"], limit=1, offset=1) == ([(ids[1], 0.5)], 2)
    assert _search(store, ["red", "red"]) == _search(store, ["red"])
    store.set_word_state(ids[0], "red", "hidden")
    store.set_word_state(ids[3], "red", "pinned")
    assert _search(store, ["red"]) == ([(ids[3], 1.0), (ids[1], 0.5)], 2)
    assert _search(store, ["red"], since=2.0) == ([(ids[3], 1.0)], 1)  # the list_places filters apply
    with pytest.raises(ValueError):
        _search(store, [])


def test_labels_win(store):
    ids = _places(store, 4)
    with store.write() as w:
        w.add_place_words(ids[0], {"red": 0.6})
        w.add_place_words(ids[1], {"red": 0.3})
        w.set_label(ids[1], "Red-Room (north)")
        w.set_label(ids[2], "reddish corner")  # not the word "red"
        w.set_label(ids[3], "the grey floor lab")
    store.set_word_state(ids[1], "red", "hidden")  # hidden, but the operator's label says red
    assert _search(store, ["red"]) == ([(ids[1], 1.0), (ids[0], 0.6)], 2)
    assert _search(store, ["grey floor"]) == ([(ids[3], 1.0)], 1)


def test_words_of_many_places(store):
    ids = _places(store, 3)
    with store.write() as w:
        w.add_place_words(ids[0], {"red": 0.9, "blue": 0.1})
        w.add_place_words(ids[1], {"blue": 0.05})
    store.set_word_state(ids[1], "green", "pinned")
    every = store.place_words_of()
    assert set(every) == {ids[0], ids[1]} and every[ids[0]].totals == {"red": 0.9, "blue": 0.1}
    listed = store.place_words_of([ids[1], ids[0], ids[2]], min_score=0.2)
    assert listed[ids[0]].totals == {"red": 0.9} and listed[ids[1]].states == {"green": "pinned"}
    assert store.get_places([ids[2], 999, ids[0]]) == [store.get_place(ids[2]), store.get_place(ids[0])]


def test_exports_carry_words_and_description(store):
    a, b = _places(store, 2)
    with store.write() as w:
        w.add_edge(a, b, "traversal")
        w.add_place_words(a, {"red": 0.8, "red ceiling": 0.9, "red walls": 0.9, "grey floor": 0.7, "blue": 0.1})
    graph = PlaceGraph(store)
    nodes = {n["id"]: n for n in graph.node_link()["nodes"]}
    assert nodes[a]["words"] == ["red ceiling", "red walls", "red", "grey floor"]
    assert nodes[a]["description"] == "red above, grey floor"
    assert nodes[b]["words"] == [] and nodes[b]["description"] is None
    sub = graph.subgraph(since=1.0)  # only b
    assert [n["words"] for n in graph.node_link(sub)["nodes"]] == [[]]
    g = nx.parse_graphml(graph.graphml())
    assert g.nodes[str(a)]["words"] == "red ceiling, red walls, red, grey floor"
    assert g.nodes[str(a)]["description"] == "red above, grey floor" and "words" not in g.nodes[str(b)]
