"""The write side of ``MapStore``: ``Writer``, the unit of work of one ``store.write()`` block.

Places, frames (with their retrieval vectors), edges, sessions, short-term (Fuzzy ART) and long-term (patch)
memory, and the retention policy. Every write call first bumps the map's change counter once per transaction
(``Writer._begin``): that row lock serialises writers across processes and gives the transaction its ``rev``,
stamped on every place / edge row it changes (see ``storage.store``).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import numpy as np
from sqlalchemy import delete, func, select, update
from sqlalchemy.orm import Session as OrmSession

from . import schema as S  # noqa: N812  (S.Place, S.Frame, ... read like the tables)
from . import statements as _sql
from . import words as _words
from .records import FrameRecord, NotFoundError, StorageError
from .state_codec import split_state

if TYPE_CHECKING:
    from .store import MapStore

WORD_BYTES = 32  # an ORB descriptor: 256 bits
_SKELETON = "\0skeleton"  # key of the saved JSON skeleton in the per-owner ART cache (no array has this name)
NOTIFY_CHANNEL = _sql.NOTIFY_CHANNEL  # PostgreSQL: committed write transactions (payload: the rev)
_GENERATION = "\0generation"  # key of the owner's generation that cache is the state of
_ROBOT_POINTERS = ("last_place_id", "last_frame_id", "last_seq", "last_session_id")


class _Batch:
    """The open transaction of one or more ``write()`` blocks."""

    def __init__(self, session: OrmSession) -> None:
        self.session = session
        self.rev: int | None = None
        self.blocks = 0
        self.started = time.monotonic()
        self.art: dict[str, dict[str, Any]] = {}
        self.place_robots: set[tuple[int, str]] = set()
        self.places: set[int] = set()  # places its blocks found or made
        self.robots: set[str] = set()
        self.writers: list[Writer] = []

    def add(self, w: Writer) -> None:
        self.blocks += 1
        self.rev = w.rev if w.rev is not None else self.rev
        self.art.update(w._art_pending)
        self.place_robots |= w._place_robots_new
        self.places |= w._places_ok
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
        self._connection = None  # the block's Connection (Session.connection() costs more than a statement)
        self._places_ok: set[int] = set()  # places this block found or made (places are never deleted)
        self._place_changes: dict[int, list] = {}  # place -> [first seen, last seen, visits, word frames] to add
        self._patches: list[dict[str, Any]] = []  # patch-memory upserts, one executemany at the end of the block

    @property
    def committed(self) -> bool:
        return self._committed

    def _conn(self):
        if self._connection is None:
            self._connection = self._s.connection()
        return self._connection

    def _begin(self) -> int:
        if self._closed:
            raise StorageError("write block already ended")
        if self.rev is None:
            # driver SQL on the block's connection (storage.statements): the ORM's per-statement work
            # (synchronising loaded objects, building the statement) cost more than the statement
            # on PostgreSQL the same statement also sends NOTIFY semslam_map '<rev>' (delivered at commit), which
            # wakes the daemons following this map (LISTEN)
            self.rev = int(_sql.run(self, "change_counter+1", {}).first()[0])
        return self.rev

    def _finish(self) -> None:
        self._flush_places()
        if self._patches:
            _sql.run(self, "patch_upsert", self._patches)
            self._patches = []
        self._write_robot_updates()
        keep = self._store.keep_last_frames
        if keep is not None and self._frame_places:
            self.pruned.extend(self._prune(sorted(self._frame_places), keep))
        self._s.flush()

    def _upsert(self, model, values: list[dict[str, Any]], keys: list[str], update_cols: list[str] | None) -> None:
        """INSERT ... ON CONFLICT (keys) DO UPDATE / NOTHING, as an executemany of one cached statement (Core, on
        the block's connection: the ORM's bulk path adds per-row bookkeeping; none of these rows is an object
        of the session)."""
        if not values:
            return
        self._s.connection().execute(self._store._upsert_stmt(model, tuple(keys), tuple(update_cols or ())), values)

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
        # one statement for every robot row: a pointer not moved by this block is NULL (keeps the stored one;
        # no pointer is ever set to NULL)
        for robot_id, u in self._robot_updates.items():
            _sql.run(self, "robot_update", {"r_id": robot_id, "r_last_seen": u["last_seen"],
                                            **{f"r_{c}": u.get(c) for c in _ROBOT_POINTERS}})
        self._robot_updates.clear()

    def _check_place(self, place_id: int) -> int:
        """``place_id`` as an int; ``NotFoundError`` when no place has it (places are never deleted, so one this
        block added or updated needs no statement)."""
        pid = int(place_id)
        if pid not in self._places_ok and pid not in self._store._places_known and pid not in self._batch.places:
            if _sql.run(self, "place_exists", {"p_id": pid}).first() is None:
                raise NotFoundError(f"no place {place_id}")
            self._places_ok.add(pid)
        return pid

    def _place(self, place_id: int) -> S.Place:
        self._flush_places()  # the loaded row has this block's changes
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
        pid = int(_sql.run(self, "add_place", {"first_seen": stamp, "last_seen": stamp, "created_by": robot_id,
                                               "label": label, "rev": rev}).scalar_one())
        _sql.run(self, "place_robot_insert", {"place_id": pid, "robot_id": robot_id})
        self._place_robots_new.add((pid, robot_id))
        self._places_ok.add(pid)
        robot["last_place_id"] = pid
        return pid

    def touch_place(self, place_id: int, stamp: float, *, robot_id: str | None = None, visit: bool = False) -> None:
        """The robot is (still) at the place: extend last seen; ``visit=True`` counts a new visit (a revisit)."""
        self._begin()
        stamp = float(stamp)
        # last seen = max, first seen = min, visits + 0/1 by the database; no place row is loaded
        self._change_place(place_id, stamp=stamp, visits=1 if visit else 0)
        if robot_id is not None:
            robot = self._ensure_robot(robot_id, stamp)
            robot["last_place_id"] = place_id
            key = (place_id, robot_id)
            # place_robot rows are never deleted, so a remembered pair needs no statement
            if key not in self._store._place_robots and key not in self._batch.place_robots:
                _sql.run(self, "place_robot_insert", {"place_id": place_id, "robot_id": robot_id})
                self._place_robots_new.add((place_id, robot_id))

    def _change_place(self, place_id: int, *, stamp: float | None = None, visits: int = 0,
                      word_frames: int = 0) -> None:
        """Extend a place's first / last seen to ``stamp``, add visits and described frames. A place known to exist
        (places are never deleted: this store committed it, or this transaction found or made it) gets one UPDATE
        for all of the block's changes at its end (``_flush_places``); any other at once, so an unknown id raises
        ``NotFoundError`` here."""
        pid = int(place_id)
        change = [stamp, stamp, int(visits), int(word_frames)]
        if pid not in self._places_ok and pid not in self._store._places_known and pid not in self._batch.places:
            self._update_place(pid, change)
            return
        c = self._place_changes.get(pid)
        if c is None:
            self._place_changes[pid] = change
            return
        if stamp is not None:
            c[0] = stamp if c[0] is None else min(c[0], stamp)
            c[1] = stamp if c[1] is None else max(c[1], stamp)
        c[2] += change[2]
        c[3] += change[3]

    def _update_place(self, pid: int, change: list) -> None:
        """One place UPDATE (``storage.statements`` touch_place); ``NotFoundError`` when no place has that id. A
        place of this block's session (ORM, operator edits) is refreshed from the database when next read."""
        first, last, visits, word_frames = change
        if _sql.run(self, "touch_place", {"p_id": pid, "p_first": first, "p_last": last, "p_visits": visits,
                                          "p_word_frames": word_frames, "p_rev": self._begin()}).rowcount != 1:
            raise NotFoundError(f"no place {pid}")
        self._places_ok.add(pid)
        self._expire_place(pid)

    def _flush_places(self) -> None:
        changes, self._place_changes = self._place_changes, {}
        for pid, change in changes.items():
            self._update_place(pid, change)

    def _expire_place(self, place_id: int) -> None:
        # only the columns the driver statements change (ORM code never sets them, so no pending change is lost)
        p = self._s.identity_map.get(self._s.identity_key(S.Place, int(place_id))) if self._s.identity_map else None
        if p is not None:
            self._s.expire(p, ["last_seen", "first_seen", "visit_count", "word_frames", "reference_frame_id"])

    def set_reference_frame(self, place_id: int, frame_id: int) -> None:
        """The place's reference frame (thesis 4.1.1); it must be a frame of that place. Never pruned."""
        rev = self._begin()
        # one UPDATE that also checks the frame is the place's; the reasons are looked up only when it is not
        if _sql.run(self, "set_reference", {"p_id": int(place_id), "f_id": int(frame_id), "p_rev": rev}
                    ).rowcount == 1:
            self._expire_place(place_id)
            return
        self._place(place_id)
        f = self._s.get(S.Frame, frame_id)
        if f is None:
            raise NotFoundError(f"no frame {frame_id}")
        raise ValueError(f"frame {frame_id} belongs to place {f.place_id}, not {place_id}")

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

    # -- place words (storage.words)
    def add_place_words(self, place_id: int, scores: dict[str, float]) -> None:
        """One described frame of the place: its word scores (``semslam_core.place_words``, each in [0, 1]) are
        added to the place's totals and its ``word_frames`` counts one more (increments in the database)."""
        _words.add_scores(self, place_id, scores)

    def set_word_state(self, place_id: int, word: str, state: str | None) -> None:
        """The operator pins (``"pinned"``) or hides (``"hidden"``) a word of a place; None: automatic again."""
        _words.set_state(self, place_id, word, state)

    # -- frames
    def add_frame(self, frame: FrameRecord) -> int:
        """Store a kept frame (its retrieval vectors in ``frame_vector``); returns the frame id. Also moves the
        robot's "last" pointers (place, frame, seq, session) so a restarted writer can continue."""
        self._begin()
        if frame.kind not in S.FRAME_KINDS:
            raise ValueError(f"frame kind must be one of {S.FRAME_KINDS}, got {frame.kind!r}")
        place_id = self._check_place(frame.place_id)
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
        pose = (None,) * 4
        if frame.pose is not None:
            pose = tuple(float(v) for v in frame.pose)
            if len(pose) != 4 or not all(math.isfinite(v) for v in pose):
                raise ValueError(f"frame pose must be 4 finite numbers (x, y, z, yaw), got {frame.pose!r}")
        values = dict(robot_id=frame.robot_id, session_id=frame.session_id, seq=int(frame.seq), stamp=stamp,
                      place_id=place_id, kind=frame.kind, source=frame.source, grid_rows=rows, grid_cols=cols,
                      category_grid=grid_bytes, descriptor=json.dumps(frame.descriptor),  # as the JSON type does
                      similarity=None if frame.similarity is None else float(frame.similarity),
                      thumbnail=frame.thumbnail, thumbnail_type=frame.thumbnail_type or
                      (None if frame.thumbnail is None else "image/jpeg"),
                      pose_x=pose[0], pose_y=pose[1], pose_z=pose[2], pose_yaw=pose[3])
        # driver statements on the block's connection (same transaction), not ORM objects: the frame row is never
        # read back through this session, and the unit of work's flush cost more than the two inserts
        fid = int(_sql.run(self, "insert_frame", values).scalar_one())
        if frame.vectors and self._store.dialect == "postgresql":
            _sql.run(self, "vectors_unnest", {"v_frame": fid, "v_channels": list(frame.vectors),
                                              "v_data": [bytes(d) for d in frame.vectors.values()]})
        elif frame.vectors:
            _sql.run(self, "insert_vector", [{"frame_id": fid, "channel": n, "data": bytes(d)}
                                             for n, d in frame.vectors.items()])
        robot.update(last_frame_id=fid, last_seq=int(frame.seq), last_place_id=place_id)
        if frame.session_id is not None:
            robot["last_session_id"] = frame.session_id
        self._frame_places.add(place_id)
        return fid

    def frame_stored(self, robot_id: str, seq: int, stamp: float, *, other_than_session: int | None = None) -> bool:
        """Whether the map holds a frame of ``robot_id`` with this sequence number and capture stamp written in an
        open session (not ended: a daemon running, or killed) other than ``other_than_session``. Asked after the
        change counter's row lock, so it is exact across processes: of two daemons writing the same frame, the
        second sees the first's commit. Sessions ended by a clean stop do not count (a replay after a restart)."""
        self._begin()
        # one indexed lookup (ix_frame_robot_seq), compiled once (storage.statements)
        values: dict[str, Any] = {"robot_id": robot_id, "seq": int(seq), "stamp": float(stamp)}
        if other_than_session is None:
            return _sql.run(self, "frame_stored", values).first() is not None
        values["session_id"] = int(other_than_session)
        return _sql.run(self, "frame_stored_other", values).first() is not None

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
        self._check_place(src)
        self._check_place(dst)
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
        blocks that changed since the last save are rewritten, so saving every frame stays cheap.

        "Changed" is judged against this process' copy of the last save, which is only trusted when the owner's
        ``generation`` shows that nobody saved the owner since (each save takes the next generation, under the
        change counter's lock): otherwise the stored blocks are read first. So two writers of one owner overwrite
        each other's state (whole saves, last one wins) but never mix row blocks of two saves."""
        self._begin()
        skeleton, arrays = split_state(state)
        # driver SQL (storage.statements): no ArtMeta object is ever loaded into the session
        cache = self._batch.art.get(owner) or self._store._art_cache.get(owner)
        # a skeleton that differs from the cached save's goes with the generation bump (one statement); it is
        # this save's skeleton whether or not the cache turns out current
        with_skeleton = cache is not None and cache.get(_SKELETON) != skeleton
        if with_skeleton:
            gen = _sql.run(self, "art_generation_state", {"a_owner": owner, "a_state": json.dumps(skeleton),
                                                          "a_saved_at": time.time()}).scalar_one_or_none()
        else:
            gen = _sql.run(self, "art_generation", {"a_owner": owner}).scalar_one_or_none()
        if cache is None or gen is None or cache.get(_GENERATION) != gen - 1:
            cache = self._stored_art(owner)  # first save here, or another writer saved this owner since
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
        for name in set(cache) - set(arrays) - {_SKELETON, _GENERATION}:
            self._s.execute(delete(S.ArtRow).where(S.ArtRow.owner == owner, S.ArtRow.name == name))
        for i in range(0, len(upserts), 500):
            _sql.run(self, "art_row_upsert", upserts[i : i + 500])
        if gen is None:  # the owner's first save
            gen = 1
            self._upsert(S.ArtMeta, [{"owner": owner, "state": skeleton, "saved_at": time.time(),
                                      "generation": gen}], ["owner"], ["state", "saved_at", "generation"])
        elif not with_skeleton and cache.get(_SKELETON) != skeleton:  # it changes when an array changes shape
            _sql.run(self, "art_skeleton", {"a_owner": owner, "a_state": json.dumps(skeleton),  # as JSON does
                                            "a_saved_at": time.time()})
        new_cache[_SKELETON] = skeleton
        new_cache[_GENERATION] = gen
        self._art_pending[owner] = new_cache

    def _stored_art(self, owner: str) -> dict[str, Any]:
        """The owner's stored row blocks by array name (a missing row: None, so it is rewritten) and skeleton."""
        cache: dict[str, Any] = {}
        rows = self._s.execute(select(S.ArtRow.name, S.ArtRow.row, S.ArtRow.data).where(S.ArtRow.owner == owner))
        for name, row, data in rows:
            blocks = cache.setdefault(name, [])
            if row >= len(blocks):
                blocks.extend([None] * (row + 1 - len(blocks)))
            blocks[row] = bytes(data)
        skeleton = self._s.execute(select(S.ArtMeta.state).where(S.ArtMeta.owner == owner)).scalar_one_or_none()
        if skeleton is not None:
            cache[_SKELETON] = skeleton
        return cache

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
        self._patches.append({  # written at the end of the block, with the block's other patches
            "owner": owner, "category": int(category), "signature": sig.tobytes(), "pixels": bytes(pixels),
            "pixels_type": pixels_type, "source_frame_id": None if source_frame_id is None else int(source_frame_id),
            "source": source, "distance": float(distance), "updated_at": time.time()})

    # -- the map's visual vocabulary (shared by every daemon)
    def add_words(self, descriptors: np.ndarray, *, owner: str | None = None) -> np.ndarray:
        """Append visual words ((n, 32) uint8 ORB descriptors) to the map's vocabulary; returns their ids (int64,
        in the order given), taken after the change counter's lock, so ids are in commit order across writers."""
        self._begin()
        d = np.ascontiguousarray(descriptors, dtype=np.uint8)
        if d.ndim != 2 or d.shape[1] != WORD_BYTES:
            raise ValueError(f"visual words are (n, {WORD_BYTES}) uint8 descriptors, got {d.shape}")
        if len(d) == 0:
            return np.zeros(0, np.int64)
        now = time.time()
        rows = [row.tobytes() for row in d]
        # one DBAPI executemany and one read-back instead of an INSERT ... RETURNING per row (what the order-keeping
        # RETURNING falls back to on SQLite: ~300 statements per frame while the vocabulary grows) and SQLAlchemy's
        # per-row parameter processing. Under the change counter's lock no other writer adds words, so the rows
        # after the largest id before are these ones.
        if self._store.dialect == "postgresql":  # one statement over an array (storage.statements), ids in its order
            _sql.run(self, "words_unnest", {"w_descs": rows, "w_by": owner, "w_at": now})
        else:
            _sql.run(self, "insert_words", [{"descriptor": r, "created_by": owner, "created_at": now} for r in rows])
        # the insert takes ids in the order given and no other writer adds words under the change counter's
        # lock, so the last len(rows) ids are the rows' ids, in order; checked exactly (the stored descriptors, in
        # that order, are the rows) without a per-row dict
        back = _sql.run(self, "words_last", {"w_n": len(rows)}).fetchall()[::-1]
        if len(back) != len(rows) or [bytes(desc) for _, desc in back] != rows:
            raise StorageError("visual words were added by another writer during this one's insert")
        return np.fromiter((wid for wid, _ in back), np.int64, len(back))

    # -- retention
    def _prune(self, place_ids: Iterable[int] | None, keep_last: int) -> list[int]:
        """Delete frames beyond each place's reference frame + last ``keep_last`` others (None: all places)."""
        self._flush_places()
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
