"""Hostile input refused before any work: decompression bombs (413 from the header, the codec never called),
over HTTP and Zenoh, with the resident memory of the process unchanged."""

from __future__ import annotations

import json
import time

import pytest
from fastapi.testclient import TestClient

from api import query as query_mod
from api.http_transport import create_app
from api.query import MapQueries, PayloadTooLarge, decode_image

from .conftest import Settings
from .hostile import RecordingMapper, bomb_jpeg, bomb_png, bomb_webp, raw_http, rss_mb
from .test_api_zenoh import Pair

BOMBS = {"jpeg": bomb_jpeg, "png": bomb_png, "webp": bomb_webp}




@pytest.fixture
def no_codec(monkeypatch):
    """Fail the test if OpenCV is asked to decode anything."""
    def refuse(*_a, **_k):
        raise AssertionError("cv2.imdecode was called on a refused image")

    monkeypatch.setattr(query_mod.cv2, "imdecode", refuse)


@pytest.mark.parametrize("kind", sorted(BOMBS))
def test_bomb_refused_from_the_header(kind, no_codec):
    data = BOMBS[kind]()
    assert len(data) < 1000
    with pytest.raises(PayloadTooLarge, match=r"is \d+x\d+ pixels; the limit is 16777216 pixels"):
        decode_image(data, max_bytes=8 << 20, max_pixels=4096 * 4096)


def test_bomb_over_http_and_zenoh_without_token(ro_store, no_codec):
    """The issue's 30000 x 30000 JPEG (and PNG / WebP ones), sent without a token on both transports: 413,
    the mapper and the codec untouched, resident memory flat (it was +5 GB)."""
    mapper = RecordingMapper()
    q = MapQueries(ro_store, mapper, Settings())
    c = TestClient(create_app(q))
    pair = Pair(q, workers=2)
    try:
        before = rss_mb()
        for kind, make in BOMBS.items():
            data = make()
            r = c.post("/api/v1/lookup", content=data, headers={"Content-Type": f"image/{kind}"})
            assert r.status_code == 413, r.text
            assert r.json()["error"] == "payload_too_large" and "pixels" in r.json()["message"]
            assert pair.err("semslam/v1/loop/lookup", payload=data) == r.json()
        assert mapper.calls == 0
        assert rss_mb() - before < 50
        assert q.counts["payload_too_large"] == 2 * len(BOMBS)
    finally:
        pair.close()


# ----------------------------------------------------------------------------------------------- body limits
@pytest.fixture
def http_server(rw_queries):
    from api.http_transport import HttpServer

    srv = HttpServer(rw_queries, Settings(port=0)).start()
    yield srv
    srv.stop()


def test_oversized_body_without_token_is_refused_before_reading(http_server, rw_queries, gen):
    """The issue's 200 MB label body without a token: 401 from the headers alone (the client sends 1 KiB of
    the declared 200 MB), with a token: 413 from Content-Length; chunked: 413 once past the cap."""
    pid = gen.places[1]
    before = rss_mb()
    port, url = http_server.port, f"/api/v1/places/{pid}/label"
    json_ct = {"Content-Type": "application/json"}
    big = {**json_ct, "Content-Length": "200000000"}
    status, _, body = raw_http(port, "PUT", url, big, b'{"label": "' + b"x" * 1000, timeout=10)
    assert status == 401 and json.loads(body)["error"] == "unauthorized"
    auth = {"Authorization": "Bearer s3cret-operator-token"}
    status, _, body = raw_http(port, "PUT", url, {**big, **auth}, b'{"label": "' + b"x" * 1000, timeout=10)
    assert (status, json.loads(body)) == (413, {
        "api_version": "v1", "status": 413, "error": "payload_too_large",
        "message": "the request body is 200000000 bytes; the limit is 65536 bytes"})
    status, _, body = raw_http(port, "PUT", url, {**json_ct, **auth}, b"x" * 120_000, timeout=10, chunked=True)
    assert (status, json.loads(body)["message"]) == (413, "the request body is over 65536 bytes; the limit is "
                                                          "65536 bytes")
    # a GET with a body is held to the same cap; the lookup route to the image cap (200000 here)
    status, _, _ = raw_http(port, "GET", "/api/v1/places", {"Content-Length": "100000"}, timeout=10)
    assert status == 413
    status, _, body = raw_http(port, "POST", "/api/v1/lookup", {"Content-Length": "300000"}, timeout=10)
    assert status == 413 and json.loads(body)["message"] == ("the lookup image is 300000 bytes; the limit is "
                                                              "200000 bytes")
    assert rss_mb() - before < 50
    assert rw_queries.store.get_place(pid).label is None
    assert rw_queries.counts == {"unauthorized": 1, "payload_too_large": 4}


def test_busy_over_http_with_retry_after(rw_store, gen):
    """Lookups beyond ``max_pending_lookups`` are refused at once with 503 busy and Retry-After; map queries have
    their own bound and are still served."""
    import threading

    import httpx

    from api.http_transport import HttpServer

    gate = threading.Event()

    class BlockingMapper(RecordingMapper):
        def lookup(self, image=None, frame_id=None, k=5):
            gate.wait(20)
            return super().lookup(image, frame_id, k)

    class Limits(Settings):
        max_pending_lookups = 1
        busy_retry_after_s = 2.5

    q = MapQueries(rw_store, BlockingMapper(), Limits(port=0))
    srv = HttpServer(q, Limits(port=0)).start()
    try:
        first = threading.Thread(target=httpx.get, args=(f"{srv.url}/api/v1/lookup",),
                                 kwargs={"params": {"frame_id": gen.frames[0]}, "timeout": 30})
        first.start()
        deadline = time.monotonic() + 10
        while q.admission.pending("lookup") == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        r = httpx.get(f"{srv.url}/api/v1/lookup", params={"frame_id": gen.frames[0]}, timeout=10)
        assert r.status_code == 503 and r.headers["retry-after"] == "3"
        assert r.json() == {"api_version": "v1", "status": 503, "error": "busy",
                            "message": "too many lookups in progress (1); retry in 2.5 s"}
        assert httpx.get(f"{srv.url}/api/v1/places", timeout=10).status_code == 200
        gate.set()
        first.join(30)
        assert q.admission.pending("lookup") == 0 and q.counts["busy"] == 1
    finally:
        gate.set()
        srv.stop()


def test_a_trickling_body_is_refused_and_frees_its_slot(rw_store, gen):
    """A client that declares a body and never sends it: 408 after ``body_timeout_s``, its admission slot back."""
    from api.http_transport import HttpServer

    class Slow(Settings):
        body_timeout_s = 0.5
        max_pending_queries = 1

    q = MapQueries(rw_store, None, Slow(port=0))
    srv = HttpServer(q, Slow(port=0)).start()
    try:
        status, _, body = raw_http(srv.port, "PUT", f"/api/v1/places/{gen.places[0]}/label",
                                   {"Authorization": "Bearer s3cret-operator-token", "Content-Length": "100"},
                                   b'{"lab', timeout=10)
        assert (status, json.loads(body)["error"]) == (408, "request_timeout")
        assert q.admission.pending("query") == 0
        status, _, _ = raw_http(srv.port, "GET", "/api/v1/places", timeout=10)
        assert status == 200
    finally:
        srv.stop()
