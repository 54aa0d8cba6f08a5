"""``MapStore``: the place graph database behind one interface for SQLite and PostgreSQL.

Writes go through a unit of work (``with store.write() as w:``), one database transaction per block; the
daemon opens one block per processed frame, so a crash loses at most that frame and never leaves a half-written
place. Reads are plain methods on the store (``storage.queries``), each in its own short read transaction, safe
from any thread while a writer writes (SQLite WAL readers never wait for the writer; PostgreSQL MVCC).

Ordering of changes: every write transaction first bumps the map's change counter (one row). That row lock
serialises writers (the same as SQLite's single writer, and on PostgreSQL it makes two daemons take turns per
frame, so no deadlocks between them) and gives the transaction its ``rev``. Every place / edge row the
transaction changes gets that ``rev``; since revs are handed out in commit order, a reader that has seen
everything up to ``rev`` r can catch up exactly with ``rev > r`` (``PlaceGraph.refresh``).

Opening a map brings it to this software's schema revision (``storage.migrate``); a read-only store never
creates, upgrades or writes a map.

This module: opening (``open_map_store``), the store's lifecycle and its write blocks (unit of work, batching of
blocks into transactions, commit listeners) and the operator shortcuts. The ``Writer`` of a block is in
``storage.writer``, the queries in ``storage.queries``, the engines in ``storage.engines``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from sqlalchemy.engine import make_url
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import sessionmaker

from . import statements as _sql
from .engines import DEFAULT_BUSY_TIMEOUT_S, is_memory_sqlite, open_engines
from .migrate import SOFTWARE, bring_to_head, check_complete, head, map_revision, outdated_message
from .owners import OwnerLocks
from .queries import MapReads
from .records import SchemaVersionError, StorageError
from .writer import Writer, _Batch

__all__ = ["DEFAULT_BUSY_TIMEOUT_S", "SOFTWARE", "MapStore", "Writer", "open_map_store", "open_map_store_from"]

log = logging.getLogger(__name__)


def open_map_store(
    url: str,
    *,
    create: bool = True,
    read_only: bool = False,
    keep_last_frames: int | None = None,
    busy_timeout_s: float = DEFAULT_BUSY_TIMEOUT_S,
    frames_per_transaction: int = 1,
    max_batch_delay_s: float = 1.0,
    echo: bool = False,
) -> MapStore:
    """Open (and with ``create`` make) the map at a SQLAlchemy URL, upgraded to this software's schema revision.

    ``sqlite:///path.db`` (default backend), ``sqlite://`` (in memory: one connection, calls serialised),
    ``postgresql+psycopg://user@host:port/db``. ``keep_last_frames``: the retention policy applied at the end of
    each write block to the places that got frames (keep each place's reference frame and its last N other
    frames, delete the rest with their retrieval vectors; None keeps everything). ``frames_per_transaction``:
    write blocks per database transaction (1: each block commits on its own; see ``MapStore.write``).
    ``read_only``: never creates, upgrades or writes the map (``create`` is ignored; SQLite file opened read-only,
    PostgreSQL sessions read-only; ``write()`` and the operator shortcuts raise ``StorageError``).
    Raises ``SchemaVersionError`` for a database this software cannot open (a newer schema revision, foreign
    tables; read-only: an outdated revision, with how to upgrade it) and ``StorageError`` for a missing map with
    ``create=False`` or ``read_only``, or an unusable URL.
    """
    return MapStore(url, create=create, read_only=read_only, keep_last_frames=keep_last_frames,
                    busy_timeout_s=busy_timeout_s, frames_per_transaction=frames_per_transaction,
                    max_batch_delay_s=max_batch_delay_s, echo=echo)


def open_map_store_from(section: Any, *, create: bool = True, read_only: bool = False) -> MapStore:
    """``open_map_store`` with the fields of a settings section (``service.config.StorageSettings`` or anything
    with ``database_url`` and optionally ``keep_last_frames``, ``busy_timeout_s``, ``frames_per_transaction``,
    ``max_batch_delay_s``)."""
    opts = {k: getattr(section, k) for k in ("keep_last_frames", "busy_timeout_s", "frames_per_transaction",
                                             "max_batch_delay_s") if hasattr(section, k)}
    return open_map_store(section.database_url, create=create, read_only=read_only, **opts)


class MapStore(MapReads):
    """The map database. Create with ``open_map_store``. Thread-safe: reads from any thread; writes are
    serialised (one ``write()`` block at a time per process, across processes by the database)."""

    def __init__(self, url: str, *, create: bool = True, read_only: bool = False,
                 keep_last_frames: int | None = None, busy_timeout_s: float = DEFAULT_BUSY_TIMEOUT_S,
                 frames_per_transaction: int = 1, max_batch_delay_s: float = 1.0, echo: bool = False) -> None:
        try:
            self._url = make_url(url)
        except Exception as exc:
            raise StorageError(f"not a database URL: {url!r} ({exc})") from None
        if keep_last_frames is not None and keep_last_frames < 0:
            raise StorageError(f"keep_last_frames must be >= 0 or None, got {keep_last_frames}")
        self.keep_last_frames = keep_last_frames
        if frames_per_transaction < 1 or max_batch_delay_s <= 0:
            raise StorageError("frames_per_transaction must be >= 1 and max_batch_delay_s > 0")
        self.frames_per_transaction = int(frames_per_transaction)
        self.max_batch_delay_s = float(max_batch_delay_s)
        self.read_only = bool(read_only)
        #: the schema revision the map was at when this open upgraded it (None: no upgrade; a map of semslam
        #: 0.1.0 without alembic_version counts as 0001)
        self.upgraded_from: str | None = None
        self._batch: _Batch | None = None
        if self.frames_per_transaction > 1 and is_memory_sqlite(self._url):
            raise StorageError("frames_per_transaction > 1 needs a database file (an in-memory map has one "
                               "connection for readers and the writer)")
        self._timer: threading.Timer | None = None
        self.dialect = self._url.get_backend_name()
        if self.dialect == "sqlite" and not is_memory_sqlite(self._url) and (read_only or not create) and \
                not os.path.exists(self._url.database):
            raise StorageError(f"{self.url}: no semslam map there (no such file)")
        self._busy_ms = int(busy_timeout_s * 1000)
        self._engines = open_engines(self._url, busy_timeout_s=busy_timeout_s, echo=echo, read_only=read_only)
        self._url = self._engines.url
        self._memory = self._engines.memory
        self._write_engine = self._engines.write
        self._read_engine = self._engines.read
        self._Write = sessionmaker(self._write_engine, expire_on_commit=False, autoflush=False)
        self._Read = sessionmaker(self._read_engine, expire_on_commit=False, autoflush=False)
        self._write_lock = threading.RLock()
        self._writer_thread: int | None = None
        self._stmt_cache: dict[tuple, Any] = {}
        self._place_robots: set[tuple[int, str]] = set()  # (place, robot) pairs known to be stored
        self._places_known: set[int] = set()  # places known to be stored (never deleted)
        self._robots: set[str] = set()  # robot rows known to be stored
        self._graph = None
        self._graph_lock = threading.Lock()
        self._commit_listeners: list[Callable[[int], None]] = []
        self._art_cache: dict[str, dict[str, Any]] = {}
        self._owner_locks = OwnerLocks(self)
        try:
            self._prepare(create)
        except (StorageError, SchemaVersionError):
            self.close()
            raise
        except OperationalError as exc:
            self.close()
            raise StorageError(f"cannot open map database {self.url}: {exc.orig}") from None

    # ------------------------------------------------------------------ lifecycle
    @property
    def url(self) -> str:
        """The URL with any password masked."""
        return self._url.render_as_string(hide_password=True)

    def close(self) -> None:
        """Commit a pending batch, then release the connections."""
        if self._batch is not None:
            self.flush()
        self._owner_locks.close()
        self._engines.dispose()

    def __enter__(self) -> MapStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _prepare(self, create: bool) -> None:
        # a map at head opens with a read transaction only (no write lock: `semslam export` beside a daemon)
        with self._read_engine.connect() as conn:
            found = map_revision(conn, self.url)
            if found.revision == head() and (found.stamped or self.read_only):
                check_complete(conn, self.url)
                return
        if self.read_only:
            if found.revision is None:
                raise StorageError(f"{self.url}: no semslam map there (a read-only open never creates one)")
            raise SchemaVersionError(outdated_message(self.url, found), outdated=True)
        before, changed = bring_to_head(self._engines, create=create, where=self.url, busy_ms=self._busy_ms)
        if changed and before.revision is not None:
            self.upgraded_from = before.revision

    # ------------------------------------------------------------------ writing
    @contextlib.contextmanager
    def write(self) -> Iterator[Writer]:
        """One unit of work: commits when the block ends, rolls back (and re-raises) on an exception.

        With ``frames_per_transaction`` n > 1, a block is a savepoint of a transaction shared by up to n blocks:
        it commits with the n-th block, when ``max_batch_delay_s`` has passed since the first one (a timer
        thread), or on ``flush()`` / ``close()``; a failing block rolls back alone. Until then other connections
        (readers, other processes, this store's graph view) do not see it and ``w.committed`` is False.
        Blocks are serialised within the process; across processes the database serialises them."""
        if self.read_only:
            raise StorageError(f"{self.url} is open read-only: open it without read_only=True to write")
        if self._writer_thread == threading.get_ident():
            raise StorageError("store.write() is not re-entrant: use the Writer of the enclosing block")
        committed_rev = None
        with self._write_lock:
            self._writer_thread = threading.get_ident()
            try:
                batch = self._batch
                if batch is None:
                    batch = self._batch = _Batch(self._Write())
                writer = Writer(self, batch)
                nested = batch.session.begin_nested() if self.frames_per_transaction > 1 else None
                try:
                    yield writer
                    writer._finish()
                    if nested is not None:
                        nested.commit()
                except BaseException:
                    writer._closed = True
                    self._abort_block(batch, nested)
                    raise
                writer._closed = True
                batch.add(writer)
                if batch.blocks >= self.frames_per_transaction or \
                        time.monotonic() - batch.started >= self.max_batch_delay_s:
                    committed_rev = self._commit_batch()
                elif self._timer is None:
                    self._timer = threading.Timer(self.max_batch_delay_s, self._timer_flush)
                    self._timer.daemon = True
                    self._timer.start()
            finally:
                self._writer_thread = None
        self._notify(committed_rev)

    def _abort_block(self, batch: _Batch, nested) -> None:
        if nested is not None and batch.blocks > 0:
            try:  # keep the earlier blocks of the batch
                nested.rollback()
                return
            except Exception:
                log.exception("savepoint rollback failed: dropping the uncommitted batch of %d blocks", batch.blocks)
        try:
            batch.session.rollback()
        finally:
            batch.session.close()
            self._batch = None
            self._cancel_timer()

    def _commit_batch(self) -> int | None:
        """Commit the pending batch (caller holds the write lock); returns its rev."""
        batch = self._batch
        if batch is None:
            return None
        self._batch = None
        self._cancel_timer()
        try:
            batch.session.commit()
        except BaseException:
            batch.session.rollback()
            raise
        finally:
            batch.session.close()
        for w in batch.writers:
            w._committed = True
        self._art_cache.update(batch.art)
        if len(self._place_robots) > 200_000:
            self._place_robots.clear()
        self._place_robots |= batch.place_robots
        if len(self._places_known) > 200_000:
            self._places_known.clear()
        self._places_known |= batch.places
        self._robots |= batch.robots
        return batch.rev

    def _cancel_timer(self) -> None:
        if self._timer is not None and self._timer is not threading.current_thread():
            self._timer.cancel()
        self._timer = None

    def _timer_flush(self) -> None:
        try:
            self.flush()
        except Exception:
            log.exception("committing the pending write batch failed")

    def flush(self) -> None:
        """Commit the pending batch now (a no-op with ``frames_per_transaction`` 1)."""
        if self._writer_thread == threading.get_ident():
            raise StorageError("flush() inside a write block")
        with self._write_lock:
            rev = self._commit_batch()
        self._notify(rev)

    def _notify(self, rev: int | None) -> None:
        if rev is None:
            return
        for listener in list(self._commit_listeners):
            try:
                listener(rev)
            except Exception:  # a view must never break a committed write
                log.exception("commit listener failed")

    def add_commit_listener(self, fn: Callable[[int], None]) -> None:
        """Call ``fn(rev)`` after each write transaction of this store commits (in the writer's thread)."""
        self._commit_listeners.append(fn)

    def remove_commit_listener(self, fn: Callable[[int], None]) -> None:
        with contextlib.suppress(ValueError):
            self._commit_listeners.remove(fn)

    def _upsert_stmt(self, model, keys: tuple[str, ...], update_cols: tuple[str, ...]):
        """INSERT ... ON CONFLICT (keys) DO UPDATE / NOTHING for this dialect (``statements.upsert``), cached."""
        key = (model, keys, update_cols)
        stmt = self._stmt_cache.get(key)
        if stmt is None:
            stmt = self._stmt_cache[key] = _sql.upsert(model, keys, update_cols)(self.dialect)
        return stmt

    # per-daemon state owners (storage.owners)
    def lock_owner(self, owner: str) -> bool:
        """Hold ``owner`` (ART state, patch memory) for this process until ``unlock_owner`` / ``close``; False when
        another live process holds it (PostgreSQL advisory lock; SQLite: always True)."""
        return self._owner_locks.acquire(owner)

    def unlock_owner(self, owner: str) -> None:
        self._owner_locks.release(owner)

    def copy_owner_state(self, src: str, dst: str) -> bool:
        """``dst`` starts from a copy of ``src``'s ART states and patch memory (one transaction) unless it has a
        state already; True when copied (``storage.owners.copy_owner``)."""
        from .owners import copy_owner

        with self.write() as w:
            return copy_owner(w, src, dst)

    # convenience: operator mutations as their own transactions
    def set_label(self, place_id: int, label: str | None) -> None:
        with self.write() as w:
            w.set_label(place_id, label)

    def set_note(self, place_id: int, note: str | None) -> None:
        with self.write() as w:
            w.set_note(place_id, note)

    def set_word_state(self, place_id: int, word: str, state: str | None) -> None:
        with self.write() as w:
            w.set_word_state(place_id, word, state)

    def add_operator_edge(self, src: int, dst: int, *, note: str | None = None, score: float | None = None) -> int:
        with self.write() as w:
            return w.add_edge(src, dst, "operator", score=score, note=note)

    def remove_edge(self, edge_id: int) -> None:
        with self.write() as w:
            w.remove_edge(edge_id)

    def prune(self, keep_last: int) -> list[int]:
        """Apply the retention policy to every place now; returns the deleted frame ids."""
        if keep_last < 0:
            raise StorageError(f"keep_last must be >= 0, got {keep_last}")
        with self.write() as w:
            return w._prune(None, keep_last)
