"""Property: whatever key, parameters and body arrive, the Zenoh dispatcher and the HTTP routes answer with a
result or a typed 4xx error body; never an internal error (hypothesis)."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from api.http_transport import create_app
from api.query import ApiError
from api.zenoh_transport import ZenohQueryServer

KEYS = ["map/info", "map/places", "map/places/1", "map/places/3/thumbnail", "map/places/2/reconstruction",
        "map/places/1/label", "map/places/1/note", "map/links/add", "map/links/1/remove", "map/graph",
        "map/graph/graphml", "map/path", "loop/lookup", "map/places/x", "map/nothing"]
NAMES = ["robot", "label", "since", "until", "limit", "offset", "newest_first", "around", "hops", "kinds", "layout",
         "source", "target", "frame_id", "k", "format", "zzz"]
values = st.one_of(st.integers(-5, 10**12).map(str), st.text(max_size=12), st.sampled_from(
    ["true", "false", "nan", "inf", "-1", "1e400", "traversal,revisit", "", "9" * 30]))
bodies = st.one_of(st.none(), st.binary(max_size=64), st.sampled_from(
    [b'{"label": "x"}', b'{"source": 1, "target": 2}', b"[]", b"null", b'{"note": 5}', b"\xff\xd8\xff\x00",
     b"\x89PNG\r\n\x1a\n"]))


class _Server(ZenohQueryServer):
    def __init__(self, queries):  # no session needed to call dispatch()
        self.queries = queries


@pytest.fixture(scope="module")
def server(ro_queries):
    return _Server(ro_queries)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(KEYS), params=st.dictionaries(st.sampled_from(NAMES), values, max_size=4),
       body=bodies, token=st.sampled_from([None, b"Bearer nope", b"junk"]))
def test_zenoh_dispatch_never_fails_internally(server, key, params, body, token):
    try:
        reply = server.dispatch(f"semslam/v1/{key}", params, body, token)
    except ApiError as exc:
        assert 400 <= exc.status < 600 and exc.status != 500, exc.message
        assert exc.message
    else:
        assert reply.payload is not None


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(route=st.sampled_from(["/api/v1/places", "/api/v1/graph", "/api/v1/path", "/api/v1/lookup",
                              "/api/v1/graph.graphml", "/api/v1/places/2"]),
       params=st.dictionaries(st.sampled_from(NAMES), values, max_size=4))
def test_http_never_fails_internally(ro_queries, route, params):
    c = TestClient(create_app(ro_queries), raise_server_exceptions=False)
    r = c.get(route, params=params)
    assert r.status_code < 500 or r.status_code == 503, r.text
    if r.status_code >= 400:
        assert set(r.json()) == {"api_version", "status", "error", "message"}
