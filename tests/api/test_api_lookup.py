"""Loop-closure lookup through the real ``service.mapper.Mapper`` on a simulated tour, over HTTP and Zenoh:
ranked candidates, the frame's own place found, and the map left untouched (read-only)."""

from __future__ import annotations

import json

import cv2
import pytest
from fastapi.testclient import TestClient

from api.http_transport import create_app
from api.query import MapQueries
from storage import open_map_store

from .conftest import Settings
from .test_api_zenoh import Pair

mapper_mod = pytest.importorskip("service.mapper", reason="service.mapper (the revisit layer) is not built yet")

FRAMES = 30


@pytest.fixture(scope="module")
def mapped(tmp_path_factory):
    from service.config import load_settings
    from simulator.writer import iter_frames

    url = f"sqlite:///{tmp_path_factory.mktemp('lookup') / 'map.db'}"
    settings = load_settings(storage={"database_url": url})
    store = open_map_store(url)
    mapper = mapper_mod.Mapper(store, settings)
    images = {}
    for i, img, _tour, _world in iter_frames(3, frames=FRAMES):
        out = mapper.process_frame("r1", img, i, 1_700_000_000.0 + i)
        if out.frame_id is not None:
            images[out.frame_id] = (img, out.place_id)
    yield store, mapper, images
    mapper.close()
    store.close()


def _keyframes(store, images):
    """Stored frames the revisit index holds (they have retrieval vectors)."""
    keyed = {fid for fid, _pid, _b in store.iter_retrieval_vectors(store.retrieval_channels()[0])}
    return [fid for fid in images if fid in keyed]


def test_lookup_by_image_and_frame_over_http(mapped):
    store, mapper, images = mapped
    c = TestClient(create_app(MapQueries(store, mapper, Settings(max_lookup_image_bytes=2_000_000))))
    assert c.get("/api/v1/info").json()["lookup_available"] is True
    rev, stats = store.current_rev(), store.stats()
    keyframes = _keyframes(store, images)
    assert keyframes, "the mapper kept no keyframe"
    fid = keyframes[len(keyframes) // 2]
    img, pid = images[fid]
    jpeg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
    r = c.post("/api/v1/lookup", content=jpeg, params={"k": 3}, headers={"Content-Type": "image/jpeg"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["query"] == {"width": 640, "height": 480, "bytes": len(jpeg)}
    cands = body["candidates"]
    assert 1 <= len(cands) <= 3
    assert [x["score"] for x in cands] == sorted((x["score"] for x in cands), reverse=True)
    assert len({x["place_id"] for x in cands}) == len(cands)  # one candidate per place
    # the frame's own keyframe (same image, JPEG-compressed) is the best match
    assert cands[0]["frame_id"] == fid and cands[0]["place_id"] == pid
    assert all(isinstance(x["verified"], bool) for x in cands)
    assert all(x["margin"] is not None and x["margin"] <= x["score"] for x in cands)
    r = c.get("/api/v1/lookup", params={"frame_id": fid, "k": 5})
    assert r.status_code == 200, r.text
    by_frame = r.json()
    assert by_frame["query"] == {"frame_id": fid}
    assert fid not in [x["frame_id"] for x in by_frame["candidates"]]  # a frame is not its own candidate
    for x in by_frame["candidates"]:
        assert store.get_frame(x["frame_id"], vectors=False, thumbnail=False).place_id == x["place_id"]
    # read-only
    assert store.current_rev() == rev and store.stats() == stats


def test_lookup_over_zenoh_matches_http(mapped):
    store, mapper, images = mapped
    q = MapQueries(store, mapper, Settings(max_lookup_image_bytes=2_000_000))
    c = TestClient(create_app(q))
    fid = _keyframes(store, images)[0]
    img, pid = images[fid]
    png = cv2.imencode(".png", img)[1].tobytes()
    pair = Pair(q, workers=2)
    try:
        r = pair.get("semslam/v1/loop/lookup?k=2", payload=png)
        assert r.ok is not None, r.err.payload.to_string()
        body = json.loads(r.ok.payload.to_bytes())
        assert body["candidates"][0]["frame_id"] == fid and body["candidates"][0]["place_id"] == pid
        http = c.post("/api/v1/lookup", content=png, params={"k": 2}).json()
        strip = lambda b: {k: v for k, v in b.items() if k != "elapsed_ms"}  # noqa: E731
        assert strip(body) == strip(http)
        r = pair.get(f"semslam/v1/loop/lookup?frame_id={fid};k=2")
        assert r.ok is not None
        assert json.loads(r.ok.payload.to_bytes())["query"] == {"frame_id": fid}
    finally:
        pair.close()


def test_lookup_unknown_frame_and_labels(mapped):
    store, mapper, images = mapped
    q = MapQueries(store, mapper, Settings(max_lookup_image_bytes=2_000_000))
    c = TestClient(create_app(q))
    r = c.get("/api/v1/lookup", params={"frame_id": 987654})
    assert r.status_code == 404
    assert r.json() == {"api_version": "v1", "status": 404, "error": "not_found", "message": "no frame 987654"}
    fid = _keyframes(store, images)[0]
    pid = images[fid][1]
    store.set_label(pid, "dock")
    try:
        img = images[fid][0]
        body = c.post("/api/v1/lookup", content=cv2.imencode(".png", img)[1].tobytes()).json()
        assert body["candidates"][0]["place_id"] == pid and body["candidates"][0]["label"] == "dock"
    finally:
        store.set_label(pid, None)
