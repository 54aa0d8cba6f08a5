"""Every queryable of the Zenoh transport on 127.0.0.1 (two peer sessions, a free port), including malformed
selectors and bad bodies, answered with ``reply_err`` and the exact JSON error body."""

from __future__ import annotations

import io
import json
import threading
import time

import cv2
import networkx as nx
import numpy as np
import pytest
import zenoh

from api.query import MapQueries
from api.zenoh_transport import ZenohQueryServer
from tests.conftest import free_port

from .conftest import TOKEN, Settings

TIMEOUT = 5.0
BEARER = f"Bearer {TOKEN}".encode()


def _conf(listen: list[str], connect: list[str]) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps({
        "mode": "peer", "listen": {"endpoints": listen}, "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}))


class Pair:
    """A server session hosting the queryables and a client session connected to it over loopback TCP."""

    def __init__(self, queries: MapQueries, workers: int = 2) -> None:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.server_session = zenoh.open(_conf([endpoint], []))
        self.client = zenoh.open(_conf([], [endpoint]))
        self.server = ZenohQueryServer(self.server_session, queries, workers=workers).start()
        deadline = time.monotonic() + 10
        while True:  # wait until the client sees the queryable
            if any(r.ok for r in self.client.get("semslam/v1/map/info", timeout=1.0)):
                break
            assert time.monotonic() < deadline, "queryable not reachable"
            time.sleep(0.05)

    def get(self, selector: str, payload: bytes | None = None, attachment: bytes | None = None):
        replies = list(self.client.get(selector, payload=payload, attachment=attachment, timeout=TIMEOUT))
        assert len(replies) == 1, f"{selector}: {len(replies)} replies"
        return replies[0]

    def ok(self, selector: str, **kw) -> dict:
        r = self.get(selector, **kw)
        assert r.ok is not None, r.err.payload.to_string()
        assert str(r.ok.encoding) == "application/json"
        return json.loads(r.ok.payload.to_bytes())

    def err(self, selector: str, **kw) -> dict:
        r = self.get(selector, **kw)
        assert r.err is not None, f"{selector} did not fail"
        assert str(r.err.encoding) == "application/json"
        return json.loads(r.err.payload.to_bytes())

    def close(self) -> None:
        self.server.close()
        self.client.close()
        self.server_session.close()


def err(status: int, error: str, message: str) -> dict:
    return {"api_version": "v1", "status": status, "error": error, "message": message}


@pytest.fixture(scope="module")
def z(ro_queries):
    pair = Pair(ro_queries)
    yield pair
    pair.close()


@pytest.fixture
def zrw(rw_queries):
    pair = Pair(rw_queries)
    yield pair
    pair.close()


def test_info_and_places(z, gen):
    info = z.ok("semslam/v1/map/info")
    assert info["places"] == len(gen.places) and info["mutations_enabled"] is True
    body = z.ok("semslam/v1/map/places")
    assert [p["id"] for p in body["places"]] == gen.places and body["total"] == len(gen.places)
    page = z.ok("semslam/v1/map/places?limit=2;offset=1;robot=r1")
    assert [p["id"] for p in page["places"]] == gen.places[1:3] and page["limit"] == 2
    assert z.ok("semslam/v1/map/places?label=kitchen")["places"][0]["id"] == gen.places[0]
    assert z.ok("semslam/v1/map/places?until=1700000001")["total"] == 1


def test_same_answers_as_http(z, ro_queries, gen):
    """One query layer: the Zenoh reply is the HTTP body."""
    from fastapi.testclient import TestClient

    from api.http_transport import create_app

    c = TestClient(create_app(ro_queries))
    pid = gen.places[1]
    assert z.ok(f"semslam/v1/map/places/{pid}") == c.get(f"/api/v1/places/{pid}").json()
    assert z.ok("semslam/v1/map/places?limit=3") == c.get("/api/v1/places?limit=3").json()
    sel = f"semslam/v1/map/path?source={gen.places[0]};target={gen.places[-2]}"
    assert z.ok(sel) == c.get("/api/v1/path", params={"source": gen.places[0], "target": gen.places[-2]}).json()
    assert z.err("semslam/v1/map/places/4040") == c.get("/api/v1/places/4040").json()
    # one error model: out-of-range and malformed ids are the same 400 on both transports
    for bad in ("0", "-1", str(2**63), "9" * 30, "abc", "1.5"):
        assert z.err(f"semslam/v1/map/places/{bad}") == c.get(f"/api/v1/places/{bad}").json(), bad
        assert z.err(f"semslam/v1/map/links/{bad}/remove") == c.delete(f"/api/v1/links/{bad}").json()
    for params in ({"source": 2**63, "target": 1}, {"source": 1, "target": 0}):
        sel = "semslam/v1/map/path?" + ";".join(f"{k}={v}" for k, v in params.items())
        assert z.err(sel) == c.get("/api/v1/path", params=params).json()
    for params in ({"since": "nan"}, {"until": "inf"}, {"offset": str(2**63)}, {"offset": "-1"}):
        sel = "semslam/v1/map/places?" + ";".join(f"{k}={v}" for k, v in params.items())
        assert z.err(sel) == c.get("/api/v1/places", params=params).json()


@pytest.mark.parametrize(("selector", "error"), [
    ("semslam/v1/map/places?limit=abc",
     err(400, "bad_request", "limit: Input should be a valid integer, unable to parse string as an integer "
                             "(got 'abc') (accepted parameters: robot, label, since, until, word, limit, "
                             "offset, newest_first)")),
    ("semslam/v1/map/places?limt=3",
     err(400, "bad_request", "unknown parameter 'limt' (accepted parameters: robot, label, since, until, word, "
                             "limit, offset, newest_first)")),
    ("semslam/v1/map/places?limit=3&robot=r1",
     err(400, "bad_request", "malformed selector parameters limit='3&robot=r1': separate parameters with ';', "
                             "not '&'")),
    ("semslam/v1/map/places/7777", err(404, "not_found", "no place 7777")),
    ("semslam/v1/map/places/1?verbose=1",
     err(400, "bad_request", "unknown parameter(s) verbose: this key takes none")),
    ("semslam/v1/map/**",
     err(400, "bad_request", "wildcard key 'semslam/v1/map/**': ask for one concrete key (semslam/v1/map/info, "
                             "map/places, map/places/<id>[/thumbnail|/reconstruction|/label|/note|/words], "
                             "map/links/add, "
                             "map/links/<id>/remove, map/graph[/graphml], map/path, loop/lookup)")),
    ("semslam/v1/map/places/abc",
     err(400, "bad_request", "place_id: Input should be a valid integer, unable to parse string as an integer "
                             "(got 'abc')")),
    ("semslam/v1/map/places/1/photo",
     err(404, "not_found", "unknown key 'semslam/v1/map/places/1/photo'; the map API serves semslam/v1/{map/info, "
                           "map/places, map/places/<id>[/thumbnail|/reconstruction|/label|/note|/words], "
                           "map/links/add, "
                           "map/links/<id>/remove, map/graph[/graphml], map/path, loop/lookup}")),
    ("semslam/v1/map/path?source=1",
     err(400, "bad_request", "give exactly one of target (a place id) and target_word (accepted "
                             "parameters: source, target, target_word, kinds)")),
    ("semslam/v1/map/path?source=1;target=9999", err(404, "not_found", "no place 9999")),
    ("semslam/v1/map/graph?kinds=teleport",
     err(400, "bad_request", "kinds: unknown edge kind(s) teleport (known: traversal, revisit, operator)")),
    ("semslam/v1/map/graph?around=6000", err(404, "not_found", "no place 6000")),
])
def test_bad_selectors(z, selector, error):
    assert z.err(selector) == error


def test_place_detail_and_images(z, gen):
    pid = gen.places[0]
    d = z.ok(f"semslam/v1/map/places/{pid}")
    assert d["label"] == "kitchen" and {n["kind"] for n in d["neighbours"]} == {"traversal", "revisit"}
    for what, shape in (("thumbnail", (120, 160, 3)), ("reconstruction", (480, 640, 3))):
        r = z.get(f"semslam/v1/map/places/{pid}/{what}")
        assert r.ok is not None and str(r.ok.encoding) == "image/png"
        img = cv2.imdecode(np.frombuffer(r.ok.payload.to_bytes(), np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == shape
        assert z.err(f"semslam/v1/map/places/999/{what}") == err(404, "not_found", "no place 999")


def test_graph_and_graphml(z, gen):
    data = z.ok("semslam/v1/map/graph?layout=true")
    g = nx.node_link_graph(data, edges="edges")
    assert sorted(g.nodes) == gen.places and all("x" in n for n in data["nodes"])
    sub = z.ok(f"semslam/v1/map/graph?around={gen.places[0]};hops=1")
    assert sorted(n["id"] for n in sub["nodes"]) == sorted([gen.places[0], gen.places[1], gen.places[-1]])
    r = z.get("semslam/v1/map/graph/graphml?kinds=traversal")
    assert str(r.ok.encoding) == "application/xml"
    h = nx.read_graphml(io.BytesIO(r.ok.payload.to_bytes()))
    assert h.number_of_nodes() == len(gen.places) and h.number_of_edges() == len(gen.edges["traversal"])


def test_path(z, gen):
    p = z.ok(f"semslam/v1/map/path?source={gen.places[0]};target={gen.places[-2]}")
    assert p["places"] == [gen.places[0], gen.places[-1], gen.places[-2]]
    p = z.ok(f"semslam/v1/map/path?source={gen.places[0]};target={gen.places[-2]};kinds=traversal")
    assert p["hops"] == len(gen.places) - 2


def test_lookup_input_errors(z, gen):
    jpeg = cv2.imencode(".jpg", cv2.resize(gen.images[0], (320, 240)))[1].tobytes()
    assert z.err("semslam/v1/loop/lookup") == err(
        400, "bad_request", "a lookup needs an image body (JPEG, PNG or WebP) or a frame_id parameter")
    assert z.err("semslam/v1/loop/lookup", payload=b"\x00" * 250_000) == err(
        413, "payload_too_large", "the lookup image is 250000 bytes; the limit is 200000 bytes")
    assert z.err("semslam/v1/loop/lookup", payload=b"\xff\xd8\xff\xe0garbage-garbage") == err(
        400, "invalid_image", "the lookup image is not a valid JPEG: JPEG has no EOI marker (truncated?)")
    assert z.err("semslam/v1/loop/lookup", payload=b"BM6\x00\x00\x00") == err(
        415, "unsupported_media_type",
        "the lookup image must be JPEG, PNG or WebP; the body starts with 0x424d36000000")
    assert z.err("semslam/v1/loop/lookup?k=many", payload=jpeg)["message"].startswith(
        "k: Input should be a valid integer")
    assert z.err("semslam/v1/loop/lookup?frame_id=123456") == err(404, "not_found", "no frame 123456")
    assert z.err("semslam/v1/loop/lookup", payload=jpeg) == err(
        503, "unavailable", "loop-closure lookup needs the mapper: it is served by the daemon (semslam serve)")


def test_mutations(zrw, rw_store, gen):
    pid = gen.places[2]
    key = f"semslam/v1/map/places/{pid}/label"
    assert zrw.err(key, payload=b'{"label": "lab"}') == err(
        401, "unauthorized", "this mutation needs a bearer token (Authorization: Bearer <token>)")
    assert zrw.err(key, payload=b'{"label": "lab"}', attachment=b"Bearer wrong") == err(
        401, "unauthorized", "invalid bearer token")
    assert zrw.err(key, attachment=BEARER) == err(400, "bad_request", 'a JSON body is required: {"label": ...}')
    assert zrw.err(key, payload=b"{not json", attachment=BEARER)["message"].startswith(
        "the body is not valid JSON")
    assert zrw.err(key, payload=b'{"labl": "x"}', attachment=BEARER) == err(
        400, "bad_request", "label: Field required; unknown field 'labl'; expected {\"label\": ...}")
    assert rw_store.get_place(pid).label is None
    assert zrw.ok(key, payload=b'{"label": "lab"}', attachment=BEARER)["label"] == "lab"
    assert rw_store.get_place(pid).label == "lab"
    note = zrw.ok(f"semslam/v1/map/places/{pid}/note", payload=b'{"note": "bench"}', attachment=BEARER)
    assert note["note"] == "bench" and note["label"] == "lab"
    assert zrw.err("semslam/v1/map/places/999/label", payload=b'{"label": "x"}', attachment=BEARER) == err(
        404, "not_found", "no place 999")

    body = json.dumps({"source": gen.places[0], "target": gen.places[5], "note": "shortcut"}).encode()
    assert zrw.err("semslam/v1/map/links/add", payload=body)["status"] == 401
    link = zrw.ok("semslam/v1/map/links/add", payload=body, attachment=BEARER)
    assert link["kind"] == "operator" and link["source"] == gen.places[0] and not link["removed"]
    assert zrw.err(f"semslam/v1/map/links/{link['id']}/remove")["status"] == 401
    assert zrw.ok(f"semslam/v1/map/links/{link['id']}/remove", attachment=BEARER)["removed"] is True
    assert zrw.err(f"semslam/v1/map/links/{link['id']}/remove", attachment=BEARER) == err(
        404, "not_found", f"operator link {link['id']} was already removed")


def test_mutations_disabled_without_configured_token(rw_store, gen):
    pair = Pair(MapQueries(rw_store, None, Settings(api_token=None)), workers=1)
    try:
        assert pair.err(f"semslam/v1/map/places/{gen.places[0]}/label", payload=b'{"label": "x"}',
                        attachment=BEARER) == err(
            403, "mutations_disabled",
            "mutations are disabled: no api token is configured (set http.api_token or SEMSLAM_HTTP__API_TOKEN)")
    finally:
        pair.close()


def test_concurrent_queries_and_clean_close(ro_queries, gen):
    """Many clients at once are all answered by the worker pool; close() stops every thread."""
    pair = Pair(ro_queries, workers=3)
    results: list[int] = []
    errors: list[str] = []

    def client(i: int) -> None:
        try:
            for j in range(10):
                pid = gen.places[(i + j) % len(gen.places)]
                results.append(pair.ok(f"semslam/v1/map/places/{pid}")["id"])
        except Exception as exc:  # noqa: BLE001
            errors.append(repr(exc))

    threads = [threading.Thread(target=client, args=(i,)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors and len(results) == 60
    assert pair.server.served >= 61
    threads_before = [t for t in pair.server._threads]
    pair.close()
    assert all(not t.is_alive() for t in threads_before)


def test_a_failing_query_does_not_stop_the_server(rw_store, gen, monkeypatch):
    q = MapQueries(rw_store, None, Settings())
    pair = Pair(q, workers=1)
    try:
        monkeypatch.setattr(q, "info", lambda: (_ for _ in ()).throw(RuntimeError("disk on fire")))
        assert pair.err("semslam/v1/map/info") == err(500, "internal_error",
                                                       "internal error: RuntimeError: disk on fire")
        assert pair.ok(f"semslam/v1/map/places/{gen.places[0]}")["id"] == gen.places[0]
        assert pair.server.errors == 1
        assert q.counts == {"internal_error": 1}
    finally:
        pair.close()
