"""Hostile input refused before any work: decompression bombs (413 from the header, the codec never called),
over HTTP and Zenoh, with the resident memory of the process unchanged."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from api import query as query_mod
from api.http_transport import create_app
from api.query import MapQueries, PayloadTooLarge, decode_image

from .conftest import Settings
from .hostile import bomb_jpeg, bomb_png, bomb_webp, rss_mb
from .test_api_zenoh import Pair

BOMBS = {"jpeg": bomb_jpeg, "png": bomb_png, "webp": bomb_webp}


class RecordingMapper:
    """A mapper whose lookup must never be reached by a refused image."""

    def __init__(self) -> None:
        self.calls = 0

    def lookup(self, image=None, frame_id=None, k=5):
        self.calls += 1
        return []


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
