"""The query layer on PostgreSQL: the generated map written to a fresh database on 127.0.0.1:5432, then read,
exported and edited through HTTP and Zenoh, with the same answers as on SQLite."""

from __future__ import annotations

import contextlib
import os

import networkx as nx
import pytest
from fastapi.testclient import TestClient

from api.http_transport import create_app
from api.query import MapQueries
from storage import open_map_store

from .conftest import TOKEN, Settings
from .mapgen import build_map
from .test_api_zenoh import Pair

pytestmark = pytest.mark.postgres

PG_HOST = os.environ.get("SEMSLAM_TEST_PG", "postgres@127.0.0.1:5432")


@pytest.fixture(scope="module")
def pg_url():
    import psycopg

    name = f"semslam_api_test_{os.getpid()}"
    try:
        with psycopg.connect(f"postgresql://{PG_HOST}/postgres", autocommit=True, connect_timeout=3) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}"')
            conn.execute(f'CREATE DATABASE "{name}"')
    except Exception as exc:  # noqa: BLE001 - no server
        pytest.skip(f"PostgreSQL not reachable at {PG_HOST}: {exc}")
    yield f"postgresql+psycopg://{PG_HOST}/{name}"
    with contextlib.suppress(Exception), psycopg.connect(f"postgresql://{PG_HOST}/postgres",
                                                         autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def test_queries_on_postgres(pg_url):
    store = open_map_store(pg_url)
    try:
        gen = build_map(store, frames=20)
        q = MapQueries(store, None, Settings())
        c = TestClient(create_app(q))
        places = c.get("/api/v1/places").json()
        assert [p["id"] for p in places["places"]] == gen.places
        d = c.get(f"/api/v1/places/{gen.places[0]}").json()
        assert d["label"] == "kitchen" and {n["kind"] for n in d["neighbours"]} == {"traversal", "revisit"}
        g = nx.node_link_graph(c.get("/api/v1/graph").json(), edges="edges")
        assert g.number_of_nodes() == len(gen.places)
        assert c.get(f"/api/v1/places/{gen.places[1]}/reconstruction.png").status_code == 200
        assert c.get("/api/v1/places/99999").json()["error"] == "not_found"
        r = c.put(f"/api/v1/places/{gen.places[1]}/label", json={"label": "pg"},
                  headers={"Authorization": f"Bearer {TOKEN}"})
        assert r.status_code == 200 and store.get_place(gen.places[1]).label == "pg"
        pair = Pair(q, workers=1)
        try:
            assert pair.ok(f"semslam/v1/map/places/{gen.places[1]}") == c.get(
                f"/api/v1/places/{gen.places[1]}").json()
        finally:
            pair.close()
    finally:
        store.close()
