"""Live catch-up: a daemon's retrieval index and vocabulary follow what other daemons write to the shared map
(docs/revisits.md, "Several daemons, one map").

One thread per Mapper (``Mapper.follow()``; the daemon starts it, ``run-sequence`` does not). It wakes on
PostgreSQL ``LISTEN semslam_map`` (every write transaction NOTIFYs its rev at commit; a poll every
``pg_poll_s`` as a safety net) or polls the change counter every ``poll_s`` (SQLite shared by processes on one
host). The change counter's revs are consecutive and this process knows its own commits, so a wake whose new
revs are all its own reads nothing. Otherwise it reads, after the last ids it has read (ids are taken under the
change counter's lock, so they are in commit order: nothing committed is ever skipped):

- the map's new visual words (``visual_word``): added to the vocabulary, so this daemon quantises to them;
- new keyframes of other owners: added to the retrieval index (their keypoints are loaded when a candidate is
  verified), with their places; their ART layout terms only when they are of this owner's family;
- the map's counts (``store.stats()``, at most once per ``counts_every_s``) and the store's place-graph view
  (``PlaceGraph.refresh``) when it was opened.

Catch-up delay: for each keyframe of another daemon, the time from its ``meta.t`` (written just before that
daemon's commit) to its index add here (``lag_ms``: p50 / p99 / max over the last 4096, in ``stats()``).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import deque

import numpy as np

from service.mapper_index import QUERY_CHANNELS

log = logging.getLogger(__name__)


class MapFollower:
    def __init__(self, mapper, last_frame: int, *, seen_rev: int | None = None, poll_s: float = 0.2,
                 pg_poll_s: float = 1.0, counts_every_s: float = 1.0):
        self.m = mapper
        self.store = mapper.store
        self.last_frame = int(last_frame)
        ids = mapper.detector.vocabulary.ids
        self.last_word = int(ids.max()) if len(ids) else -1
        # the rev the mapper's restore started from: what others committed since is read at the first step
        self.seen_rev = self.store.current_rev() if seen_rev is None else int(seen_rev)
        self.poll_s, self.pg_poll_s, self.counts_every_s = poll_s, pg_poll_s, counts_every_s
        self._own_revs: set[int] = set()
        self._own_lock = threading.Lock()
        self._lags: deque[float] = deque(maxlen=4096)
        self.keyframes_added = 0
        self.words_added = 0
        self.catch_ups = 0
        self.errors = 0
        self.map_counts: dict[str, int] = {}
        self._counts_at = 0.0
        self._counts_rev = -1  # the rev the counts were read at
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._listen = None

    # ---- lifecycle
    def start(self) -> MapFollower:
        self.store.add_commit_listener(self._own_commit)
        if self.store.dialect == "postgresql":
            try:
                self._listen = self._listen_connection()
            except Exception as exc:  # polling still catches up
                log.warning("map follower: LISTEN failed (%s): polling every %.1f s", exc, self.pg_poll_s)
        self.refresh_counts(force=True)
        self._thread = threading.Thread(target=self._run, name="map-follower", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self.store.remove_commit_listener(self._own_commit)
        if self._thread is not None:
            self._thread.join(timeout=10)
        if self._listen is not None:
            with contextlib.suppress(Exception):
                self._listen.close()

    def _listen_connection(self):
        import psycopg

        from storage.writer import NOTIFY_CHANNEL

        url = self.store._url.set(drivername="postgresql").render_as_string(hide_password=False)
        conn = psycopg.connect(url, autocommit=True, connect_timeout=5)
        conn.execute(f"LISTEN {NOTIFY_CHANNEL}")
        return conn

    def _own_commit(self, rev: int) -> None:
        with self._own_lock:
            self._own_revs.add(int(rev))

    # ---- the loop
    def _wait(self) -> None:
        if self._listen is None:
            self._stop.wait(self.poll_s)
            return
        try:
            for _ in self._listen.notifies(timeout=self.pg_poll_s, stop_after=1):
                break
        except Exception as exc:
            log.warning("map follower: LISTEN connection lost (%s): polling", exc)
            with contextlib.suppress(Exception):
                self._listen.close()
            self._listen = None

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wait()
            if self._stop.is_set():
                return
            try:
                self.step()
            except Exception:
                self.errors += 1
                log.exception("map follower: catch-up failed (retried at the next wake)")
                self._stop.wait(self.poll_s)

    def _foreign_revs(self, rev: int) -> bool:
        """Whether a rev in (seen_rev, rev] is not one of this process' own commits."""
        with self._own_lock:
            own = self._own_revs
            foreign = any(r not in own for r in range(self.seen_rev + 1, rev + 1))
            self._own_revs = {r for r in own if r > rev}
        return foreign

    def step(self) -> int:
        """One catch-up (also callable directly, e.g. by tests): returns the keyframes of others added."""
        rev = self.store.current_rev()
        if rev <= self.seen_rev:
            if self._counts_rev < self.seen_rev:  # counts skipped by the rate limit: read them now
                self.refresh_counts()
            return 0
        if not self._foreign_revs(rev):
            self.seen_rev = rev
            self.refresh_counts()
            return 0
        added = 0
        while True:  # words first: keyframes read after them may use newer words, which the index needs not know
            ids, desc = self.store.words_after(self.last_word, limit=20000)
            rows = self.store.keyframes_after(self.last_frame, QUERY_CHANNELS, limit=2000)
            added += self._apply(ids, desc, rows)
            if len(ids) < 20000 and len(rows) < 2000:
                break
        self.seen_rev = rev
        self.catch_ups += 1
        graph = getattr(self.store, "_graph", None)
        if graph is not None:
            graph.refresh()
        self.refresh_counts()
        return added

    def _apply(self, ids: np.ndarray, desc: np.ndarray, rows: list) -> int:
        m = self.m
        robots, seqs, fids, queries, places, foreign, lags = [], [], [], [], [], [], []
        for fid, pid, vec in rows:
            self.last_frame = max(self.last_frame, fid)
            try:
                meta, kv = m.codec.decode(vec)
            except Exception as exc:
                log.warning("map follower: keyframe %d unreadable (%s): skipped", fid, exc)
                continue
            if meta.get("owner") == m.owner and not self.store.read_only:
                continue  # this daemon's own (indexed when written); a read-only daemon writes none
            robots.append(meta["robot"])
            seqs.append(int(meta["seq"]))
            fids.append(fid)
            queries.append(kv.query())
            places.append(pid)
            foreign.append(not m.codec.mine(meta))
            lags.append(meta.get("t"))
        with m._lock:
            if len(ids):
                self.words_added += m.detector.vocabulary.add_known(ids, desc)
                self.last_word = max(self.last_word, int(ids.max()))
            keep = [i for i, f in enumerate(fids) if m.detector.row_of(f) is None]
            if keep:
                m.detector.restore([robots[i] for i in keep], [seqs[i] for i in keep], [fids[i] for i in keep],
                                   [queries[i] for i in keep])
                for i in keep:
                    m._place_of[fids[i]] = places[i]
                    if foreign[i]:
                        m._foreign.add(fids[i])
        now = time.time()
        for i in keep:
            if lags[i] is not None:
                self._lags.append((now - float(lags[i])) * 1e3)
        self.keyframes_added += len(keep)
        return len(keep)

    def refresh_counts(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._counts_at >= self.counts_every_s:
            self._counts_at = now
            self._counts_rev = self.seen_rev
            with contextlib.suppress(Exception):
                self.map_counts = self.store.stats()

    def stats(self) -> dict:
        lags = np.array(self._lags, np.float64)
        lag = ({"count": len(lags), "p50": round(float(np.percentile(lags, 50)), 1),
                "p99": round(float(np.percentile(lags, 99)), 1), "max": round(float(lags.max()), 1)}
               if len(lags) else {"count": 0})
        return {"keyframes_added": self.keyframes_added, "words_added": self.words_added,
                "catch_ups": self.catch_ups, "errors": self.errors, "seen_rev": self.seen_rev, "lag_ms": lag}
