"""Place words through the map API, HTTP and Zenoh: word searches (checked against a plain-Python ranking of the
stored words), word paths, place details, operator pins / hides (token, labels win) and the exports."""

from __future__ import annotations

import io

import networkx as nx
import pytest

from semslam_core.place_words import LISTED_SCORE, listed

from .conftest import AUTH
from .test_api_zenoh import BEARER, Pair


@pytest.fixture(scope="module")
def z(ro_queries):
    pair = Pair(ro_queries)
    yield pair
    pair.close()


def expected(store, words: list[str]) -> list[tuple[int, float]]:
    """The documented search, in plain Python over the stored words: every word must score >= LISTED_SCORE (or be
    pinned: 1), none hidden; rank by the lowest score, then id (labels aside: the generated map's label matches
    no word)."""
    out = []
    for pid, rec in store.place_words_of().items():
        scores, got = rec.scores(), []
        for w in words:
            state = rec.states.get(w)
            got.append(1.0 if state == "pinned" else -1.0 if state == "hidden" else scores.get(w, 0.0))
        if min(got) >= LISTED_SCORE:
            out.append((pid, min(got)))
    return sorted(out, key=lambda t: (-t[1], t[0]))


def common_words(store) -> list[str]:
    counts: dict[str, int] = {}
    for rec in store.place_words_of(min_score=LISTED_SCORE).values():
        for w in rec.scores():
            if rec.scores()[w] >= LISTED_SCORE:
                counts[w] = counts.get(w, 0) + 1
    return sorted(counts, key=lambda w: (-counts[w], w))


def test_word_search_ranks_like_the_stored_scores(client, ro_store, gen):
    words = common_words(ro_store)
    assert len(words) >= 4
    for query in ([words[0]], [words[1]], words[:2], words[1:4]):
        want = expected(ro_store, query)
        body = client.get("/api/v1/places", params={"word": ",".join(query), "limit": 100}).json()
        assert body["total"] == len(want) and len(want) >= 1, query
        assert [(p["id"], p["score"]) for p in body["places"]] == [(pid, pytest.approx(s)) for pid, s in want]
        assert all(set(query) <= set(p["words"]) for p in body["places"])  # a match has all the words listed
    repeated = client.get("/api/v1/places", params=[("word", words[0]), ("word", words[1])]).json()
    assert repeated == client.get("/api/v1/places", params={"word": f"{words[0]},{words[1]}"}).json()
    page = client.get("/api/v1/places", params={"word": words[0], "limit": 1, "offset": 1}).json()
    assert [p["id"] for p in page["places"]] == [pid for pid, _s in expected(ro_store, [words[0]])[1:2]]
    plain = client.get("/api/v1/places").json()["places"]
    assert all(p["score"] is None and p["words"] for p in plain) and plain[0]["description"]


def test_word_search_input(client):
    r = client.get("/api/v1/places", params={"word": "Gray"})
    assert r.status_code == 200  # spelling forgiven: grey
    r = client.get("/api/v1/places", params={"word": "redd"})
    assert r.status_code == 400 and r.json()["message"].startswith("word: unknown word 'redd' (did you mean 'red'")
    r = client.get("/api/v1/places", params={"word": "red", "newest_first": "true"})
    assert r.status_code == 400 and "newest_first and word exclude each other" in r.json()["message"]
    r = client.get("/api/v1/places", params={"word": ",".join(["red"] * 9)})
    assert r.status_code == 400 and "at most 8 words" in r.json()["message"]
    r = client.get("/api/v1/places", params={"word": " , "})
    assert r.status_code == 400 and "give at least one word" in r.json()["message"]


def test_place_detail_words(client, ro_store, gen):
    for pid in gen.places:
        d = client.get(f"/api/v1/places/{pid}").json()
        rec = ro_store.place_words(pid)
        assert d["word_frames"] == rec.frames == gen.frame_places.count(pid)
        want = listed(rec.scores(), rec.states)
        assert [(w["word"], w["state"]) for w in d["word_scores"]] == [(w, st) for w, _s, st in want]
        assert [w["score"] for w in d["word_scores"]] == [pytest.approx(s, abs=1e-4) for _w, s, _st in want]
        assert d["words"] == [w for w, _s, _st in want] and d["description"]
        kinds = {w["word"]: (w["kind"], w["region"]) for w in d["word_scores"]}
        assert all(k in ("colour", "texture", "brightness") for k, _r in kinds.values())


