"""The viewer's HTTP reads over the generated map: robots, a robot's track (checked against the frames the map
was built from), a place's frames page by page, frame thumbnails, and their errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from api.http_transport import create_app

from .conftest import Settings


@pytest.fixture(scope="module")
def client(ro_queries):
    return TestClient(create_app(ro_queries, Settings()))


def test_robots_and_track(client, gen):
    r = client.get("/api/v1/robots").json()
    assert [(x["id"], x["places"]) for x in r["robots"]] == [("r1", len(gen.places))]
    steps = client.get("/api/v1/robots/r1/track").json()["steps"]
    runs = []
    for p in gen.frame_places:
        if not runs or runs[-1][0] != p:
            runs.append([p, 0])
        runs[-1][1] += 1
    assert [(s["place_id"], s["frames"]) for s in steps] == [tuple(x) for x in runs]
    assert all(s["first_seen"] <= s["last_seen"] for s in steps)
    t_mid = steps[len(steps) // 2]["first_seen"]
    later = client.get(f"/api/v1/robots/r1/track?since={t_mid}").json()["steps"]
    assert later[0]["first_seen"] >= t_mid and len(later) < len(steps)
    assert client.get("/api/v1/robots/nobody/track").status_code == 404
    assert client.get("/api/v1/robots/a%2Fb/track").status_code in (400, 404)
    assert client.get("/api/v1/robots/r1/track?since=nan").status_code == 400


def test_frames_pages_and_thumbnails(client, gen):
    place = gen.places[0]
    mine = [f for f, p in zip(gen.frames, gen.frame_places, strict=True) if p == place]
    page = client.get(f"/api/v1/places/{place}/frames?limit=2").json()
    assert page["total"] == len(mine) and [f["id"] for f in page["frames"]] == mine[:2]
    rest = client.get(f"/api/v1/places/{place}/frames?limit=200&offset=2").json()
    assert [f["id"] for f in rest["frames"]] == mine[2:]
    r = client.get(f"/api/v1/frames/{mine[0]}/thumbnail")
    assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg"
    assert cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR).shape == (120, 160, 3)
    assert client.get("/api/v1/places/999999/frames").status_code == 404
    assert client.get("/api/v1/frames/999999/thumbnail").json()["error"] == "not_found"
    assert client.get(f"/api/v1/places/{place}/frames?limit=0").status_code == 400
    assert client.get(f"/api/v1/places/{place}/frames?bogus=1").status_code == 400
