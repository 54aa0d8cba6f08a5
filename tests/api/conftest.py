"""Fixtures of the API tests: one generated map (built once per session with the real pipeline and store),
read-only queries over it, and fresh copies of it for the mutation tests."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from api.query import MapQueries
from storage import open_map_store

from .mapgen import GeneratedMap, build_map

TOKEN = "s3cret-operator-token"


class Settings:
    """Stands in for ``service.config.HttpSettings`` (duck-typed by the api layer)."""

    def __init__(self, api_token: str | None = TOKEN, max_lookup_image_bytes: int = 200_000,
                 max_lookup_image_pixels: int = 1280 * 960, host: str = "127.0.0.1", port: int = 0) -> None:
        self.api_token = api_token
        self.max_lookup_image_bytes = max_lookup_image_bytes
        self.max_lookup_image_pixels = max_lookup_image_pixels
        self.host = host
        self.port = port


@pytest.fixture(scope="session")
def map_template(tmp_path_factory) -> tuple[Path, GeneratedMap]:
    path = tmp_path_factory.mktemp("apimap") / "template.db"
    store = open_map_store(f"sqlite:///{path}")
    gen = build_map(store)
    store.close()
    gen.store = None
    return path, gen


@pytest.fixture(scope="session")
def gen(map_template) -> GeneratedMap:
    return map_template[1]


def _copy(template: Path, dst: Path) -> str:
    shutil.copy(template, dst)
    return f"sqlite:///{dst}"


@pytest.fixture(scope="module")
def ro_store(map_template, tmp_path_factory):
    """A store on a copy of the generated map that the tests of a module only read."""
    url = _copy(map_template[0], tmp_path_factory.mktemp("ro") / "map.db")
    store = open_map_store(url, create=False)
    yield store
    store.close()


@pytest.fixture
def rw_store(map_template, tmp_path):
    """A fresh copy of the generated map for one test that changes it."""
    store = open_map_store(_copy(map_template[0], tmp_path / "map.db"), create=False)
    yield store
    store.close()


@pytest.fixture(scope="module")
def ro_queries(ro_store) -> MapQueries:
    return MapQueries(ro_store, None, Settings())


@pytest.fixture
def rw_queries(rw_store) -> MapQueries:
    return MapQueries(rw_store, None, Settings())


#: the operator token as an HTTP header
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture(scope="module")
def client(ro_queries):
    """An HTTP test client of the read-only map."""
    from fastapi.testclient import TestClient

    from api.http_transport import create_app

    return TestClient(create_app(ro_queries, Settings()))


@pytest.fixture
def rw_client(rw_queries):
    """An HTTP test client of a writable copy of the map."""
    from fastapi.testclient import TestClient

    from api.http_transport import create_app

    return TestClient(create_app(rw_queries, Settings()))
