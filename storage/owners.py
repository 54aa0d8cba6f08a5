"""Owners of per-daemon state (Fuzzy ART network, patch memory): one name per daemon (docs/storage.md, "Several
daemons on one database").

- ``OwnerLocks``: on PostgreSQL a session advisory lock per owner name, held on a connection of its own for as long
  as the owner is in use, so a second live daemon cannot take the same owner (the lock goes with the connection:
  a killed daemon's owner is free at once). A SQLite map file: an exclusive ``flock`` on a side file
  ``<map>.owner-<name>.lock`` (the kernel drops it with the process); an in-memory map: always succeeds.
- ``copy_owner``: a daemon whose owner has no state yet starts from a copy of another owner's (the map's
  ``default``, what a single-process map was built with), recorded in the copy's skeleton as ``adopted_from``.
"""

from __future__ import annotations

import fcntl
import re
import threading
import time
from typing import TYPE_CHECKING

from sqlalchemy import or_, select, text

from . import schema as S  # noqa: N812

if TYPE_CHECKING:
    from .store import MapStore
    from .writer import Writer

ADOPTED_FROM = "adopted_from"


#: the advisory-lock key of an owner: a 64-bit hash of the map's schema and the owner's name (one database may
#: hold several maps in schemas of their own)
_KEY = "hashtextextended('semslam-owner:' || current_schema() || ':' || :owner, 0)"


class OwnerLocks:
    def __init__(self, store: MapStore) -> None:
        self._store = store
        self._held: dict[str, object] = {}
        self._lock = threading.Lock()

    def acquire(self, owner: str) -> bool:
        """Take ``owner`` for this process; False when another live process holds it (PostgreSQL)."""
        with self._lock:
            if owner in self._held:
                return True
            if self._store.dialect != "postgresql":
                return self._acquire_file(owner)
            conn = self._store._write_engine.connect().execution_options(isolation_level="AUTOCOMMIT")
            try:
                got = bool(conn.execute(text(f"SELECT pg_try_advisory_lock({_KEY})"), {"owner": owner}).scalar())
            except BaseException:
                conn.close()
                raise
            if not got:
                conn.close()
                return False
            self._held[owner] = conn
            return True

    def _acquire_file(self, owner: str) -> bool:
        db = self._store._url.database
        if not db or db == ":memory:" or self._store._memory:
            self._held[owner] = None
            return True
        safe = re.sub(r"[^A-Za-z0-9_.-]", "_", owner)[:100]
        f = open(f"{db}.owner-{safe}.lock", "a")  # noqa: SIM115 - held open while the owner is held
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            return False
        self._held[owner] = f
        return True

    def release(self, owner: str) -> None:
        with self._lock:
            conn = self._held.pop(owner, None)
        if conn is not None and not hasattr(conn, "execute"):  # a lock file
            conn.close()
        elif conn is not None:
            try:  # the pooled connection outlives close(): unlock explicitly
                conn.execute(text(f"SELECT pg_advisory_unlock({_KEY})"), {"owner": owner})
            finally:
                conn.close()

    def close(self) -> None:
        for owner in list(self._held):
            self.release(owner)


def copy_owner(w: Writer, src: str, dst: str) -> bool:
    """Copy ``src``'s ART states (``src`` and ``src:<suffix>`` owners) and patch memory to ``dst`` unless ``dst``
    has an ART state already; the copy's skeleton records ``adopted_from = src``. True when something was copied."""
    s = w._s
    w._begin()
    if s.get(S.ArtMeta, dst) is not None:
        return False
    A, R, P = S.ArtMeta, S.ArtRow, S.PatchMemoryRow
    owners = [o for (o,) in s.execute(select(A.owner).where(or_(A.owner == src, A.owner.like(f"{src}:%"))))]
    if not owners:
        return False
    for o in owners:
        new = dst + o[len(src):]
        meta = s.get(A, o)
        state = dict(meta.state)
        if o == src:
            state[ADOPTED_FROM] = src
        s.add(A(owner=new, state=state, saved_at=time.time(), generation=1))
        for name, row, data in s.execute(select(R.name, R.row, R.data).where(R.owner == o)):
            s.add(R(owner=new, name=name, row=row, data=bytes(data)))
    for r in s.scalars(select(P).where(P.owner == src)):
        s.add(P(owner=dst, category=r.category, signature=r.signature, pixels=r.pixels, pixels_type=r.pixels_type,
                source_frame_id=r.source_frame_id, source=r.source, distance=r.distance, updated_at=r.updated_at))
    s.flush()
    return True
