"""Every HTTP route against the generated map, including bad input with the exact status and error body."""

from __future__ import annotations

import io
import re
import time

import cv2
import httpx
import networkx as nx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from api.http_transport import HttpServer, create_app
from api.query import MapQueries

from .conftest import AUTH, TOKEN, Settings

PLACES = " (accepted parameters: robot, label, since, until, word, limit, offset, newest_first)"
GRAPH = " (accepted parameters: robot, since, until, around, hops, kinds, layout)"
PATH = " (accepted parameters: source, target, target_word, kinds)"
LOOKUP = " (accepted parameters: frame_id, k)"


def err(status: int, error: str, message: str) -> dict:
    return {"api_version": "v1", "status": status, "error": error, "message": message}


# ----------------------------------------------------------------------------------------------- reads
def test_info(client, gen, ro_store):
    r = client.get("/api/v1/info")
    assert r.status_code == 200
    body = r.json()
    categories = len(ro_store.load_art_state()["counts"])
    assert categories > 0
    assert body == {"api_version": "v1", "places": len(gen.places), "frames": len(gen.frames),
                    "edges": sum(len(v) for v in gen.edges.values()), "robots": 1, "art_categories": categories,
                    "core_profile": None, "mutations_enabled": True, "lookup_available": False,
                    "max_lookup_image_bytes": 200_000, "max_body_bytes": 65536,
                    "errors": body["errors"], "pending": {"query": 1, "lookup": 0},  # itself
                    "daemon": None}  # no mapper here: no daemon's own counts


def test_places_list_and_filters(client, gen):
    r = client.get("/api/v1/places")
    assert r.status_code == 200
    body = r.json()
    assert body["total"] == len(gen.places) and [p["id"] for p in body["places"]] == gen.places
    first = body["places"][0]
    assert first["label"] == "kitchen" and first["note"] == "start of the tour" and first["robots"] == ["r1"]
    assert first["visits"] == 1 and first["reference_frame_id"] == gen.frames[0]
    assert first["first_seen"] == 1_700_000_000.0

    page = client.get("/api/v1/places", params={"limit": 3, "offset": 2}).json()
    assert page["total"] == len(gen.places) and [p["id"] for p in page["places"]] == gen.places[2:5]
    assert client.get("/api/v1/places", params={"label": "kitchen"}).json()["total"] == 1
    assert client.get("/api/v1/places", params={"robot": "nobody"}).json() == {
        "api_version": "v1", "total": 0, "offset": 0, "limit": 100, "places": []}
    # seen in [since, until]: the first place ends at +1.5 s
    early = client.get("/api/v1/places", params={"until": 1_700_000_001.0}).json()
    assert [p["id"] for p in early["places"]] == [gen.places[0]]
    late = client.get("/api/v1/places", params={"since": 1_700_000_000.0 + 11.0}).json()
    assert gen.places[0] not in [p["id"] for p in late["places"]] and late["total"] >= 1
    newest = client.get("/api/v1/places", params={"newest_first": "true", "limit": 1}).json()
    assert newest["places"][0]["id"] == gen.places[-1]


@pytest.mark.parametrize(("params", "message"), [
    ({"limit": "abc"}, "limit: Input should be a valid integer, unable to parse string as an integer (got 'abc')"
     + PLACES),
    ({"limit": "0"}, "limit: Input should be greater than or equal to 1 (got '0')" + PLACES),
    ({"limt": "3"}, "unknown parameter 'limt'" + PLACES),
    ({"since": "yesterday"}, "since: Input should be a valid number, unable to parse string as a number "
                             "(got 'yesterday')" + PLACES),
    ({"since": "nan"}, "since: Input should be a finite number (got 'nan')" + PLACES),
    ({"offset": str(2**63)}, "offset: Input should be less than or equal to 9007199254740992 "
                             "(got '9223372036854775808')" + PLACES),
    ({"since": "10", "until": "5"}, "since (10.0) is after until (5.0)"),
])
def test_places_bad_parameters(client, params, message):
    r = client.get("/api/v1/places", params=params)
    assert r.status_code == 400
    assert r.json() == err(400, "bad_request", message)