def test_pin_hide_and_labels_win(rw_client, rw_store, gen):
    pid, other = gen.places[2], gen.places[3]
    measured = rw_store.place_words(pid).scores()
    word = next(w for w in ("pink", "purple", "orange", "yellow", "green") if measured.get(w, 0.0) < 0.05)
    r = rw_client.put(f"/api/v1/places/{pid}/words", json={"word": word.upper(), "state": "pinned"}, headers=AUTH)
    assert r.status_code == 200
    d = r.json()
    assert d["words"][0] == word and d["word_scores"][0] == {
        "word": word, "score": pytest.approx(measured.get(word, 0.0), abs=1e-4), "kind": "colour", "region": None,
        "state": "pinned"}
    found = rw_client.get("/api/v1/places", params={"word": word}).json()
    assert [(p["id"], p["score"]) for p in found["places"]] == [(pid, 1.0)]
    top = d["words"][1]  # hide the place's best automatic word
    d = rw_client.put(f"/api/v1/places/{pid}/words", json={"word": top, "state": "hidden"}, headers=AUTH).json()
    assert top not in d["words"] and d["word_scores"][-1]["word"] == top and d["word_scores"][-1]["state"] == "hidden"
    assert pid not in [p["id"] for p in rw_client.get("/api/v1/places", params={"word": top}).json()["places"]]
    # the operator's label wins over a hidden word, and names a place the frames never called so
    rw_client.put(f"/api/v1/places/{pid}/label", json={"label": f"the {top} room"}, headers=AUTH)
    rw_client.put(f"/api/v1/places/{other}/label", json={"label": f"{word}-store"}, headers=AUTH)
    found = rw_client.get("/api/v1/places", params={"word": top}).json()["places"]
    assert found[0]["id"] == pid and found[0]["score"] == 1.0 and found[0]["label"] == f"the {top} room"
    assert {p["id"] for p in rw_client.get("/api/v1/places", params={"word": word}).json()["places"]} == {pid, other}
    d = rw_client.put(f"/api/v1/places/{pid}/words", json={"word": top, "state": "auto"}, headers=AUTH).json()
    assert top in d["words"] and rw_store.place_words(pid).states == {word: "pinned"}


@pytest.mark.parametrize(("body", "status", "message"), [
    ({"word": "red"}, 400, "state: Field required"),
    ({"word": "red", "state": "loved"}, 400, "state: Input should be 'auto', 'pinned' or 'hidden'"),
    ({"word": "kitchen", "state": "pinned"}, 400, "word: unknown word 'kitchen'"),
])
def test_word_update_bad_body(rw_client, gen, body, status, message):
    r = rw_client.put(f"/api/v1/places/{gen.places[1]}/words", json=body, headers=AUTH)
    assert r.status_code == status and r.json()["message"].startswith(message)


def test_word_update_needs_the_token(rw_client, rw_store, gen):
    url = f"/api/v1/places/{gen.places[1]}/words"
    assert rw_client.put(url, json={"word": "red", "state": "pinned"}).status_code == 401
    assert rw_client.put(url, json={"word": "red", "state": "pinned"},
                         headers={"Authorization": "Bearer nope"}).status_code == 401
    assert rw_client.put("/api/v1/places/9999/words", json={"word": "red", "state": "pinned"},
                         headers=AUTH).status_code == 404
    assert rw_store.place_words(gen.places[1]).states == {}


