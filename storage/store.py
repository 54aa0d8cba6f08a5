"""``MapStore``: the place graph database behind one interface for SQLite and PostgreSQL.

Writes go through a unit of work (``with store.write() as w:``), one database transaction per block; the
daemon opens one block per processed frame, so a crash loses at most that frame and never leaves a half-written
place. Reads are plain methods on the store, each in its own short read transaction, safe from any thread
while a writer writes (SQLite WAL readers never wait for the writer; PostgreSQL MVCC).

Ordering of changes: every write transaction first bumps the map's change counter (one row). That row lock
serialises writers (the same as SQLite's single writer, and on PostgreSQL it makes two daemons take turns per
frame, so no deadlocks between them) and gives the transaction its ``rev``. Every place / edge row the
transaction changes gets that ``rev``; since revs are handed out in commit order, a reader that has seen
everything up to ``rev`` r can catch up exactly with ``rev > r`` (``PlaceGraph.refresh``).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np
from sqlalchemy import Engine, case, create_engine, delete, event, func, inspect, select, text, update
from sqlalchemy.engine import make_url
from sqlalchemy.exc import DBAPIError, OperationalError
from sqlalchemy.orm import Session as OrmSession
from sqlalchemy.orm import sessionmaker, undefer
from sqlalchemy.pool import StaticPool

from . import schema as S  # noqa: N812  (S.Place, S.Frame, ... read like the tables)
from .records import (
    EdgeRecord,
    FrameRecord,
    NotFoundError,
    PatchEntry,
    PlaceRecord,
    RobotState,
    SchemaVersionError,
    SessionRecord,
    StorageError,
)
from .state_codec import join_state, split_state

log = logging.getLogger(__name__)

SOFTWARE = "semslam 0.1.0"
DEFAULT_BUSY_TIMEOUT_S = 30.0
_READ_RETRIES = 5
_SKELETON = "\0skeleton"  # key of the saved JSON skeleton in the per-owner ART cache (no array has this name)


def open_map_store(
    url: str,
    *,
    create: bool = True,
    keep_last_frames: int | None = None,
    busy_timeout_s: float = DEFAULT_BUSY_TIMEOUT_S,
    frames_per_transaction: int = 1,
    max_batch_delay_s: float = 1.0,
    echo: bool = False,
) -> MapStore:
    """Open (and with ``create`` make) the map at a SQLAlchemy URL.

    ``sqlite:///path.db`` (default backend), ``sqlite://`` (in memory: one connection, calls serialised),
    ``postgresql+psycopg://user@host:port/db``. ``keep_last_frames``: the retention policy applied at the end of
    each write block to the places that got frames (keep each place's reference frame and its last N other
    frames, delete the rest with their retrieval vectors; None keeps everything). ``frames_per_transaction``:
    write blocks per database transaction (1: each block commits on its own; see ``MapStore.write``).
    Raises ``SchemaVersionError`` for a database made by an incompatible version and ``StorageError`` for a
    missing map with ``create=False`` or an unusable URL.
    """
    return MapStore(url, create=create, keep_last_frames=keep_last_frames, busy_timeout_s=busy_timeout_s,
                    frames_per_transaction=frames_per_transaction, max_batch_delay_s=max_batch_delay_s, echo=echo)


def open_map_store_from(section: Any, *, create: bool = True) -> MapStore:
    """``open_map_store`` with the fields of a settings section (``service.config.StorageSettings`` or anything
    with ``database_url`` and optionally ``keep_last_frames``, ``busy_timeout_s``, ``frames_per_transaction``,
    ``max_batch_delay_s``)."""
    opts = {k: getattr(section, k) for k in ("keep_last_frames", "busy_timeout_s", "frames_per_transaction",
                                             "max_batch_delay_s") if hasattr(section, k)}
    return open_map_store(section.database_url, create=create, **opts)


def _is_busy(exc: BaseException) -> bool:
    msg = str(getattr(exc, "orig", exc)).lower()
    return "database is locked" in msg or "database is busy" in msg or "deadlock detected" in msg


def _sqlite_engine(url, *, writer: bool, busy_ms: int, memory: bool, echo: bool) -> Engine:
    kwargs: dict[str, Any] = {"connect_args": {"check_same_thread": False, "timeout": busy_ms / 1000.0}, "echo": echo}
    if memory:
        kwargs["poolclass"] = StaticPool
    else:
        kwargs.update(pool_size=1 if writer else 5, max_overflow=0 if writer else 10)
    engine = create_engine(url, **kwargs)

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn, _record):  # noqa: ANN001
        dbapi_conn.isolation_level = None  # we emit BEGIN ourselves (below)
        cur = dbapi_conn.cursor()
        cur.execute(f"PRAGMA busy_timeout={busy_ms}")
        cur.execute("PRAGMA foreign_keys=ON")
        if writer and not memory:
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


class MapStore:
    """The map database. Create with ``open_map_store``. Thread-safe: reads from any thread; writes are
    serialised (one ``write()`` block at a time per process, across processes by the database)."""

    def __init__(self, url: str, *, create: bool = True, keep_last_frames: int | None = None,
                 busy_timeout_s: float = DEFAULT_BUSY_TIMEOUT_S, frames_per_transaction: int = 1,
                 max_batch_delay_s: float = 1.0, echo: bool = False) -> None:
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
        self._batch: _Batch | None = None
        if self.frames_per_transaction > 1 and self._url.get_backend_name() == "sqlite" and \
                (not self._url.database or self._url.database == ":memory:"):
            raise StorageError("frames_per_transaction > 1 needs a database file (an in-memory map has one "
                               "connection for readers and the writer)")
        self._timer: threading.Timer | None = None
        self.dialect = self._url.get_backend_name()
        self._memory = False
        busy_ms = int(busy_timeout_s * 1000)
        if self.dialect == "sqlite":
            db = self._url.database
            self._memory = not db or db == ":memory:"
            self._write_engine = _sqlite_engine(self._url, writer=True, busy_ms=busy_ms, memory=self._memory,
                                                echo=echo)
            self._read_engine = (self._write_engine if self._memory else
                                 _sqlite_engine(self._url, writer=False, busy_ms=busy_ms, memory=False, echo=echo))
        elif self.dialect == "postgresql":
            if self._url.get_driver_name() not in ("psycopg", "psycopg2"):
                self._url = self._url.set(drivername="postgresql+psycopg")
            self._write_engine = create_engine(self._url, pool_pre_ping=True, pool_size=2, max_overflow=2, echo=echo)
            # reads see one snapshot per call (e.g. the ART meta row and its array rows of the same save)
            self._read_engine = create_engine(self._url, pool_pre_ping=True, pool_size=5, max_overflow=10, echo=echo,
                                              isolation_level="REPEATABLE READ")
        else:
            raise StorageError(f"unsupported database {self.dialect!r} in {self.url}: use sqlite:/// or "
                               "postgresql+psycopg://")
        self._Write = sessionmaker(self._write_engine, expire_on_commit=False, autoflush=False)
        self._Read = sessionmaker(self._read_engine, expire_on_commit=False, autoflush=False)
        self._write_lock = threading.RLock()
        self._writer_thread: int | None = None
        self._stmt_cache: dict[tuple, Any] = {}
        self._place_robots: set[tuple[int, str]] = set()  # (place, robot) pairs known to be stored
        self._robots: set[str] = set()  # robot rows known to be stored
        self._graph = None
        self._graph_lock = threading.Lock()
        self._commit_listeners: list[Callable[[int], None]] = []
        self._art_cache: dict[str, dict[str, Any]] = {}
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
        self._write_engine.dispose()
        if self._read_engine is not self._write_engine:
            self._read_engine.dispose()

    def __enter__(self) -> MapStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _prepare(self, create: bool) -> None:
        # an existing map opens with a read transaction only (no write lock: `semslam export` beside a daemon)
        with self._read_engine.connect() as conn:
            if self._check_schema(conn):
                return
        with self._write_engine.begin() as conn:
            if self.dialect == "postgresql":  # two daemons opening a fresh database at once: one creates it
                conn.execute(text("SELECT pg_advisory_xact_lock(7412093)"))
            if self._check_schema(conn):
                return
            if not create:
                raise StorageError(f"{self.url}: no semslam map there (open with create=True to make one)")
            S.Base.metadata.create_all(conn)
            conn.execute(S.SchemaVersion.__table__.insert().values(
                version=S.SCHEMA_VERSION, created_at=time.time(), software=SOFTWARE))
            conn.execute(S.ChangeCounter.__table__.insert().values(id=1, value=0))

    def _check_schema(self, conn) -> bool:
        """True for a map of this schema version, False for no map; raises for anything else."""
        names = set(inspect(conn).get_table_names())
        ours = set(S.TABLES)
        if "schema_version" in names:
            versions = [r[0] for r in conn.execute(select(S.SchemaVersion.version))]
            if versions != [S.SCHEMA_VERSION]:
                found = max(versions) if versions else "none"
                raise SchemaVersionError(
                    f"{self.url}: map schema version {found}, but this software ({SOFTWARE}) reads version "
                    f"{S.SCHEMA_VERSION} only; open it with a matching semslam version (no migration from "
                    f"{found} to {S.SCHEMA_VERSION} exists)")
            missing = ours - names
            if missing:
                raise SchemaVersionError(f"{self.url}: schema version {S.SCHEMA_VERSION} but tables "
                                         f"{sorted(missing)} are missing: damaged map")
            return True
        if names & ours:
            raise SchemaVersionError(f"{self.url}: has tables {sorted(names & ours)} but no schema_version "
                                     "table: not a map this software made")
        return False

    # ------------------------------------------------------------------ writing
    @contextlib.contextmanager
    def write(self) -> Iterator[Writer]:
        """One unit of work: commits when the block ends, rolls back (and re-raises) on an exception.

        With ``frames_per_transaction`` n > 1, a block is a savepoint of a transaction shared by up to n blocks:
        it commits with the n-th block, when ``max_batch_delay_s`` has passed since the first one (a timer
        thread), or on ``flush()`` / ``close()``; a failing block rolls back alone. Until then other connections
        (readers, other processes, this store's graph view) do not see it and ``w.committed`` is False.
        Blocks are serialised within the process; across processes the database serialises them."""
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
        key = (model, keys, update_cols)
        stmt = self._stmt_cache.get(key)
        if stmt is None:
            if self.dialect == "postgresql":
                from sqlalchemy.dialects.postgresql import insert
            else:
                from sqlalchemy.dialects.sqlite import insert
            stmt = insert(model)
            if update_cols:
                stmt = stmt.on_conflict_do_update(index_elements=list(keys),
                                                  set_={c: getattr(stmt.excluded, c) for c in update_cols})
            else:
                stmt = stmt.on_conflict_do_nothing(index_elements=list(keys))
            self._stmt_cache[key] = stmt
        return stmt

    # convenience: operator mutations as their own transactions
    def set_label(self, place_id: int, label: str | None) -> None:
        with self.write() as w:
            w.set_label(place_id, label)

    def set_note(self, place_id: int, note: str | None) -> None:
        with self.write() as w:
            w.set_note(place_id, note)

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

    # ------------------------------------------------------------------ reading
    @contextlib.contextmanager
    def _reading(self) -> Iterator[OrmSession]:
        if self._memory and self._writer_thread == threading.get_ident():
            raise StorageError("an in-memory map cannot be read inside a write block (one shared connection)")
        lock = self._write_lock if self._memory else contextlib.nullcontext()
        with lock, self._Read() as s:
            yield s

    def _read(self, fn: Callable[[OrmSession], Any]) -> Any:
        """Run ``fn`` in a read transaction; retry when SQLite reports busy past the busy timeout (WAL recovery)."""
        for attempt in range(_READ_RETRIES):
            try:
                with self._reading() as s:
                    return fn(s)
            except (OperationalError, DBAPIError) as exc:
                if not _is_busy(exc) or attempt == _READ_RETRIES - 1:
                    raise
                time.sleep(0.05 * (attempt + 1))
        raise AssertionError("unreachable")

    def schema_version(self) -> int:
        return self._read(lambda s: s.scalar(select(func.max(S.SchemaVersion.version))))

    def current_rev(self) -> int:
        """The change counter: every committed write transaction so far has ``rev <= current_rev()``."""
        return self._read(lambda s: int(s.scalar(select(S.ChangeCounter.value).where(S.ChangeCounter.id == 1))))

    def get_place(self, place_id: int) -> PlaceRecord:
        def q(s: OrmSession) -> PlaceRecord:
            p = s.get(S.Place, place_id)
            if p is None:
                raise NotFoundError(f"no place {place_id}")
            robots = tuple(sorted(s.scalars(select(S.PlaceRobot.robot_id).where(S.PlaceRobot.place_id == place_id))))
            return _place_record(p, robots)
        return self._read(q)

    def list_places(self, *, robot: str | None = None, label: str | None = None, since: float | None = None,
                    until: float | None = None, limit: int | None = None, offset: int = 0,
                    newest_first: bool = False) -> list[PlaceRecord]:
        """Places by id (or by last seen, newest first). ``robot``: seen by that robot; ``label``: exact operator
        label; ``since`` / ``until``: seen at some time in [since, until] (last_seen >= since, first_seen <= until).
        """
        def q(s: OrmSession) -> list[PlaceRecord]:
            stmt = _place_filter(select(S.Place), robot, label, since, until)
            stmt = stmt.order_by(S.Place.last_seen.desc(), S.Place.id.desc()) if newest_first else \
                stmt.order_by(S.Place.id)
            stmt = stmt.offset(offset)
            if limit is not None:
                stmt = stmt.limit(limit)
            places = list(s.scalars(stmt))
            robots = _robots_of(s, [p.id for p in places])
            return [_place_record(p, robots.get(p.id, ())) for p in places]
        return self._read(q)

    def count_places(self, *, robot: str | None = None, label: str | None = None, since: float | None = None,
                     until: float | None = None) -> int:
        def q(s: OrmSession) -> int:
            stmt = _place_filter(select(func.count()).select_from(S.Place), robot, label, since, until)
            return int(s.scalar(stmt))
        return self._read(q)

    def get_frame(self, frame_id: int, *, vectors: bool = True, thumbnail: bool = True) -> FrameRecord:
        def q(s: OrmSession) -> FrameRecord:
            f = s.get(S.Frame, frame_id)
            if f is None:
                raise NotFoundError(f"no frame {frame_id}")
            vec = _vectors_of(s, [frame_id]).get(frame_id, {}) if vectors else {}
            return _frame_record(f, vec, thumbnail)
        return self._read(q)

    def frames_of_place(self, place_id: int, *, limit: int | None = None, newest_first: bool = True,
                        vectors: bool = False, thumbnail: bool = False) -> list[FrameRecord]:
        def q(s: OrmSession) -> list[FrameRecord]:
            stmt = select(S.Frame).where(S.Frame.place_id == place_id)
            if thumbnail:
                stmt = stmt.options(undefer(S.Frame.thumbnail))
            stmt = stmt.order_by(S.Frame.id.desc() if newest_first else S.Frame.id)
            if limit is not None:
                stmt = stmt.limit(limit)
            frames = list(s.scalars(stmt))
            vec = _vectors_of(s, [f.id for f in frames]) if vectors else {}
            return [_frame_record(f, vec.get(f.id, {}), thumbnail) for f in frames]
        return self._read(q)

    def get_thumbnail(self, frame_id: int) -> tuple[bytes, str] | None:
        """(bytes, media type) of a frame's thumbnail, None when it has none; NotFoundError for an unknown frame."""
        def q(s: OrmSession):
            row = s.execute(select(S.Frame.thumbnail, S.Frame.thumbnail_type).where(S.Frame.id == frame_id)).first()
            if row is None:
                raise NotFoundError(f"no frame {frame_id}")
            return None if row[0] is None else (bytes(row[0]), row[1] or "image/jpeg")
        return self._read(q)

    def iter_retrieval_vectors(self, channel: str, *, batch: int = 20000) -> Iterator[tuple[int, int, bytes]]:
        """(frame_id, place_id, vector bytes) of every kept frame that has ``channel``, by frame id; streamed in
        batches (keyset pagination: each batch is its own short read, so a running writer is never held up)."""
        last = -1
        while True:
            def q(s: OrmSession, after: int = last):
                stmt = (select(S.FrameVector.frame_id, S.Frame.place_id, S.FrameVector.data)
                        .join(S.Frame, S.Frame.id == S.FrameVector.frame_id)
                        .where(S.FrameVector.channel == channel, S.FrameVector.frame_id > after)
                        .order_by(S.FrameVector.frame_id).limit(batch))
                return _raw_rows(s.connection(), stmt)
            rows = self._read(q)
            for fid, pid, data in rows:
                yield int(fid), int(pid), bytes(data)
            if len(rows) < batch:
                return
            last = rows[-1][0]

    def retrieval_channels(self) -> list[str]:
        return self._read(lambda s: sorted(s.scalars(select(S.FrameVector.channel).distinct())))

    def get_edge(self, edge_id: int) -> EdgeRecord:
        def q(s: OrmSession) -> EdgeRecord:
            e = s.get(S.Edge, edge_id)
            if e is None:
                raise NotFoundError(f"no edge {edge_id}")
            return _edge_record(e)
        return self._read(q)

    def list_edges(self, *, place_id: int | None = None, kind: str | None = None,
                   include_removed: bool = False, limit: int | None = None, offset: int = 0) -> list[EdgeRecord]:
        """Edges by id; ``place_id``: edges touching that place (either end)."""
        def q(s: OrmSession) -> list[EdgeRecord]:
            stmt = select(S.Edge)
            if place_id is not None:
                stmt = stmt.where((S.Edge.lo == place_id) | (S.Edge.hi == place_id))
            if kind is not None:
                stmt = stmt.where(S.Edge.kind == kind)
            if not include_removed:
                stmt = stmt.where(S.Edge.removed.is_(False))
            stmt = stmt.order_by(S.Edge.id).offset(offset)
            if limit is not None:
                stmt = stmt.limit(limit)
            return [_edge_record(e) for e in s.scalars(stmt)]
        return self._read(q)

    def robot_state(self, robot_id: str) -> RobotState | None:
        def q(s: OrmSession):
            r = s.get(S.Robot, robot_id)
            return None if r is None else _robot_state(r)
        return self._read(q)

    def list_robots(self) -> list[RobotState]:
        return self._read(lambda s: [_robot_state(r) for r in s.scalars(select(S.Robot).order_by(S.Robot.id))])

    def list_sessions(self, robot_id: str | None = None) -> list[SessionRecord]:
        def q(s: OrmSession):
            stmt = select(S.Session).order_by(S.Session.id)
            if robot_id is not None:
                stmt = stmt.where(S.Session.robot_id == robot_id)
            return [SessionRecord(x.id, x.robot_id, x.started, x.ended) for x in s.scalars(stmt)]
        return self._read(q)

    def load_art_state(self, owner: str = "default") -> dict[str, Any] | None:
        """The last saved Fuzzy ART state of ``owner`` (exactly as saved), None if none was saved."""
        def q(s: OrmSession):
            meta = s.get(S.ArtMeta, owner)
            if meta is None:
                return None
            blocks: dict[str, list[bytes]] = {}
            rows = s.execute(select(S.ArtRow.name, S.ArtRow.data).where(S.ArtRow.owner == owner)
                             .order_by(S.ArtRow.name, S.ArtRow.row))
            for name, data in rows:
                blocks.setdefault(name, []).append(bytes(data))
            return join_state(meta.state, blocks)
        return self._read(q)

    def load_patch_memory(self, owner: str = "default") -> dict[int, PatchEntry]:
        """Long-term memory of ``owner``: category -> its best-fit patch."""
        def q(s: OrmSession):
            rows = s.scalars(select(S.PatchMemoryRow).where(S.PatchMemoryRow.owner == owner)
                             .order_by(S.PatchMemoryRow.category))
            return {r.category: _patch_entry(r) for r in rows}
        return self._read(q)

    def stats(self) -> dict[str, int]:
        def q(s: OrmSession):
            def n(model, *where):
                return int(s.scalar(select(func.count()).select_from(model).where(*where)))
            return {"places": n(S.Place), "frames": n(S.Frame), "edges": n(S.Edge, S.Edge.removed.is_(False)),
                    "robots": n(S.Robot), "sessions": n(S.Session), "patches": n(S.PatchMemoryRow),
                    "rev": int(s.scalar(select(S.ChangeCounter.value)))}
        return self._read(q)

    #: column order of the rows ``change_rows`` returns (the place row ends with its robots tuple)
    PLACE_COLUMNS = ("id", "first_seen", "last_seen", "visit_count", "reference_frame_id", "label", "note",
                     "created_by", "rev", "robots")
    EDGE_COLUMNS = ("id", "src", "dst", "kind", "score", "robot_id", "created_at", "updated_at", "count", "note",
                    "removed", "rev")

    def change_rows(self, rev: int, upto: int | None = None) -> tuple[list[tuple], list[tuple], int]:
        """``changes_since`` as plain tuples (``PLACE_COLUMNS`` / ``EDGE_COLUMNS``): the fast path of a
        100k-place graph load."""
        def q(orm: OrmSession):
            conn = orm.connection()
            top = upto if upto is not None else int(conn.scalar(select(S.ChangeCounter.value)))
            P, E, PR = S.Place, S.Edge, S.PlaceRobot
            rows = _raw_rows(conn, select(P.id, P.first_seen, P.last_seen, P.visit_count, P.reference_frame_id,
                                          P.label, P.note, P.created_by, P.rev)
                             .where(P.rev > rev, P.rev <= top).order_by(P.id))
            if rev <= 0:  # full load: all of place_robot in one go
                robots: dict[int, list[str]] = {}
                for pid, rid in _raw_rows(conn, select(PR.place_id, PR.robot_id)):
                    robots.setdefault(pid, []).append(rid)
                robots_t = {k: tuple(sorted(v)) if len(v) > 1 else tuple(v) for k, v in robots.items()}
            else:
                robots_t = _robots_of(orm, [r[0] for r in rows])
            places = [(*r, robots_t.get(r[0], ())) for r in rows]
            edges = [(*r[:10], bool(r[10]), r[11]) for r in _raw_rows(conn, select(
                E.id, E.src, E.dst, E.kind, E.score, E.robot_id, E.created_at, E.updated_at, E.count, E.note,
                E.removed, E.rev).where(E.rev > rev, E.rev <= top).order_by(E.id))]
            return places, edges, top
        return self._read(q)

    def changes_since(self, rev: int, upto: int | None = None
                      ) -> tuple[list[PlaceRecord], list[EdgeRecord], int]:
        """Places and edges (removed ones included) changed by transactions with ``rev < r <= upto``.
        ``upto`` defaults to the current change counter, read first (in the same snapshot): all transactions
        up to it are committed, so calling again with the returned high-water mark misses nothing.
        Returns (places, edges, upto)."""
        places, edges, top = self.change_rows(rev, upto)
        return ([PlaceRecord(**dict(zip(self.PLACE_COLUMNS, r, strict=True))) for r in places],
                [EdgeRecord(**dict(zip(self.EDGE_COLUMNS, r[:10], strict=True)), removed=bool(r[10]), rev=r[11])
                 for r in edges], top)

    def graph(self):
        """The in-memory networkx view of the place graph (one per store, loaded on first call, kept current
        with this store's own writes; call ``.refresh()`` to see other processes' writes)."""
        with self._graph_lock:
            if self._graph is None:
                from .graph import PlaceGraph

                self._graph = PlaceGraph(self, follow=True)
            return self._graph


class _Batch:
    """The open transaction of one or more ``write()`` blocks."""

    def __init__(self, session: OrmSession) -> None:
        self.session = session
        self.rev: int | None = None
        self.blocks = 0
        self.started = time.monotonic()
        self.art: dict[str, dict[str, Any]] = {}
        self.place_robots: set[tuple[int, str]] = set()
        self.robots: set[str] = set()
        self.writers: list[Writer] = []

    def add(self, w: Writer) -> None:
        self.blocks += 1
        self.rev = w.rev if w.rev is not None else self.rev
        self.art.update(w._art_pending)
        self.place_robots |= w._place_robots_new
        self.robots |= w._robots_new
        self.writers.append(w)


class Writer:
    """The unit of work of one ``store.write()`` block. Not thread-safe: use it from the thread that opened it.

    Methods raise ``NotFoundError`` for unknown ids and ``ValueError`` for invalid arguments; either aborts the
    whole block (nothing of it is committed) unless the caller catches it inside the block.
    """

    def __init__(self, store: MapStore, batch: _Batch) -> None:
        self._store = store
        self._batch = batch
        self._s = batch.session
        self.rev: int | None = batch.rev  # set: an earlier block of this transaction bumped the counter
        self.pruned: list[int] = []  # frame ids deleted by the retention policy in this transaction
        self._frame_places: set[int] = set()
        self._art_pending: dict[str, dict[str, Any]] = {}
        self._place_robots_new: set[tuple[int, str]] = set()
        self._robot_updates: dict[str, dict[str, Any]] = {}
        self._robots_new: set[str] = set()
        self._closed = False
        self._committed = False

    @property
    def committed(self) -> bool:
        return self._committed

    def _begin(self) -> int:
        if self._closed:
            raise StorageError("write block already ended")
        if self.rev is None:
            self.rev = int(self._s.execute(
                update(S.ChangeCounter).where(S.ChangeCounter.id == 1)
                .values(value=S.ChangeCounter.value + 1).returning(S.ChangeCounter.value)).scalar_one())
        return self.rev

    def _finish(self) -> None:
        self._write_robot_updates()
        keep = self._store.keep_last_frames
        if keep is not None and self._frame_places:
            self.pruned.extend(self._prune(sorted(self._frame_places), keep))
        self._s.flush()

    def _upsert(self, model, values: list[dict[str, Any]], keys: list[str], update_cols: list[str] | None) -> None:
        """INSERT ... ON CONFLICT (keys) DO UPDATE / NOTHING, as an executemany of one cached statement."""
        if not values:
            return
        self._s.execute(self._store._upsert_stmt(model, tuple(keys), tuple(update_cols or ())), values)

    def _ensure_robot(self, robot_id: str, stamp: float) -> dict[str, Any]:
        """Make sure the robot row exists; returns its pending update (written once, at the end of the block)."""
        if not isinstance(robot_id, str) or not robot_id or len(robot_id) > 128:
            raise ValueError(f"robot id must be a non-empty string of at most 128 characters, got {robot_id!r}")
        u = self._robot_updates.get(robot_id)
        if u is None:
            if robot_id not in self._store._robots and robot_id not in self._batch.robots:
                # insert-or-nothing: another process may be adding the same robot; rows are never deleted
                self._upsert(S.Robot, [{"id": robot_id, "first_seen": stamp, "last_seen": stamp}], ["id"], None)
                self._robots_new.add(robot_id)
            u = self._robot_updates[robot_id] = {"last_seen": stamp}
        u["last_seen"] = max(u["last_seen"], stamp)
        return u

    def _write_robot_updates(self) -> None:
        R = S.Robot
        for robot_id, u in self._robot_updates.items():
            values: dict[str, Any] = {k: v for k, v in u.items() if k != "last_seen"}
            values["last_seen"] = case((R.last_seen < u["last_seen"], u["last_seen"]), else_=R.last_seen)
            self._s.execute(update(R).where(R.id == robot_id).values(**values))
        self._robot_updates.clear()

    def _place(self, place_id: int) -> S.Place:
        p = self._s.get(S.Place, place_id)
        if p is None:
            raise NotFoundError(f"no place {place_id}")
        return p

    # -- robots / sessions
    def begin_session(self, robot_id: str, started: float | None = None) -> int:
        self._begin()
        started = time.time() if started is None else float(started)
        robot = self._ensure_robot(robot_id, started)
        sess = S.Session(robot_id=robot_id, started=started)
        self._s.add(sess)
        self._s.flush()
        robot["last_session_id"] = sess.id
        return sess.id

    def end_session(self, session_id: int, ended: float | None = None) -> None:
        self._begin()
        sess = self._s.get(S.Session, session_id)
        if sess is None:
            raise NotFoundError(f"no session {session_id}")
        sess.ended = time.time() if ended is None else float(ended)

    # -- places
    def add_place(self, robot_id: str, stamp: float, *, label: str | None = None) -> int:
        """A new place first seen by ``robot_id`` at ``stamp`` (visit count 1, no reference frame yet)."""
        rev = self._begin()
        stamp = float(stamp)
        robot = self._ensure_robot(robot_id, stamp)
        p = S.Place(first_seen=stamp, last_seen=stamp, visit_count=1, created_by=robot_id, label=label, rev=rev)
        self._s.add(p)
        self._s.flush()
        self._upsert(S.PlaceRobot, [{"place_id": p.id, "robot_id": robot_id}], ["place_id", "robot_id"], None)
        self._place_robots_new.add((p.id, robot_id))
        robot["last_place_id"] = p.id
        return p.id

    def touch_place(self, place_id: int, stamp: float, *, robot_id: str | None = None, visit: bool = False) -> None:
        """The robot is (still) at the place: extend last seen; ``visit=True`` counts a new visit (a revisit)."""
        rev = self._begin()
        p = self._place(place_id)
        stamp = float(stamp)
        p.last_seen = max(p.last_seen, stamp)
        p.first_seen = min(p.first_seen, stamp)
        if visit:
            p.visit_count += 1
        p.rev = rev
        if robot_id is not None:
            robot = self._ensure_robot(robot_id, stamp)
            robot["last_place_id"] = place_id
            key = (place_id, robot_id)
            # place_robot rows are never deleted, so a remembered pair needs no statement
            if key not in self._store._place_robots and key not in self._batch.place_robots:
                self._upsert(S.PlaceRobot, [{"place_id": place_id, "robot_id": robot_id}], ["place_id", "robot_id"],
                             None)
                self._place_robots_new.add((place_id, robot_id))

    def set_reference_frame(self, place_id: int, frame_id: int) -> None:
        """The place's reference frame (thesis 4.1.1); it must be a frame of that place. Never pruned."""
        rev = self._begin()
        p = self._place(place_id)
        f = self._s.get(S.Frame, frame_id)
        if f is None:
            raise NotFoundError(f"no frame {frame_id}")
        if f.place_id != place_id:
            raise ValueError(f"frame {frame_id} belongs to place {f.place_id}, not {place_id}")
        p.reference_frame_id = frame_id
        p.rev = rev

    def set_label(self, place_id: int, label: str | None) -> None:
        rev = self._begin()
        if label is not None and len(label) > 256:
            raise ValueError("label longer than 256 characters")
        p = self._place(place_id)
        p.label = label or None
        p.rev = rev

    def set_note(self, place_id: int, note: str | None) -> None:
        rev = self._begin()
        p = self._place(place_id)
        p.note = note or None
        p.rev = rev

    # -- frames
    def add_frame(self, frame: FrameRecord) -> int:
        """Store a kept frame (its retrieval vectors in ``frame_vector``); returns the frame id. Also moves the
        robot's "last" pointers (place, frame, seq, session) so a restarted writer can continue."""
        self._begin()
        if frame.kind not in S.FRAME_KINDS:
            raise ValueError(f"frame kind must be one of {S.FRAME_KINDS}, got {frame.kind!r}")
        place = self._place(frame.place_id)
        stamp = float(frame.stamp)
        robot = self._ensure_robot(frame.robot_id, stamp)
        grid = frame.category_grid
        rows = cols = None
        grid_bytes = None
        if grid is not None:
            g = np.asarray(grid)
            if g.ndim != 2 or g.dtype.kind not in "iu":
                raise ValueError(f"category grid must be a 2-D integer array, got {g.dtype} {g.shape}")
            rows, cols = g.shape
            grid_bytes = np.ascontiguousarray(g, dtype="<i4").tobytes()
        for name, data in frame.vectors.items():
            if not isinstance(name, str) or not name or len(name) > 64:
                raise ValueError(f"retrieval channel names are strings of 1..64 characters, got {name!r}")
            if not isinstance(data, (bytes, bytearray, memoryview)):
                raise ValueError(f"retrieval vector {name!r} must be bytes, got {type(data).__name__}")
        f = S.Frame(robot_id=frame.robot_id, session_id=frame.session_id, seq=int(frame.seq), stamp=stamp,
                    place_id=place.id, kind=frame.kind, source=frame.source, grid_rows=rows, grid_cols=cols,
                    category_grid=grid_bytes, descriptor=frame.descriptor, similarity=frame.similarity,
                    thumbnail=frame.thumbnail, thumbnail_type=frame.thumbnail_type or
                    (None if frame.thumbnail is None else "image/jpeg"))
        self._s.add(f)
        self._s.flush()
        for name, data in frame.vectors.items():
            self._s.add(S.FrameVector(frame_id=f.id, channel=name, data=bytes(data)))
        robot.update(last_frame_id=f.id, last_seq=int(frame.seq), last_place_id=place.id)
        if frame.session_id is not None:
            robot["last_session_id"] = frame.session_id
        self._frame_places.add(place.id)
        return f.id

    # -- edges
    def add_edge(self, src: int, dst: int, kind: str, *, score: float | None = None, robot_id: str | None = None,
                 stamp: float | None = None, note: str | None = None) -> int:
        """An edge between two places; one row per unordered pair and kind: adding it again bumps its count and
        ``updated_at``, takes the new score (and un-removes it). Returns the edge id."""
        rev = self._begin()
        if kind not in S.EDGE_KINDS:
            raise ValueError(f"edge kind must be one of {S.EDGE_KINDS}, got {kind!r}")
        if src == dst:
            raise ValueError(f"an edge needs two different places, got {src} -> {dst}")
        self._place(src)
        self._place(dst)
        stamp = time.time() if stamp is None else float(stamp)
        lo, hi = min(src, dst), max(src, dst)
        existing = self._s.scalars(select(S.Edge).where(S.Edge.lo == lo, S.Edge.hi == hi, S.Edge.kind == kind)
                                   ).first()
        if existing is not None:
            existing.count += 1
            existing.updated_at = max(existing.updated_at, stamp)
            if score is not None:
                existing.score = float(score)
            if note is not None:
                existing.note = note
            existing.removed = False
            existing.rev = rev
            return existing.id
        e = S.Edge(src=src, dst=dst, lo=lo, hi=hi, kind=kind, score=None if score is None else float(score),
                   robot_id=robot_id, created_at=stamp, updated_at=stamp, count=1, removed=False, note=note, rev=rev)
        self._s.add(e)
        self._s.flush()
        return e.id

    def remove_edge(self, edge_id: int) -> None:
        """Mark an edge removed (kept as a tombstone so other processes' views drop it on refresh)."""
        rev = self._begin()
        e = self._s.get(S.Edge, edge_id)
        if e is None:
            raise NotFoundError(f"no edge {edge_id}")
        e.removed = True
        e.rev = rev

    # -- memories
    def save_art_state(self, state: dict[str, Any], owner: str = "default") -> None:
        """Short-term memory: ``FuzzyART.to_state()`` of ``owner``. Arrays are stored in row blocks and only the
        blocks that changed since the last save are rewritten, so saving every frame stays cheap."""
        self._begin()
        skeleton, arrays = split_state(state)
        cache = self._batch.art.get(owner) or self._store._art_cache.get(owner)
        if cache is None:  # first save in this process: what the database holds
            cache = {}
            rows = self._s.execute(select(S.ArtRow.name, S.ArtRow.row, S.ArtRow.data)
                                   .where(S.ArtRow.owner == owner).order_by(S.ArtRow.name, S.ArtRow.row))
            for name, _row, data in rows:
                cache.setdefault(name, []).append(bytes(data))
            meta = self._s.get(S.ArtMeta, owner)
            if meta is not None:
                cache[_SKELETON] = meta.state
        new_cache: dict[str, Any] = {}
        upserts: list[dict[str, Any]] = []
        for name, arr in arrays.items():
            old = cache.get(name, [])
            for i, block in enumerate(arr.blocks):
                if i >= len(old) or old[i] != block:
                    upserts.append({"owner": owner, "name": name, "row": i, "data": block})
            if len(old) > len(arr.blocks):
                self._s.execute(delete(S.ArtRow).where(S.ArtRow.owner == owner, S.ArtRow.name == name,
                                                       S.ArtRow.row >= len(arr.blocks)))
            new_cache[name] = arr.blocks
        for name in set(cache) - set(arrays) - {_SKELETON}:
            self._s.execute(delete(S.ArtRow).where(S.ArtRow.owner == owner, S.ArtRow.name == name))
        for i in range(0, len(upserts), 500):
            self._upsert(S.ArtRow, upserts[i : i + 500], ["owner", "name", "row"], ["data"])
        if cache.get(_SKELETON) != skeleton:  # the skeleton changes when an array changes shape
            self._upsert(S.ArtMeta, [{"owner": owner, "state": skeleton, "saved_at": time.time()}], ["owner"],
                         ["state", "saved_at"])
        new_cache[_SKELETON] = skeleton
        self._art_pending[owner] = new_cache

    def upsert_patch(self, category: int, signature: np.ndarray, pixels: bytes, *, distance: float,
                     source_frame_id: int | None = None, source: str | None = None, owner: str = "default",
                     pixels_type: str = "image/png") -> None:
        """Long-term memory (thesis 3.1.2): the best-fit patch of ``category`` (the caller decides "best")."""
        self._begin()
        sig = np.ascontiguousarray(signature, dtype="<f8")
        if sig.ndim != 1:
            raise ValueError(f"patch signature must be 1-D, got shape {sig.shape}")
        if not isinstance(pixels, (bytes, bytearray, memoryview)):
            raise ValueError("patch pixels must be encoded image bytes (PNG)")
        self._upsert(S.PatchMemoryRow, [{
            "owner": owner, "category": int(category), "signature": sig.tobytes(), "pixels": bytes(pixels),
            "pixels_type": pixels_type, "source_frame_id": source_frame_id, "source": source,
            "distance": float(distance), "updated_at": time.time()}], ["owner", "category"],
            ["signature", "pixels", "pixels_type", "source_frame_id", "source", "distance", "updated_at"])

    # -- retention
    def _prune(self, place_ids: Iterable[int] | None, keep_last: int) -> list[int]:
        """Delete frames beyond each place's reference frame + last ``keep_last`` others (None: all places)."""
        self._s.flush()
        doomed: list[int] = []
        if place_ids is None:  # the whole map: one window query
            F, P = S.Frame, S.Place
            refs = select(P.reference_frame_id).where(P.reference_frame_id.is_not(None))
            ranked = (select(F.id, func.row_number().over(partition_by=F.place_id, order_by=F.id.desc()).label("rn"))
                      .where(F.id.not_in(refs)).subquery())
            doomed = list(self._s.scalars(select(ranked.c.id).where(ranked.c.rn > keep_last)))
            place_ids = ()
        for pid in place_ids:
            ref = select(S.Place.reference_frame_id).where(S.Place.id == pid).scalar_subquery()
            stmt = (select(S.Frame.id).where(S.Frame.place_id == pid, S.Frame.id != func.coalesce(ref, -1))
                    .order_by(S.Frame.id.desc()).offset(keep_last))
            doomed.extend(self._s.scalars(stmt))
        if not doomed:
            return []
        self._begin()
        for i in range(0, len(doomed), 500):
            chunk = doomed[i : i + 500]
            self._s.execute(update(S.PatchMemoryRow).where(S.PatchMemoryRow.source_frame_id.in_(chunk))
                            .values(source_frame_id=None))
            self._s.execute(delete(S.FrameVector).where(S.FrameVector.frame_id.in_(chunk)))
            self._s.execute(delete(S.Frame).where(S.Frame.id.in_(chunk)))
        self._s.expire_all()
        return doomed


# ---------------------------------------------------------------------- helpers
def _raw_rows(conn, stmt) -> list[tuple]:
    """Rows of a simple SELECT (integer / float / text / bytes columns) straight from the DBAPI cursor of
    ``conn``'s transaction: a 100k-row fetch without SQLAlchemy's per-row result processing."""
    compiled = stmt.compile(dialect=conn.dialect)
    params = compiled.params
    args = tuple(params[k] for k in compiled.positiontup) if compiled.positional else params
    raw = conn.connection.driver_connection
    # psycopg: binary results (bytea arrives as bytes, not as hex text to decode)
    cur = raw.cursor(binary=True) if conn.dialect.name == "postgresql" else raw.cursor()
    try:
        cur.execute(str(compiled), args)
        return cur.fetchall()
    finally:
        cur.close()


def _place_filter(stmt, robot, label, since, until):
    if robot is not None:
        stmt = stmt.where(S.Place.id.in_(select(S.PlaceRobot.place_id).where(S.PlaceRobot.robot_id == robot)))
    if label is not None:
        stmt = stmt.where(S.Place.label == label)
    if since is not None:
        stmt = stmt.where(S.Place.last_seen >= since)
    if until is not None:
        stmt = stmt.where(S.Place.first_seen <= until)
    return stmt


def _robots_of(s: OrmSession, place_ids: list[int]) -> dict[int, tuple[str, ...]]:
    out: dict[int, list[str]] = {}
    for i in range(0, len(place_ids), 900):
        chunk = place_ids[i : i + 900]
        for pid, rid in s.execute(select(S.PlaceRobot.place_id, S.PlaceRobot.robot_id)
                                  .where(S.PlaceRobot.place_id.in_(chunk))):
            out.setdefault(pid, []).append(rid)
    return {k: tuple(sorted(v)) for k, v in out.items()}


def _vectors_of(s: OrmSession, frame_ids: list[int]) -> dict[int, dict[str, bytes]]:
    out: dict[int, dict[str, bytes]] = {}
    for i in range(0, len(frame_ids), 900):
        chunk = frame_ids[i : i + 900]
        for fid, ch, data in s.execute(select(S.FrameVector.frame_id, S.FrameVector.channel, S.FrameVector.data)
                                       .where(S.FrameVector.frame_id.in_(chunk))):
            out.setdefault(fid, {})[ch] = bytes(data)
    return out


def _place_record(p: S.Place, robots: tuple[str, ...]) -> PlaceRecord:
    return PlaceRecord(id=p.id, first_seen=p.first_seen, last_seen=p.last_seen, visit_count=p.visit_count,
                       reference_frame_id=p.reference_frame_id, robots=tuple(robots), label=p.label, note=p.note,
                       created_by=p.created_by, rev=p.rev)


def _edge_record(e: S.Edge) -> EdgeRecord:
    return EdgeRecord(id=e.id, src=e.src, dst=e.dst, kind=e.kind, score=e.score, robot_id=e.robot_id,
                      created_at=e.created_at, updated_at=e.updated_at, count=e.count, note=e.note,
                      removed=bool(e.removed), rev=e.rev)


def _frame_record(f: S.Frame, vectors: dict[str, bytes], thumbnail: bool) -> FrameRecord:
    grid = None
    if f.category_grid is not None:
        grid = np.frombuffer(f.category_grid, dtype="<i4").reshape(f.grid_rows, f.grid_cols).astype(np.int64)
    return FrameRecord(robot_id=f.robot_id, seq=f.seq, stamp=f.stamp, place_id=f.place_id, session_id=f.session_id,
                       kind=f.kind, category_grid=grid, descriptor=f.descriptor, vectors=vectors,
                       thumbnail=(None if f.thumbnail is None else bytes(f.thumbnail)) if thumbnail else None,
                       thumbnail_type=f.thumbnail_type, similarity=f.similarity, source=f.source, id=f.id)


def _patch_entry(r: S.PatchMemoryRow) -> PatchEntry:
    return PatchEntry(category=r.category, signature=np.frombuffer(r.signature, dtype="<f8").copy(),
                      pixels=bytes(r.pixels), pixels_type=r.pixels_type, source_frame_id=r.source_frame_id,
                      source=r.source, distance=r.distance, updated_at=r.updated_at)


def _robot_state(r: S.Robot) -> RobotState:
    return RobotState(robot_id=r.id, first_seen=r.first_seen, last_seen=r.last_seen, last_place_id=r.last_place_id,
                      last_frame_id=r.last_frame_id, last_seq=r.last_seq, last_session_id=r.last_session_id)
