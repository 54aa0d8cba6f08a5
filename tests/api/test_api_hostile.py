"""Hostile input on every HTTP route and every Zenoh key (hypothesis): extreme numbers (2^63, -1, NaN, inf, 1e400,
5000 digits), 10^5-character strings, NUL, invalid UTF-8, decompression bombs, oversized and malformed bodies,
with and without a token. Every request is answered within 3 s (the clients' timeout: a hang fails) with a
result or a typed error (``ErrorBody``: 4xx, or 503 busy / unavailable), never a 500, and the resident memory of
the process serving both transports grows by less than 300 MB over the whole module (read from /proc)."""

from __future__ import annotations

import json
import shutil
from urllib.parse import quote, quote_from_bytes

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from api.http_transport import MAX_HEAD, HttpServer
from api.query import MapQueries
from storage import open_map_store

from .conftest import TOKEN, Settings
from .hostile import RecordingMapper, bomb_jpeg, bomb_png, bomb_webp, raw_http, rss_mb
from .test_api_zenoh import Pair

DEADLINE_S = 3.0
ERROR_KEYS = {"api_version", "status", "error", "message"}

EXTREMES = [str(2**63), str(2**64), str(-(2**63) - 1), "-1", "0", "1", "2", str(2**53), str(2**53 + 1), "nan",
            "NaN", "inf", "-inf", "Infinity", "1e400", "-1e400", "1e308", "9" * 5000, "x" * 100_000, "", " ",
            "\x00", "a\x00b", "true", "1.5", "0x10", "١٢", "traversal,revisit", "teleport", "é" * 300]
INVALID_UTF8 = [b"\xff\xfe", b"\xc0\x80", b"\xed\xa0\x80", b"x\x80y"]
BOMBS = [bomb_jpeg(), bomb_png(), bomb_webp(), bomb_jpeg(65535, 65535)]
BODIES = [
    b'{"label": "' + b"x" * 100_000 + b'"}', b'{"note": "' + b"y" * 60_000 + b'"}', b"z" * 200_000,
    b'{"source": 9223372036854775808, "target": 1}', b'{"source": -1, "target": 2}', b'{"source": Infinity}',
    b'{"source": NaN, "target": 1}', b'{"source": 1e400, "target": 2}', b'{"source": 1' + b"0" * 5000 + b"}",
    b'{"label": "\\ud800"}', b'{"label": "a\\u0000b"}', b'{"label": "\xff\xfe"}', b"\xff\xfe\xfd", b"[]", b"null",
    b'{"label": null}', b'{"source": 1, "target": 2, "note": "n"}', b"{" * 10_000, b"\xff\xd8\xff" + b"\x00" * 100,
    b'{"word": "red", "state": "pinned"}', b'{"word": "' + b"r" * 70_000 + b'", "state": "hidden"}',
    *BOMBS,
]
NAMES = ["robot", "label", "since", "until", "limit", "offset", "newest_first", "around", "hops", "kinds", "layout",
         "source", "target", "frame_id", "k", "word", "target_word", "zzz"]

# every HTTP route: (method, path with {id} for the id chunk)
HTTP_ROUTES = [("GET", "/api/v1/info"), ("GET", "/api/v1/places"), ("GET", "/api/v1/places/{id}"),
               ("GET", "/api/v1/places/{id}/thumbnail.png"), ("GET", "/api/v1/places/{id}/reconstruction.png"),
               ("GET", "/api/v1/graph"), ("GET", "/api/v1/graph.json"), ("GET", "/api/v1/graph.graphml"),
               ("GET", "/api/v1/path"), ("GET", "/api/v1/lookup"), ("POST", "/api/v1/lookup"),
               ("PUT", "/api/v1/places/{id}/label"), ("PUT", "/api/v1/places/{id}/note"), ("POST", "/api/v1/links"),
               ("DELETE", "/api/v1/links/{id}"), ("PUT", "/api/v1/places/{id}/words")]
# every Zenoh key, {id} for the id chunk
ZENOH_KEYS = ["map/info", "map/places", "map/places/{id}", "map/places/{id}/thumbnail",
              "map/places/{id}/reconstruction", "map/places/{id}/label", "map/places/{id}/note", "map/links/add",
              "map/links/{id}/remove", "map/graph", "map/graph/graphml", "map/path", "loop/lookup",
              "map/places/{id}/words"]

values = st.one_of(st.sampled_from(EXTREMES), st.integers(-(2**70), 2**70).map(str),
                   st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=20))
http_values = st.one_of(values.map(lambda v: quote(v, safe="")), st.sampled_from(INVALID_UTF8).map(quote_from_bytes))
zenoh_values = st.one_of(  # selector text: no control characters or separators (a Zenoh client cannot send them)
    values.map(lambda v: "".join(c for c in v if c.isprintable() and c not in ";&?#*$")),
    st.sampled_from(EXTREMES[:18]))