def test_path_to_a_word(client, ro_store, gen):
    word = common_words(ro_store)[0]
    want = expected(ro_store, [word])
    source = gen.places[-1]
    p = client.get("/api/v1/path", params={"source": source, "target_word": word}).json()
    graph = ro_store.graph()
    hops = graph.hops_from(source, kinds=("traversal", "revisit"))
    best = min(want, key=lambda t: (-t[1], hops[t[0]], t[0]))
    assert (p["target"], p["target_score"], p["target_word"]) == (best[0], pytest.approx(best[1]), [word])
    assert p["found"] and p["places"][0] == source and p["places"][-1] == best[0]
    assert p["hops"] == hops[best[0]] == len(p["steps"])
    same = client.get("/api/v1/path", params={"source": source, "target": best[0]}).json()
    assert same["places"] == p["places"]
    # nothing matches: 404; both or neither target: 400
    missing = next(w for w in ("pink", "purple", "orange", "yellow", "green") if not expected(ro_store, [w]))
    r = client.get("/api/v1/path", params={"source": source, "target_word": missing})
    assert r.status_code == 404 and r.json()["message"] == f"no place matches the word(s) {missing}"
    r = client.get("/api/v1/path", params={"source": source, "target": best[0], "target_word": word})
    assert r.status_code == 400 and "exactly one of target" in r.json()["message"]


def test_path_to_a_word_it_cannot_reach(client, ro_store, gen):
    """Over operator links only, a place without one reaches itself alone: it is the target when it matches (0
    hops), else the best match overall is, not found."""
    source = next(pid for pid in gen.places if not ro_store.list_edges(place_id=pid, kind="operator"))
    words = common_words(ro_store)
    hit = next(w for w in words if source in dict(expected(ro_store, [w])))
    miss = next(w for w in words if source not in dict(expected(ro_store, [w])))
    p = client.get("/api/v1/path", params={"source": source, "target_word": hit, "kinds": "operator"}).json()
    assert (p["target"], p["found"], p["hops"], p["places"]) == (source, True, 0, [source])
    p = client.get("/api/v1/path", params={"source": source, "target_word": miss, "kinds": "operator"}).json()
    best = expected(ro_store, [miss])[0]
    assert (p["target"], p["target_score"], p["found"], p["hops"]) == (best[0], pytest.approx(best[1]), False, None)


def test_exports_have_words(client, ro_store, gen):
    nodes = {n["id"]: n for n in client.get("/api/v1/graph").json()["nodes"]}
    for pid in gen.places:
        rec = ro_store.place_words(pid)
        assert nodes[pid]["words"] == [w for w, _s, _st in listed(rec.scores(), rec.states)]
        assert nodes[pid]["description"] == client.get(f"/api/v1/places/{pid}").json()["description"]
    around = client.get("/api/v1/graph", params={"around": gen.places[1], "hops": 0}).json()["nodes"]
    assert [n["words"] for n in around] == [nodes[gen.places[1]]["words"]]
    g = nx.read_graphml(io.BytesIO(client.get("/api/v1/graph.graphml").content))
    assert g.nodes[str(gen.places[0])]["words"] == ", ".join(nodes[gen.places[0]]["words"])
    assert g.nodes[str(gen.places[0])]["description"] == nodes[gen.places[0]]["description"]


def test_zenoh_answers_as_http(z, client, ro_store, gen):
    words = common_words(ro_store)
    sel = f"semslam/v1/map/places?word={words[0]},{words[1]};limit=5"
    assert z.ok(sel) == client.get("/api/v1/places", params={"word": f"{words[0]},{words[1]}", "limit": 5}).json()
    path = f"semslam/v1/map/path?source={gen.places[-1]};target_word={words[0]}"
    assert z.ok(path) == client.get("/api/v1/path", params={"source": gen.places[-1], "target_word": words[0]}).json()
    assert z.err("semslam/v1/map/places?word=redd") == client.get("/api/v1/places", params={"word": "redd"}).json()


def test_zenoh_word_mutation(rw_queries, rw_store, gen):
    pair = Pair(rw_queries)
    try:
        key = f"semslam/v1/map/places/{gen.places[1]}/words"
        assert pair.err(key, payload=b'{"word": "red", "state": "pinned"}')["status"] == 401
        d = pair.ok(key, payload=b'{"word": "red", "state": "pinned"}', attachment=BEARER)
        assert d["words"][0] == "red" and rw_store.place_words(gen.places[1]).states == {"red": "pinned"}
        assert pair.err(key, payload=b'{"word": "red"}', attachment=BEARER)["message"].startswith(
            "state: Field required")
    finally:
        pair.close()
