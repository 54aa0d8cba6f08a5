"""The read side of ``MapStore``: every query, each in its own short read transaction.

Reads run on the reader engine from any thread, any time, and see committed data only (so inside a write block
they do not see that block's own writes). SQLite WAL readers never wait for the writer; PostgreSQL reads run in
``REPEATABLE READ`` (one snapshot per call). ``MapReads`` is a mixin of ``MapStore``: it uses the store's
``_Read`` session factory, ``_memory`` / ``_write_lock`` / ``_writer_thread`` (an in-memory map has one shared
connection) and ``_graph`` / ``_graph_lock``.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
from sqlalchemy import bindparam, func, inspect, select, text
from sqlalchemy.exc import DBAPIError, OperationalError
from sqlalchemy.orm import Session as OrmSession
from sqlalchemy.orm import undefer

from . import schema as S  # noqa: N812  (S.Place, S.Frame, ... read like the tables)
from . import words as _words
from .convert import as_edge, as_frame, as_patch, as_place, as_robot_state
from .engines import is_busy
from .migrate import V1_REVISION
from .records import (
    EdgeRecord,
    FrameRecord,
    NotFoundError,
    PatchEntry,
    PlaceRecord,
    PlaceWordsRecord,
    RobotState,
    SessionRecord,
    StorageError,
    StoredStateError,
)
from .state_codec import StateFormatError, join_state
from .statements import Compiled

_READ_RETRIES = 5


class MapReads:
    """The queries of a ``MapStore`` (see docs/contracts.md, "storage", reading)."""

    @contextlib.contextmanager
    def _read_guard(self) -> Iterator[None]:
        """Readers of an in-memory map share the writer's one connection: serialised with writes, never inside
        a write block of the same thread."""
        if self._memory and self._writer_thread == threading.get_ident():
            raise StorageError("an in-memory map cannot be read inside a write block (one shared connection)")
        with self._write_lock if self._memory else contextlib.nullcontext():
            yield

    @contextlib.contextmanager
    def _reading(self) -> Iterator[OrmSession]:
        with self._read_guard(), self._Read() as s:
            yield s

    @staticmethod
    def _retrying(fn: Callable[[], Any]) -> Any:
        """``fn()``, again when SQLite reports busy past the busy timeout (WAL recovery)."""
        for attempt in range(_READ_RETRIES):
            try:
                return fn()
            except (OperationalError, DBAPIError) as exc:
                if not is_busy(exc) or attempt == _READ_RETRIES - 1:
                    raise
                time.sleep(0.05 * (attempt + 1))
        raise AssertionError("unreachable")

    def _read(self, fn: Callable[[OrmSession], Any]) -> Any:
        """Run ``fn`` in a read transaction; retry when SQLite reports busy past the busy timeout (WAL recovery)."""
        def once() -> Any:
            with self._reading() as s:
                return fn(s)
        return self._retrying(once)

    def _read_compiled(self, key: tuple, build: Callable[[], Any], values: dict[str, Any]) -> list:
        """The rows of a read statement compiled once per store (``statements.Compiled``; ``build()`` makes it,
        ``key`` names it in the store's statement cache) run as driver SQL on a reader connection in its own read
        transaction, as ``_read`` does but without an ORM session and the statement's per-call compilation: for
        the reads the mapper makes every frame."""
        c = self._stmt_cache.get(key)
        if c is None:
            c = self._stmt_cache[key] = Compiled(build(), self._read_engine.dialect)

        def once() -> list:
            with self._read_guard(), self._read_engine.connect() as conn:
                return conn.exec_driver_sql(c.sql, c.params(values)).fetchall()
        return self._retrying(once)

    def schema_version(self) -> int:
        return self._read(lambda s: s.scalar(select(func.max(S.SchemaVersion.version))))

    def schema_revision(self) -> str:
        """The map's schema revision (Alembic; a map of semslam 0.1.0 not yet stamped is ``0001``)."""
        def q(s: OrmSession) -> str:
            conn = s.connection()
            if not inspect(conn).has_table("alembic_version"):
                return V1_REVISION
            return conn.scalar(text("SELECT version_num FROM alembic_version")) or V1_REVISION
        return self._read(q)

    def current_rev(self) -> int:
        """The change counter: every committed write transaction so far has ``rev <= current_rev()``."""
        return self._read(lambda s: int(s.scalar(select(S.ChangeCounter.value).where(S.ChangeCounter.id == 1))))

    def get_place(self, place_id: int) -> PlaceRecord:
        def q(s: OrmSession) -> PlaceRecord:
            p = s.get(S.Place, place_id)
            if p is None:
                raise NotFoundError(f"no place {place_id}")
            robots = tuple(sorted(s.scalars(select(S.PlaceRobot.robot_id).where(S.PlaceRobot.place_id == place_id))))
            return as_place(p, robots)
        return self._read(q)

    def get_places(self, place_ids: list[int]) -> list[PlaceRecord]:
        """The places of ``place_ids`` that exist, in the order given (one read)."""
        def q(s: OrmSession) -> list[PlaceRecord]:
            ids = [int(i) for i in place_ids]
            found: dict[int, S.Place] = {}
            for i in range(0, len(ids), 900):
                found.update((p.id, p) for p in s.scalars(select(S.Place).where(S.Place.id.in_(ids[i : i + 900]))))
            robots = robots_of(s, list(found))
            return [as_place(found[i], robots.get(i, ())) for i in ids if i in found]
        return self._read(q)

    def list_places(self, *, robot: str | None = None, label: str | None = None, since: float | None = None,
                    until: float | None = None, limit: int | None = None, offset: int = 0,
                    newest_first: bool = False) -> list[PlaceRecord]:
        """Places by id (or by last seen, newest first). ``robot``: seen by that robot; ``label``: exact operator
        label; ``since`` / ``until``: seen at some time in [since, until] (last_seen >= since, first_seen <= until).
        """
        def q(s: OrmSession) -> list[PlaceRecord]:
            stmt = place_filter(select(S.Place), robot, label, since, until)
            stmt = stmt.order_by(S.Place.last_seen.desc(), S.Place.id.desc()) if newest_first else \
                stmt.order_by(S.Place.id)
            stmt = stmt.offset(offset)
            if limit is not None:
                stmt = stmt.limit(limit)
            places = list(s.scalars(stmt))
            robots = robots_of(s, [p.id for p in places])
            return [as_place(p, robots.get(p.id, ())) for p in places]
        return self._read(q)

    def count_places(self, *, robot: str | None = None, label: str | None = None, since: float | None = None,
                     until: float | None = None) -> int:
        def q(s: OrmSession) -> int:
            stmt = place_filter(select(func.count()).select_from(S.Place), robot, label, since, until)
            return int(s.scalar(stmt))
        return self._read(q)

    def place_words(self, place_id: int) -> PlaceWordsRecord:
        """A place's words (totals, described frames, operator states); ``NotFoundError`` for no such place."""
        def q(s: OrmSession) -> PlaceWordsRecord:
            frames = s.scalar(select(S.Place.word_frames).where(S.Place.id == place_id))
            if frames is None:
                raise NotFoundError(f"no place {place_id}")
            return _words.words_of(s, [place_id]).get(place_id) or PlaceWordsRecord(place_id, int(frames), {}, {})
        return self._read(q)

    def place_words_of(self, place_ids=None, *, min_score: float = 0.0) -> dict[int, PlaceWordsRecord]:
        """The words of many places (None: all) in one read; ``min_score``: only words scoring at least that
        (and those with an operator state). Places without words are absent."""
        return self._read(lambda s: _words.words_of(s, place_ids, min_score))

    def search_places_by_words(self, words: list[str], *, min_score: float, robot: str | None = None,
                               label: str | None = None, since: float | None = None, until: float | None = None,
                               limit: int | None = None, offset: int = 0) -> tuple[list[tuple[int, float]], int]:
        """Places matching all ``words`` (``storage.words.search``: pinned, scored at least ``min_score`` and
        not hidden, or in the operator label), best first, with the other ``list_places`` filters: ``(place id,
        match score)`` rows and the number of matching places."""
        def q(s: OrmSession):
            return _words.search(s, words, min_score=min_score, limit=limit, offset=offset,
                                 place_filter=lambda st: place_filter(st, robot, label, since, until))
        return self._read(q)

    def get_frame(self, frame_id: int, *, vectors: bool = True, thumbnail: bool = True) -> FrameRecord:
        def q(s: OrmSession) -> FrameRecord:
            f = s.get(S.Frame, frame_id)
            if f is None:
                raise NotFoundError(f"no frame {frame_id}")
            vec = vectors_of(s, [frame_id]).get(frame_id, {}) if vectors else {}
            return as_frame(f, vec, thumbnail)
        return self._read(q)

    def frame_channels(self, frame_id: int, channels: tuple[str, ...]) -> dict[str, bytes]:
        """The named retrieval vectors of one frame, ``{channel: bytes}`` (those it has), in one indexed read of
        the vector rows alone (a revisit candidate's keypoints and words for the geometric check, without the
        frame row, its descriptor and its other channels). Empty for a frame that is gone. A statement compiled
        once, run on a connection without an ORM session (``_read_compiled``): a large map's verification reads
        candidates the cache lacks every frame (0.93 -> ~0.2 ms per read, SQLite)."""
        chans = tuple(channels)
        if not chans:
            return {}

        def build():
            V = S.FrameVector
            return select(V.channel, V.data).where(V.frame_id == bindparam("fid"),
                                                   V.channel.in_([bindparam(f"c{i}") for i in range(len(chans))]))

        rows = self._read_compiled(("frame_channels", len(chans)), build,
                                   {"fid": int(frame_id), **{f"c{i}": ch for i, ch in enumerate(chans)}})
        return {ch: bytes(data) for ch, data in rows}

    def frames_of_place(self, place_id: int, *, limit: int | None = None, newest_first: bool = True,
                        vectors: bool = False, thumbnail: bool = False, offset: int = 0) -> list[FrameRecord]:
        def q(s: OrmSession) -> list[FrameRecord]:
            stmt = select(S.Frame).where(S.Frame.place_id == place_id)
            if thumbnail:
                stmt = stmt.options(undefer(S.Frame.thumbnail))
            stmt = stmt.order_by(S.Frame.id.desc() if newest_first else S.Frame.id)
            if offset:
                stmt = stmt.offset(offset)
            if limit is not None:
                stmt = stmt.limit(limit)
            frames = list(s.scalars(stmt))
            vec = vectors_of(s, [f.id for f in frames]) if vectors else {}
            return [as_frame(f, vec.get(f.id, {}), thumbnail) for f in frames]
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
                return raw_rows(s.connection(), stmt)
            rows = self._read(q)
            for fid, pid, data in rows:
                yield int(fid), int(pid), bytes(data)
            if len(rows) < batch:
                return
            last = rows[-1][0]

    def words_after(self, word_id: int = -1, *, limit: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The map's visual words with id > ``word_id``, by id: (ids int64, (n, 32) uint8 descriptors). Ids are
        taken under the change counter's lock, so "after the last id I read" misses no committed word."""
        def q(s: OrmSession):
            stmt = (select(S.VisualWord.id, S.VisualWord.descriptor).where(S.VisualWord.id > int(word_id))
                    .order_by(S.VisualWord.id))
            return raw_rows(s.connection(), stmt if limit is None else stmt.limit(int(limit)))
        rows = self._read(q)
        ids = np.fromiter((r[0] for r in rows), np.int64, len(rows))
        data = b"".join(bytes(r[1]) for r in rows)
        if len(data) != 32 * len(rows):
            raise StoredStateError(f"{self.url}: visual_word rows after id {word_id} are not 32-byte descriptors")
        return ids, np.frombuffer(data, np.uint8).reshape(len(rows), 32).copy()

    def keyframes_after(self, frame_id: int, channels: tuple[str, ...], *, limit: int = 2000
                        ) -> list[tuple[int, int, dict[str, bytes]]]:
        """Kept frames with id > ``frame_id`` that have a ``channels[0]`` vector (the first channel marks a
        keyframe, e.g. ``meta``), by id, at most ``limit``: (frame id, place id, {channel: bytes} of those of
        ``channels`` it has), in one read. Frame ids are taken under the change counter's lock, so following the
        last id read misses no committed keyframe (other processes' keyframes: ``service.map_follow``)."""
        def q(s: OrmSession):
            V, F = S.FrameVector, S.Frame
            keys = (select(V.frame_id).where(V.channel == channels[0], V.frame_id > int(frame_id))
                    .order_by(V.frame_id).limit(int(limit)).subquery())
            stmt = (select(V.frame_id, F.place_id, V.channel, V.data).join(F, F.id == V.frame_id)
                    .where(V.frame_id.in_(select(keys.c.frame_id)), V.channel.in_(list(channels)))
                    .order_by(V.frame_id))
            return s.execute(stmt).all()
        out: dict[int, tuple[int, dict[str, bytes]]] = {}
        for fid, pid, ch, data in self._read(q):
            out.setdefault(int(fid), (int(pid), {}))[1][ch] = bytes(data)
        return [(fid, pid, vec) for fid, (pid, vec) in sorted(out.items())]

    def retrieval_channels(self) -> list[str]:
        return self._read(lambda s: sorted(s.scalars(select(S.FrameVector.channel).distinct())))

    def get_edge(self, edge_id: int) -> EdgeRecord:
        def q(s: OrmSession) -> EdgeRecord:
            e = s.get(S.Edge, edge_id)
            if e is None:
                raise NotFoundError(f"no edge {edge_id}")
            return as_edge(e)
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
            return [as_edge(e) for e in s.scalars(stmt)]
        return self._read(q)

    def robot_state(self, robot_id: str) -> RobotState | None:
        def q(s: OrmSession):
            r = s.get(S.Robot, robot_id)
            return None if r is None else as_robot_state(r)
        return self._read(q)

    def list_robots(self) -> list[RobotState]:
        return self._read(lambda s: [as_robot_state(r) for r in s.scalars(select(S.Robot).order_by(S.Robot.id))])

    def robot_place_counts(self) -> dict[str, int]:
        """Robot id -> the number of places it has been in."""
        return self._read(lambda s: {r: int(n) for r, n in s.execute(
            select(S.PlaceRobot.robot_id, func.count()).group_by(S.PlaceRobot.robot_id))})

    def count_frames(self, *, place_id: int | None = None, robot: str | None = None) -> int:
        def q(s: OrmSession) -> int:
            stmt = select(func.count()).select_from(S.Frame)
            if place_id is not None:
                stmt = stmt.where(S.Frame.place_id == place_id)
            if robot is not None:
                stmt = stmt.where(S.Frame.robot_id == robot)
            return int(s.scalar(stmt))
        return self._read(q)

    def robot_track(self, robot_id: str, *, since: float | None = None, until: float | None = None
                    ) -> list[tuple[int, float, float, int]]:
        """A robot's places in the order it visited them: (place id, first stamp, last stamp, frames) per run of
        its stored frames (by stamp) in one place; ``since`` / ``until`` bound the stamps."""
        def q(s: OrmSession) -> list[tuple[int, float, float, int]]:
            stmt = select(S.Frame.place_id, S.Frame.stamp).where(S.Frame.robot_id == robot_id)
            if since is not None:
                stmt = stmt.where(S.Frame.stamp >= since)
            if until is not None:
                stmt = stmt.where(S.Frame.stamp <= until)
            out: list[list] = []
            for pid, stamp in s.execute(stmt.order_by(S.Frame.stamp, S.Frame.id)):
                if out and out[-1][0] == pid:
                    out[-1][2] = stamp
                    out[-1][3] += 1
                else:
                    out.append([pid, stamp, stamp, 1])
            return [(int(a), float(b), float(c), int(d)) for a, b, c, d in out]
        return self._read(q)

    def list_sessions(self, robot_id: str | None = None) -> list[SessionRecord]:
        def q(s: OrmSession):
            stmt = select(S.Session).order_by(S.Session.id)
            if robot_id is not None:
                stmt = stmt.where(S.Session.robot_id == robot_id)
            return [SessionRecord(x.id, x.robot_id, x.started, x.ended) for x in s.scalars(stmt)]
        return self._read(q)

    def load_art_state(self, owner: str = "default") -> dict[str, Any] | None:
        """The last saved Fuzzy ART state of ``owner`` (exactly as saved), None if none was saved.
        ``StoredStateError`` (naming the owner and the array) when its row blocks do not match its skeleton."""
        def q(s: OrmSession):
            meta = s.get(S.ArtMeta, owner)
            if meta is None:
                return None
            blocks: dict[str, list[bytes]] = {}
            rows = s.execute(select(S.ArtRow.name, S.ArtRow.data).where(S.ArtRow.owner == owner)
                             .order_by(S.ArtRow.name, S.ArtRow.row))
            for name, data in rows:
                blocks.setdefault(name, []).append(bytes(data))
            try:
                return join_state(meta.state, blocks)
            except StateFormatError as exc:
                raise StoredStateError(f"{self.url}: the stored state of owner {owner!r} is inconsistent: {exc}"
                                       ) from None
        return self._read(q)

    def load_patch_memory(self, owner: str = "default") -> dict[int, PatchEntry]:
        """Long-term memory of ``owner``: category -> its best-fit patch."""
        def q(s: OrmSession):
            rows = s.scalars(select(S.PatchMemoryRow).where(S.PatchMemoryRow.owner == owner)
                             .order_by(S.PatchMemoryRow.category))
            return {r.category: as_patch(r) for r in rows}
        return self._read(q)

    def load_patch(self, category: int, owner: str = "default") -> PatchEntry | None:
        """One category's best-fit patch of ``owner`` (None: none stored)."""
        def q(s: OrmSession):
            r = s.scalar(select(S.PatchMemoryRow).where(S.PatchMemoryRow.owner == owner,
                                                        S.PatchMemoryRow.category == int(category)))
            return as_patch(r) if r is not None else None
        return self._read(q)

    def stats(self) -> dict[str, int]:
        def q(s: OrmSession):
            def n(model, *where):
                return int(s.scalar(select(func.count()).select_from(model).where(*where)))
            return {"places": n(S.Place), "frames": n(S.Frame), "edges": n(S.Edge, S.Edge.removed.is_(False)),
                    "robots": n(S.Robot), "sessions": n(S.Session), "patches": n(S.PatchMemoryRow),
                    "rev": int(s.scalar(select(S.ChangeCounter.value)))}
        return self._read(q)

    #: column order of the rows ``change_rows`` returns (the place row: these, its robots tuple, then the pose of
    #: its reference frame, ``PLACE_POSE_COLUMNS``, None when it has none)
    PLACE_COLUMNS = ("id", "first_seen", "last_seen", "visit_count", "reference_frame_id", "label", "note",
                     "created_by", "rev", "robots")
    PLACE_POSE_COLUMNS = ("pose_x", "pose_y", "pose_z", "pose_yaw")
    EDGE_COLUMNS = ("id", "src", "dst", "kind", "score", "robot_id", "created_at", "updated_at", "count", "note",
                    "removed", "rev")

    def change_rows(self, rev: int, upto: int | None = None) -> tuple[list[tuple], list[tuple], int]:
        """``changes_since`` as plain tuples (``PLACE_COLUMNS`` / ``EDGE_COLUMNS``): the fast path of a
        100k-place graph load."""
        def q(orm: OrmSession):
            conn = orm.connection()
            top = upto if upto is not None else int(conn.scalar(select(S.ChangeCounter.value)))
            P, E, PR, F = S.Place, S.Edge, S.PlaceRobot, S.Frame
            rows = raw_rows(conn, select(P.id, P.first_seen, P.last_seen, P.visit_count, P.reference_frame_id,
                                          P.label, P.note, P.created_by, P.rev,
                                          F.pose_x, F.pose_y, F.pose_z, F.pose_yaw)
                             .outerjoin(F, F.id == P.reference_frame_id)
                             .where(P.rev > rev, P.rev <= top).order_by(P.id))
            if rev <= 0:  # full load: all of place_robot in one go
                robots: dict[int, list[str]] = {}
                for pid, rid in raw_rows(conn, select(PR.place_id, PR.robot_id)):
                    robots.setdefault(pid, []).append(rid)
                robots_t = {k: tuple(sorted(v)) if len(v) > 1 else tuple(v) for k, v in robots.items()}
            else:
                robots_t = robots_of(orm, [r[0] for r in rows])
            places = [(*r[:9], robots_t.get(r[0], ()), *r[9:]) for r in rows]
            edges = [(*r[:10], bool(r[10]), r[11]) for r in raw_rows(conn, select(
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
        n = len(self.PLACE_COLUMNS)
        return ([PlaceRecord(**dict(zip(self.PLACE_COLUMNS, r[:n], strict=True))) for r in places],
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


# ---------------------------------------------------------------------- helpers
def raw_rows(conn, stmt) -> list[tuple]:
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


def place_filter(stmt, robot, label, since, until):
    if robot is not None:
        stmt = stmt.where(S.Place.id.in_(select(S.PlaceRobot.place_id).where(S.PlaceRobot.robot_id == robot)))
    if label is not None:
        stmt = stmt.where(S.Place.label == label)
    if since is not None:
        stmt = stmt.where(S.Place.last_seen >= since)
    if until is not None:
        stmt = stmt.where(S.Place.first_seen <= until)
    return stmt


def robots_of(s: OrmSession, place_ids: list[int]) -> dict[int, tuple[str, ...]]:
    out: dict[int, list[str]] = {}
    for i in range(0, len(place_ids), 900):
        chunk = place_ids[i : i + 900]
        for pid, rid in s.execute(select(S.PlaceRobot.place_id, S.PlaceRobot.robot_id)
                                  .where(S.PlaceRobot.place_id.in_(chunk))):
            out.setdefault(pid, []).append(rid)
    return {k: tuple(sorted(v)) for k, v in out.items()}


def vectors_of(s: OrmSession, frame_ids: list[int]) -> dict[int, dict[str, bytes]]:
    out: dict[int, dict[str, bytes]] = {}
    for i in range(0, len(frame_ids), 900):
        chunk = frame_ids[i : i + 900]
        for fid, ch, data in s.execute(select(S.FrameVector.frame_id, S.FrameVector.channel, S.FrameVector.data)
                                       .where(S.FrameVector.frame_id.in_(chunk))):
            out.setdefault(fid, {})[ch] = bytes(data)
    return out