ids = st.one_of(st.sampled_from([str(2**63), "-1", "0", "1", "3", "9" * 40, "x", "1.5", "%FF", "nan"]),
                st.integers(-(2**64), 2**64).map(str))
bodies = st.one_of(st.none(), st.binary(max_size=300), st.sampled_from(BODIES))
tokens = st.sampled_from([None, TOKEN, "wrong", "x" * 10_000])




@pytest.fixture(scope="module")
def served(map_template, tmp_path_factory):
    """One map copy served over HTTP (uvicorn, real sockets) and Zenoh (loopback) by one MapQueries."""
    path = tmp_path_factory.mktemp("hostile") / "map.db"
    shutil.copy(map_template[0], path)
    store = open_map_store(f"sqlite:///{path}", create=False)
    q = MapQueries(store, RecordingMapper(), Settings(max_lookup_image_bytes=1_000_000))
    srv = HttpServer(q, Settings(port=0)).start()
    pair = Pair(q, workers=2)
    start = {"rss": rss_mb()}
    yield srv, pair, q, start
    pair.close()
    srv.stop()
    store.close()


def _typed(status: int, body: bytes, what: str, head_bytes: int = 0) -> None:
    assert status in (200, 201) or 400 <= status < 500 or status == 503, f"{what}: {status} {body[:300]!r}"
    if head_bytes > MAX_HEAD and status == 400 and body == b"Invalid HTTP request received.":
        return  # uvicorn's own refusal of an over-long request head (when it arrives in pieces), before the app
    if status >= 400:
        err = json.loads(body)
        assert set(err) == ERROR_KEYS and err["status"] == status and err["message"], f"{what}: {err}"


@settings(max_examples=500, deadline=None, suppress_health_check=list(HealthCheck))
@given(route=st.sampled_from(HTTP_ROUTES), pid=ids, params=st.dictionaries(st.sampled_from(NAMES), http_values,
                                                                         max_size=3),
       body=bodies, token=tokens, chunked=st.booleans())
def test_every_http_route_answers_typed_within_the_deadline(served, route, pid, params, body, token, chunked):
    srv, _, _, _ = served
    method, path = route
    target = path.replace("{id}", quote(pid, safe="")) + ("?" + "&".join(f"{k}={v}" for k, v in params.items())
                                                           if params else "")
    headers = {"Content-Type": "image/jpeg" if "lookup" in path else "application/json"}
    if token is not None:
        headers["Authorization"] = f"Bearer {token}"
    status, _, resp = raw_http(srv.port, method, target, headers, body or b"", timeout=DEADLINE_S,
                               chunked=chunked and bool(body))
    _typed(status, resp, f"{method} {target[:80]}", len(target) + sum(len(k) + len(v) for k, v in headers.items()))


@settings(max_examples=500, deadline=None, suppress_health_check=list(HealthCheck))
@given(key=st.sampled_from(ZENOH_KEYS), pid=ids, params=st.dictionaries(st.sampled_from(NAMES), zenoh_values,
                                                                       max_size=3),
       body=bodies, token=st.one_of(tokens.map(lambda t: None if t is None else f"Bearer {t}".encode()),
                                    st.sampled_from(INVALID_UTF8)))
def test_every_zenoh_key_answers_typed_within_the_deadline(served, key, pid, params, body, token):
    _, pair, _, _ = served
    chunk = "".join(c for c in pid if c.isalnum() or c in "-.") or "x"
    sel = "semslam/v1/" + key.replace("{id}", chunk)
    if params:
        sel += "?" + ";".join(f"{k}={v}" for k, v in params.items())
    replies = list(pair.client.get(sel, payload=body, attachment=token, timeout=DEADLINE_S))
    assert len(replies) == 1, f"{sel[:100]}: {len(replies)} replies"
    r = replies[0]
    if r.ok is not None:
        return
    raw = r.err.payload.to_bytes()
    assert raw[:1] == b"{", f"{sel[:100]}: {raw[:200]!r}"  # "Timeout" (no answer within 3 s) fails here
    err = json.loads(raw)
    _typed(err["status"], raw, sel[:100])


def test_memory_stayed_bounded_and_nothing_failed_internally(served):
    """(Runs after the two properties above.) The process serving both transports grew by less than 300 MB over
    the module, and no request was an internal error."""
    _, _, q, start = served
    growth = rss_mb() - start["rss"]
    print(f"RSS growth over the hostile suite: {growth:.0f} MB; errors by code: {dict(sorted(q.counts.items()))}")
    assert growth < 300
    assert q.counts.get("internal_error", 0) == 0
