"""Backend fixture for the storage tests: every test that takes ``db_url`` / ``store`` runs on SQLite (a temporary
file) and on PostgreSQL (a fresh database per test session on 127.0.0.1:5432, user postgres, dropped after)."""

from __future__ import annotations

import contextlib
import os
import uuid

import pytest

PG_HOST = os.environ.get("SEMSLAM_TEST_PG", "postgres@127.0.0.1:5432")


def _pg_admin():
    """An autocommit connection to a maintenance database (``postgres``, else ``test``)."""
    import psycopg

    try:
        return psycopg.connect(f"postgresql://{PG_HOST}/postgres", autocommit=True, connect_timeout=3)
    except psycopg.OperationalError:
        return psycopg.connect(f"postgresql://{PG_HOST}/test", autocommit=True, connect_timeout=3)


@pytest.fixture(scope="session")
def pg_server() -> str:
    """``postgresql+psycopg://...`` of a fresh database for this test session; skips visibly without a server."""
    name = f"semslam_test_{os.getpid()}"
    try:
        with _pg_admin() as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}"')
            conn.execute(f'CREATE DATABASE "{name}"')
    except Exception as exc:  # no server / no permission
        pytest.skip(f"PostgreSQL not reachable at {PG_HOST}: {exc}".strip())
    yield f"postgresql+psycopg://{PG_HOST}/{name}"
    with contextlib.suppress(Exception), _pg_admin() as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def _fresh_schema_url(base: str) -> str:
    """A fresh empty PostgreSQL schema in the session database, selected through the search path."""
    import psycopg

    schema = f"t_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(base.replace("+psycopg", ""), autocommit=True) as conn:
        conn.execute(f'CREATE SCHEMA "{schema}"')
    return f"{base}?options=-csearch_path%3D{schema}"


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def db_url(request, tmp_path) -> str:
    """A URL of an empty map database on each backend (PostgreSQL: an empty schema per test)."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'map.db'}"
    return _fresh_schema_url(request.getfixturevalue("pg_server"))


@pytest.fixture
def store(db_url):
    from storage import open_map_store

    s = open_map_store(db_url)
    yield s
    s.close()