def test_place_detail(client, gen):
    pid = gen.places[0]
    r = client.get(f"/api/v1/places/{pid}")
    assert r.status_code == 200
    d = r.json()
    assert d["id"] == pid and d["label"] == "kitchen" and d["has_thumbnail"] is True
    assert d["frames"] == gen.frame_places.count(pid)
    assert [f["id"] for f in d["recent_frames"]] == sorted(
        (f for f, p in zip(gen.frames, gen.frame_places, strict=True) if p == pid), reverse=True)
    nbrs = {(n["place_id"], n["kind"]) for n in d["neighbours"]}
    assert nbrs == {(gen.places[1], "traversal"), (gen.places[-1], "revisit")}
    revisit = next(n for n in d["neighbours"] if n["kind"] == "revisit")
    assert revisit["score"] == 7.5 and revisit["edge_id"] == gen.edges["revisit"][0]


def test_place_unknown_and_malformed(client):
    assert client.get("/api/v1/places/9999").json() == err(404, "not_found", "no place 9999")
    assert client.get("/api/v1/places/9999").status_code == 404
    r = client.get("/api/v1/places/abc")
    assert r.status_code == 400
    assert r.json() == err(400, "bad_request", "place_id: Input should be a valid integer, unable to parse string "
                                               "as an integer (got 'abc')")
    r = client.get("/api/v1/places/0")
    assert r.status_code == 400
    assert r.json() == err(400, "bad_request", "place_id: Input should be greater than or equal to 1 (got '0')")
    r = client.get("/api/v1/nothing")
    assert r.status_code == 404
    assert r.json() == err(404, "not_found", "no such route: GET /api/v1/nothing (see /docs)")


def _png_shape(data: bytes) -> tuple[int, ...]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None
    return img.shape


def test_thumbnail_and_reconstruction(client, gen):
    pid = gen.places[2]
    r = client.get(f"/api/v1/places/{pid}/thumbnail.png")
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    assert _png_shape(r.content) == (120, 160, 3)
    r = client.get(f"/api/v1/places/{pid}/reconstruction.png")
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    recon = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
    assert recon.shape == (480, 640, 3)  # 5 x 8 patches of 96 x 80 (thesis 3.4)
    # built from real patches: similar to the reference frame, far from a uniform grey picture
    ref = gen.images[gen.frames.index(client.get(f"/api/v1/places/{pid}").json()["reference_frame_id"])]
    d_ref = np.abs(recon.astype(float) - ref).mean()
    d_grey = np.abs(recon.astype(float) - 128).mean()
    assert recon.std() > 20 and d_ref < d_grey
    for route in ("thumbnail.png", "reconstruction.png"):
        r = client.get(f"/api/v1/places/777/{route}")
        assert r.status_code == 404 and r.json() == err(404, "not_found", "no place 777")


