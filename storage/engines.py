"""Engines of a map database: one for the writer, one for readers, per backend.

SQLite: WAL, ``foreign_keys=ON``, busy timeout; the writer opens with ``BEGIN IMMEDIATE`` (takes the write lock up
front), readers with a plain deferred ``BEGIN``. PostgreSQL (psycopg): readers in ``REPEATABLE READ`` (one
snapshot per read call). A read-only store has readers only: SQLite opened as ``file:...?mode=ro`` (the library
cannot write the file) with ``query_only``, PostgreSQL sessions ``READ ONLY``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any
from urllib.parse import quote

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import URL
from sqlalchemy.pool import NullPool, StaticPool

from .records import StorageError

DEFAULT_BUSY_TIMEOUT_S = 30.0


def is_busy(exc: BaseException) -> bool:
    """A lock conflict worth retrying (SQLite busy past its timeout, PostgreSQL deadlock)."""
    msg = str(getattr(exc, "orig", exc)).lower()
    return "database is locked" in msg or "database is busy" in msg or "deadlock detected" in msg


def is_memory_sqlite(url: URL) -> bool:
    return url.get_backend_name() == "sqlite" and (not url.database or url.database == ":memory:")


def sqlite_engine(url: URL, *, writer: bool, busy_ms: int, memory: bool = False, echo: bool = False,
                  read_only: bool = False, foreign_keys: bool = True, pooled: bool = True) -> Engine:
    """An engine on a SQLite file (or the one connection of an in-memory map). ``read_only``: the file is opened
    with ``mode=ro`` (never written, never created); ``foreign_keys=False`` and ``pooled=False`` are for schema
    migrations (SQLite's table rebuild procedure needs foreign keys off, set before the transaction)."""
    kwargs: dict[str, Any] = {"connect_args": {"check_same_thread": False, "timeout": busy_ms / 1000.0}, "echo": echo}
    if read_only:
        path = os.path.abspath(url.database)
        url = url.set(database=f"file:{quote(path)}", query={"mode": "ro", "uri": "true"})
    if memory:
        kwargs["poolclass"] = StaticPool
    elif not pooled:
        kwargs["poolclass"] = NullPool
    else:
        kwargs.update(pool_size=1 if writer else 5, max_overflow=0 if writer else 10)
    engine = create_engine(url, **kwargs)

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn, _record):  # noqa: ANN001
        dbapi_conn.isolation_level = None  # we emit BEGIN ourselves (below)
        cur = dbapi_conn.cursor()
        cur.execute(f"PRAGMA busy_timeout={busy_ms}")
        cur.execute(f"PRAGMA foreign_keys={'ON' if foreign_keys else 'OFF'}")
        if read_only:
            cur.execute("PRAGMA query_only=ON")
        elif writer and not memory:
            # WAL: readers never block the writer nor the writer them. synchronous=NORMAL is safe in WAL mode:
            # a process crash (SIGKILL) loses nothing committed; only an OS crash / power cut may lose the
            # last transactions, never consistency; it saves an fsync per frame.
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn):  # noqa: ANN001
        # IMMEDIATE takes the write lock up front (waiting up to busy_timeout), so a writer never fails with
        # "database is locked" when upgrading a read transaction; readers use a plain deferred BEGIN.
        conn.exec_driver_sql("BEGIN IMMEDIATE" if writer else "BEGIN")

    return engine


def postgresql_url(url: URL) -> URL:
    """The URL with a psycopg driver (``postgresql://`` means psycopg 3 here)."""
    return url if url.get_driver_name() in ("psycopg", "psycopg2") else url.set(drivername="postgresql+psycopg")


def postgresql_read_engine(url: URL, *, echo: bool = False, read_only: bool = False) -> Engine:
    # reads see one snapshot per call (e.g. the ART meta row and its array rows of the same save)
    engine = create_engine(url, pool_pre_ping=True, pool_size=5, max_overflow=10, echo=echo,
                           isolation_level="REPEATABLE READ")
    if read_only:
        @event.listens_for(engine, "connect")
        def _read_only(dbapi_conn, _record):  # noqa: ANN001
            if hasattr(dbapi_conn, "read_only"):  # psycopg 3: applies to every transaction of the session
                dbapi_conn.read_only = True
            else:  # psycopg2
                dbapi_conn.readonly = True
    return engine


def postgresql_write_engine(url: URL, *, echo: bool = False) -> Engine:
    return create_engine(url, pool_pre_ping=True, pool_size=2, max_overflow=2, echo=echo)


@dataclass
class Engines:
    """The engines of one store (``write`` is ``read`` for an in-memory map and for a read-only store)."""

    dialect: str
    url: URL
    write: Engine
    read: Engine
    memory: bool = False

    def dispose(self) -> None:
        self.write.dispose()
        if self.read is not self.write:
            self.read.dispose()


def open_engines(url: URL, *, busy_timeout_s: float, echo: bool = False, read_only: bool = False) -> Engines:
    """The writer and reader engines of ``url``; ``StorageError`` for an unsupported backend."""
    dialect = url.get_backend_name()
    busy_ms = int(busy_timeout_s * 1000)
    if dialect == "sqlite":
        memory = is_memory_sqlite(url)
        if read_only:
            if memory:
                raise StorageError("an in-memory map cannot be opened read-only (it would be empty)")
            read = sqlite_engine(url, writer=False, busy_ms=busy_ms, echo=echo, read_only=True)
            return Engines(dialect, url, read, read)
        write = sqlite_engine(url, writer=True, busy_ms=busy_ms, memory=memory, echo=echo)
        read = write if memory else sqlite_engine(url, writer=False, busy_ms=busy_ms, echo=echo)
        return Engines(dialect, url, write, read, memory)
    if dialect == "postgresql":
        url = postgresql_url(url)
        read = postgresql_read_engine(url, echo=echo, read_only=read_only)
        return Engines(dialect, url, read if read_only else postgresql_write_engine(url, echo=echo), read)
    rendered = url.render_as_string(hide_password=True)
    raise StorageError(f"unsupported database {dialect!r} in {rendered}: use sqlite:/// or postgresql+psycopg://")