def test_graph_node_link(client, gen):
    r = client.get("/api/v1/graph", params={"layout": "true"})
    assert r.status_code == 200
    data = r.json()
    g = nx.node_link_graph(data, edges="edges")
    assert sorted(g.nodes) == gen.places and g.number_of_edges() == sum(len(v) for v in gen.edges.values())
    kinds = sorted(d["kind"] for _, _, d in g.edges(data=True))
    assert kinds == sorted(["traversal"] * len(gen.edges["traversal"]) + ["revisit", "operator"])
    assert all(0.0 <= n["x"] <= 1.0 and 0.0 <= n["y"] <= 1.0 for n in data["nodes"])
    spacing = data["graph"].pop("layout")["min_distance"]
    assert data["graph"] == {"api_version": "v1", "filters": {}, "places": len(gen.places),
                             "edges": g.number_of_edges()}
    xy = [(n["x"], n["y"]) for n in data["nodes"]]  # no two places closer than the layout's spacing
    assert spacing > 0 and min(((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2) ** 0.5
                               for i, a in enumerate(xy) for b in xy[i + 1:]) >= spacing
    # the same map gives the same layout
    assert client.get("/api/v1/graph", params={"layout": "true"}).json()["nodes"] == data["nodes"]
    # no layout asked: no x / y
    assert "x" not in client.get("/api/v1/graph").json()["nodes"][0]


def test_graph_subgraphs(client, gen):
    around = client.get("/api/v1/graph", params={"around": gen.places[0], "hops": 1}).json()
    assert sorted(n["id"] for n in around["nodes"]) == sorted([gen.places[0], gen.places[1], gen.places[-1]])
    assert around["graph"]["filters"] == {"around": gen.places[0], "hops": 1}
    kinds = client.get("/api/v1/graph", params={"kinds": "revisit,operator"}).json()
    assert sorted(e["kind"] for e in kinds["edges"]) == ["operator", "revisit"]
    assert len(kinds["nodes"]) == len(gen.places)
    assert client.get("/api/v1/graph", params={"robot": "nobody"}).json()["nodes"] == []
    window = client.get("/api/v1/graph", params={"until": 1_700_000_001.0}).json()
    assert [n["id"] for n in window["nodes"]] == [gen.places[0]]


@pytest.mark.parametrize(("params", "status", "error", "message"), [
    ({"around": 4242}, 404, "not_found", "no place 4242"),
    ({"kinds": "teleport"}, 400, "bad_request", "kinds: unknown edge kind(s) teleport (known: traversal, revisit, "
                                                "operator)"),
    ({"hops": "-1"}, 400, "bad_request", "hops: Input should be greater than or equal to 0 (got '-1')" + GRAPH),
    ({"layout": "maybe"}, 400, "bad_request", "layout: Input should be a valid boolean, unable to interpret input "
                                              "(got 'maybe')" + GRAPH),
    ({"around": "0"}, 400, "bad_request", "around: Input should be greater than or equal to 1 (got '0')" + GRAPH),
    ({"until": "-inf"}, 400, "bad_request", "until: Input should be a finite number (got '-inf')" + GRAPH),
])
def test_graph_bad_input(client, params, status, error, message):
    r = client.get("/api/v1/graph", params=params)
    assert r.status_code == status and r.json() == err(status, error, message)


def test_exports(client, gen):
    r = client.get("/api/v1/graph.graphml")
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/graphml+xml")
    assert 'filename="semslam-map.graphml"' in r.headers["content-disposition"]
    g = nx.read_graphml(io.BytesIO(r.content))
    assert g.number_of_nodes() == len(gen.places) and g.number_of_edges() == sum(len(v) for v in gen.edges.values())
    assert g.nodes[str(gen.places[0])]["label"] == "kitchen"
    r = client.get("/api/v1/graph.json", params={"around": gen.places[0], "hops": 1})
    assert r.status_code == 200 and 'filename="semslam-map.json"' in r.headers["content-disposition"]
    h = nx.node_link_graph(r.json(), edges="edges")
    assert h.number_of_nodes() == 3
    r = client.get("/api/v1/graph.graphml", params={"kinds": "bogus"})
    assert r.status_code == 400 and r.json()["error"] == "bad_request"


def test_path(client, gen):
    a, b = gen.places[0], gen.places[-2]
    r = client.get("/api/v1/path", params={"source": a, "target": b})
    assert r.status_code == 200
    p = r.json()
    # the revisit edge (last -> first) is the short way round
    assert p["found"] and p["places"] == [a, gen.places[-1], b] and p["hops"] == 2
    assert [s["kind"] for s in p["steps"]] == ["revisit", "traversal"]
    assert p["kinds"] == ["traversal", "revisit"]
    only_traversal = client.get("/api/v1/path", params={"source": a, "target": b, "kinds": "traversal"}).json()
    assert only_traversal["places"] == gen.places[: len(gen.places) - 1]
    # the operator link (places[1] - places[3]) is walked only when asked
    with_op = client.get("/api/v1/path", params={"source": gen.places[1], "target": gen.places[3],
                                                 "kinds": "operator"}).json()
    assert with_op["hops"] == 1 and with_op["steps"][0]["edge_id"] == gen.edges["operator"][0]
    none = client.get("/api/v1/path", params={"source": a, "target": gen.places[2], "kinds": "operator"}).json()
    assert none == {"api_version": "v1", "source": a, "target": gen.places[2], "found": False, "hops": None,
                    "places": [], "steps": [], "kinds": ["operator"], "target_word": None, "target_score": None}


@pytest.mark.parametrize(("params", "status", "error", "message"), [
    ({"source": 1}, 400, "bad_request", "give exactly one of target (a place id) and target_word" + PATH),
    ({"source": "x", "target": 2}, 400, "bad_request", "source: Input should be a valid integer, unable to parse "
                                                       "string as an integer (got 'x')" + PATH),
    ({"source": 1, "target": 2**63}, 400, "bad_request", "target: Input should be less than or equal to "
                                                         "9007199254740992 (got '9223372036854775808')" + PATH),
    ({"source": 1, "target": 5000}, 404, "not_found", "no place 5000"),
])
def test_path_bad_input(client, params, status, error, message):
    r = client.get("/api/v1/path", params=params)
    assert r.status_code == status and r.json() == err(status, error, message)


# ----------------------------------------------------------------------------------------------- lookup input
def _jpeg(img: np.ndarray) -> bytes:
    return cv2.imencode(".jpg", img)[1].tobytes()


def test_lookup_refuses_bad_images(client, gen):
    small = cv2.resize(gen.images[0], (320, 240))
    jpeg = _jpeg(small)
    cases = [
        (b"", 400, "bad_request", "a lookup needs an image body (JPEG, PNG or WebP) or a frame_id parameter"),
        (b"\x00" * 300_000, 413, "payload_too_large", "the lookup image is 300000 bytes; the limit is 200000 bytes"),
        (b"GIF89a" + b"\x00" * 100, 415, "unsupported_media_type",
         "the lookup image must be JPEG, PNG or WebP; the body starts with 0x4749463839610000"),
        (b"\xff\xd8\xff\xe0" + b"\x13" * 500, 400, "invalid_image",
         "the lookup image is not a valid JPEG: JPEG has no EOI marker (truncated?)"),
        (b"\x89PNG\r\n\x1a\n" + b"\x00" * 50, 400, "invalid_image",
         "the lookup image is not a valid PNG: PNG signature / IHDR missing"),
    ]
    for body, status, error, message in cases:
        r = client.post("/api/v1/lookup", content=body, headers={"Content-Type": "image/jpeg"})
        assert (r.status_code, r.json()) == (status, err(status, error, message)), body[:10]
    # a PNG whose header declares too many pixels is refused before decoding
    big = cv2.imencode(".png", np.zeros((1000, 1400), np.uint8))[1].tobytes()
    r = client.post("/api/v1/lookup", content=big)
    assert r.status_code == 413
    assert r.json() == err(413, "payload_too_large",
                           "the lookup image is 1400x1000 pixels; the limit is 1228800 pixels")
    r = client.post("/api/v1/lookup", content=jpeg, params={"frame_id": gen.frames[0]})
    assert r.json() == err(400, "bad_request", "give either an image body or frame_id, not both")
    r = client.post("/api/v1/lookup", content=jpeg, params={"k": 0})
    assert r.json() == err(400, "bad_request", "k: Input should be greater than or equal to 1 (got '0')" + LOOKUP)
    # a valid image without a mapper (HTTP-only process): 503 saying why
    r = client.post("/api/v1/lookup", content=jpeg)
    assert r.status_code == 503
    assert r.json() == err(503, "unavailable", "loop-closure lookup needs the mapper: it is served by the daemon "
                                               "(semslam serve)")
    r = client.get("/api/v1/lookup", params={"frame_id": 99999})
    assert r.status_code == 404 and r.json() == err(404, "not_found", "no frame 99999")
    r = client.get("/api/v1/lookup")
    assert r.status_code == 400


# ----------------------------------------------------------------------------------------------- mutations
def test_mutations_need_the_token(rw_client, rw_store, gen):
    pid = gen.places[2]
    missing = err(401, "unauthorized", "this mutation needs a bearer token (Authorization: Bearer <token>)")
    wrong = err(401, "unauthorized", "invalid bearer token")
    calls = [
        ("put", f"/api/v1/places/{pid}/label", {"label": "x"}),
        ("put", f"/api/v1/places/{pid}/note", {"note": "x"}),
        ("post", "/api/v1/links", {"source": gen.places[0], "target": gen.places[4]}),
        ("delete", f"/api/v1/links/{gen.edges['operator'][0]}", None),
    ]
    for method, url, body in calls:
        kw = {"json": body} if body is not None else {}
        r = getattr(rw_client, method)(url, **kw)
        assert (r.status_code, r.json()) == (401, missing), url
        r = getattr(rw_client, method)(url, headers={"Authorization": "Bearer nope"}, **kw)
        assert (r.status_code, r.json()) == (401, wrong), url
        r = getattr(rw_client, method)(url, headers={"Authorization": f"Basic {TOKEN}"}, **kw)
        assert r.status_code == 401, url
    # the token is checked before the body: a bad body without a token is still 401
    r = rw_client.put(f"/api/v1/places/{pid}/label", json={"nope": 1})
    assert r.status_code == 401
    assert rw_store.get_place(pid).label is None
    assert len(rw_store.list_edges(kind="operator")) == 1


def test_errors_are_counted(rw_queries, gen):
    c = TestClient(create_app(rw_queries))
    c.get("/api/v1/places/4444")
    c.get("/api/v1/places/4445")
    c.get("/api/v1/places?limit=x")
    c.put(f"/api/v1/places/{gen.places[0]}/label", json={"label": "x"})
    assert c.get("/api/v1/info").json()["errors"] == {"bad_request": 1, "not_found": 2, "unauthorized": 1}


def test_mutations_refused_when_no_token_configured(rw_store, gen):
    c = TestClient(create_app(MapQueries(rw_store, None, Settings(api_token=None)), None))
    r = c.put(f"/api/v1/places/{gen.places[1]}/label", json={"label": "x"}, headers=AUTH)
    assert r.status_code == 403
    assert r.json() == err(403, "mutations_disabled", "mutations are disabled: no api token is configured "
                                                      "(set http.api_token or SEMSLAM_HTTP__API_TOKEN)")
    assert c.get("/api/v1/info").json()["mutations_enabled"] is False


def test_label_and_note(rw_client, rw_store, gen):
    pid = gen.places[3]
    r = rw_client.put(f"/api/v1/places/{pid}/label", json={"label": "  loading dock "}, headers=AUTH)
    assert r.status_code == 200 and r.json()["label"] == "loading dock"
    assert rw_store.get_place(pid).label == "loading dock"
    assert rw_client.get("/api/v1/places", params={"label": "loading dock"}).json()["places"][0]["id"] == pid
    r = rw_client.put(f"/api/v1/places/{pid}/note", json={"note": "forklifts"}, headers=AUTH)
    assert r.status_code == 200 and r.json()["note"] == "forklifts"
    # the graph view follows the change
    node = next(n for n in rw_client.get("/api/v1/graph").json()["nodes"] if n["id"] == pid)
    assert node["label"] == "loading dock"
    r = rw_client.put(f"/api/v1/places/{pid}/label", json={"label": None}, headers=AUTH)
    assert r.status_code == 200 and r.json()["label"] is None and rw_store.get_place(pid).label is None


@pytest.mark.parametrize(("body", "message"), [
    ({"lbl": "x"}, "label: Field required; unknown field 'lbl'"),
    ({"label": "x" * 201}, "label: String should have at most 200 characters (got 201 characters: '" + "x" * 59
     + "...)"),
    ({"label": 5}, "label: Input should be a valid string (got 5)"),
])
def test_label_bad_body(rw_client, gen, body, message):
    r = rw_client.put(f"/api/v1/places/{gen.places[1]}/label", json=body, headers=AUTH)
    assert r.status_code == 400 and r.json() == err(400, "bad_request", message)


def test_routes_without_parameters_refuse_unknown_ones(rw_client, rw_store, gen):
    """As over Zenoh: a parameter a route does not take is a 400 naming it, never silently ignored (a misspelt
    option on a mutation must not look as if it had been applied)."""
    p = gen.places[0]
    before = rw_store.get_place(p).label
    r = rw_client.put(f"/api/v1/places/{p}/label?force=1", json={"label": "x"}, headers=AUTH)
    assert r.status_code == 400
    assert r.json() == err(400, "bad_request", "unknown parameter(s) force: this route takes none")
    assert rw_store.get_place(p).label == before  # nothing applied
    r = rw_client.get(f"/api/v1/places/{p}?verbose=true")
    assert r.status_code == 400 and "unknown parameter(s) verbose" in r.json()["message"]
    assert rw_client.get(f"/api/v1/places/{p}").status_code == 200
    assert rw_client.get("/api/v1/places?limit=2").status_code == 200  # a route's own parameters still work
    assert rw_client.get(f"/?place={p}").status_code == 200  # the viewer page reads its own (not an API route)


def test_label_unknown_place_and_broken_json(rw_client):
    r = rw_client.put("/api/v1/places/5555/label", json={"label": "x"}, headers=AUTH)
    assert r.status_code == 404 and r.json() == err(404, "not_found", "no place 5555")
    r = rw_client.put("/api/v1/places/1/label", content=b"{", headers={**AUTH, "Content-Type": "application/json"})
    assert r.status_code == 400
    assert r.json()["error"] == "bad_request" and r.json()["message"].startswith("the body is not valid JSON")


def test_operator_links(rw_client, rw_store, gen):
    a, b = gen.places[0], gen.places[4]
    r = rw_client.post("/api/v1/links", json={"source": a, "target": b, "note": "same room"}, headers=AUTH)
    assert r.status_code == 201
    link = r.json()
    assert link == {"api_version": "v1", "id": link["id"], "source": a, "target": b, "kind": "operator",
                    "note": "same room", "removed": False, "created": True}
    # idempotent: the same link again (either direction) is 200 and unchanged unless the body says otherwise
    again = rw_client.post("/api/v1/links", json={"source": b, "target": a}, headers=AUTH)
    assert again.status_code == 200 and again.json() == {**link, "created": False}
    rev = rw_store.current_rev()
    assert rw_client.post("/api/v1/links", json={"source": a, "target": b, "note": "same room"},
                          headers=AUTH).json() == {**link, "created": False}
    assert rw_store.current_rev() == rev  # nothing written
    renamed = rw_client.post("/api/v1/links", json={"source": a, "target": b, "note": "one room"}, headers=AUTH)
    assert renamed.status_code == 200 and renamed.json() == {**link, "note": "one room", "created": False}
    cleared = rw_client.post("/api/v1/links", json={"source": a, "target": b, "note": ""}, headers=AUTH)
    assert cleared.status_code == 200 and cleared.json()["note"] is None
    assert len(rw_store.list_edges(kind="operator")) == 2  # the template's one + this one
    path = rw_client.get("/api/v1/path", params={"source": a, "target": b, "kinds": "operator"}).json()
    assert path["places"] == [a, b]
    r = rw_client.delete(f"/api/v1/links/{link['id']}", headers=AUTH)
    assert r.status_code == 200 and r.json()["removed"] is True
    gone = rw_client.get("/api/v1/path", params={"source": a, "target": b, "kinds": "operator"}).json()
    assert gone["found"] is False
    r = rw_client.delete(f"/api/v1/links/{link['id']}", headers=AUTH)
    assert r.status_code == 404
    assert r.json() == err(404, "not_found", f"operator link {link['id']} was already removed")
    # a removed link posted again is restored (201) with the body's note
    back = rw_client.post("/api/v1/links", json={"source": a, "target": b}, headers=AUTH)
    assert back.status_code == 201 and back.json() == {**link, "note": None, "created": True}
    assert rw_client.delete(f"/api/v1/links/{link['id']}", headers=AUTH).status_code == 200
    # the robot's own edges are not operator links
    t = gen.edges["traversal"][0]
    r = rw_client.delete(f"/api/v1/links/{t}", headers=AUTH)
    assert r.status_code == 400
    assert r.json() == err(400, "bad_request", f"edge {t} is a traversal edge; only operator links can be removed")
    assert rw_store.get_edge(t).removed is False
    r = rw_client.delete("/api/v1/links/31337", headers=AUTH)
    assert r.status_code == 404 and r.json() == err(404, "not_found", "no link 31337")
    r = rw_client.post("/api/v1/links", json={"source": a, "target": a}, headers=AUTH)
    assert r.status_code == 400
    assert r.json() == err(400, "bad_request", "source and target must be different places")
    r = rw_client.post("/api/v1/links", json={"source": a, "target": 8888}, headers=AUTH)
    assert r.status_code == 404 and r.json() == err(404, "not_found", "no place 8888")


# ----------------------------------------------------------------------------------------------- viewer, docs
def test_viewer_and_docs_are_served(client):
    r = client.get("/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    # offline: nothing is loaded from another host (the only URL is the SVG namespace name)
    assert "/static/viewer.js" in r.text and not re.search(r"""(src|href)=["']?(https?:)?//""", r.text)
    urls = []
    for module in ("viewer.js", "common.js", "draw.js", "panel.js"):  # the viewer's ES modules
        js = client.get(f"/static/{module}")
        assert js.status_code == 200 and "https://" not in js.text
        assert not re.search(r"""import[^;]*from\s*["'](?!\./)""", js.text)  # only local modules
        urls += re.findall(r"https?://[^\s\"']+", js.text)
    assert urls == ["http://www.w3.org/2000/svg"]
    assert client.get("/api/v1/robots").status_code == 200
    assert client.get("/static/viewer.css").status_code == 200
    docs = client.get("/docs")
    assert docs.status_code == 200 and "/openapi.json" in docs.text
    assert not re.search(r"""(src|href)=["']?(https?:)?//""", docs.text)  # offline too
    spec = client.get("/openapi.json").json()
    paths = set(spec["paths"])
    assert {"/api/v1/places", "/api/v1/places/{place_id}", "/api/v1/graph", "/api/v1/path", "/api/v1/lookup",
            "/api/v1/links", "/api/v1/graph.graphml", "/api/v1/robots", "/api/v1/robots/{robot_id}/track",
            "/api/v1/places/{place_id}/frames", "/api/v1/frames/{frame_id}/thumbnail"} <= paths


def test_http_server_binds_loopback(ro_queries):
    srv = HttpServer(ro_queries, Settings(port=0)).start()
    try:
        assert srv.host == "127.0.0.1" and srv.port > 0
        r = httpx.get(f"{srv.url}/api/v1/places", params={"limit": 1}, timeout=10)
        assert r.status_code == 200 and len(r.json()["places"]) == 1
    finally:
        srv.stop()
    with pytest.raises(httpx.ConnectError):
        httpx.get(f"{srv.url}/api/v1/info", timeout=2)


def test_real_settings_token_and_limits(rw_store, gen, monkeypatch):
    """``service.config`` settings drive the api: the token from SEMSLAM_HTTP__API_TOKEN, the image limit."""
    from service.config import load_settings

    monkeypatch.setenv("SEMSLAM_HTTP__API_TOKEN", "from-env")
    s = load_settings(http={"max_lookup_image_bytes": 5000, "port": 0})
    q = MapQueries(rw_store, None, s)
    assert q.api_token == "from-env" and q.max_image_bytes == 5000
    assert "from-env" not in repr(s.http)  # a SecretStr: not printed in logs
    c = TestClient(create_app(q, s))
    r = c.put(f"/api/v1/places/{gen.places[1]}/label", json={"label": "env"},
              headers={"Authorization": "Bearer from-env"})
    assert r.status_code == 200 and r.json()["label"] == "env"
    r = c.post("/api/v1/lookup", content=b"\xff\xd8\xff" + b"\x00" * 6000)
    assert r.status_code == 413 and r.json()["message"] == "the lookup image is 6003 bytes; the limit is 5000 bytes"
    srv = HttpServer(q, s).start()
    try:
        assert srv.host == "127.0.0.1" and srv.port > 0
    finally:
        srv.stop()


def test_sees_another_writers_commits(rw_store, rw_queries, gen):
    """A second process (here: a second store on the same database) adds an edge; graph answers follow."""
    from api import query as query_mod
    from storage import open_map_store

    c = TestClient(create_app(rw_queries))
    a, b = gen.places[2], gen.places[6]
    assert b not in [n["place_id"] for n in c.get(f"/api/v1/places/{a}").json()["neighbours"]]
    other = open_map_store(rw_store.url, create=False)
    try:
        other.add_operator_edge(a, b, note="from elsewhere")
    finally:
        other.close()
    time.sleep(query_mod.GRAPH_REFRESH_S + 0.1)
    nbrs = c.get(f"/api/v1/places/{a}").json()["neighbours"]
    assert (b, "operator", "from elsewhere") in [(n["place_id"], n["kind"], n["note"]) for n in nbrs]
    assert c.get("/api/v1/path", params={"source": a, "target": b, "kinds": "operator"}).json()["hops"] == 1


def test_http_server_port_in_use(ro_queries):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(RuntimeError, match=f"did not start on 127.0.0.1:{port}"):
            HttpServer(ro_queries, Settings(port=port)).start()
