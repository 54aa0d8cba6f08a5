"""Which daemon maps which robot (``[daemon] assignment``), when several daemons share one map.

* ``all`` (default, one daemon): every robot this daemon receives.
* ``list``: the robots whose id matches one of ``daemon.robots`` (glob patterns).
* ``rendezvous``: every daemon may receive every robot; each robot is mapped by exactly one of the *live* daemons,
  the one with the highest rendezvous (highest-random-weight) hash of (daemon id, robot id). The live daemons are
  the ``semslam/v1/alive/<daemon_id>`` liveliness tokens whose id matches ``daemon.peers``, followed with a
  liveliness subscriber with history (seeded by a liveliness query at start). When a daemon's token vanishes
  (it stopped, or its Zenoh session died: kill -9, a crash), each of its robots goes to the next highest hash;
  the other robots stay where they are (that is what rendezvous hashing buys over a modulo).

``owns(robot_id)`` runs in the Zenoh frame callback: a lock, a dict, a few hashes; it never calls Zenoh.
A robot handed away and later back is flagged (``take_resume``) so the daemon makes its mapper reload the robot's
place and resolver from the map (the other daemon mapped it meanwhile).

At-most-once per frame: ``DuplicateFrameError`` is what the mapper raises when, at write time, the map already holds the
frame (same robot, sequence number and capture stamp) written by another session; see docs/daemon.md.
"""

from __future__ import annotations

import fnmatch
import hashlib
import logging
import threading
import time
from collections.abc import Iterable
from typing import Any

from service.zenoh_session import PREFIX

log = logging.getLogger(__name__)

ALIVE_ANY = f"{PREFIX}/alive/*"
_CACHE_MAX = 8192  # robot -> owner answers kept per membership (cleared when it changes)


class DuplicateFrameError(Exception):
    """The frame is already in the map, written by another daemon (session): refused, nothing of it written."""

    reason = "duplicate_frame"


def weight(daemon_id: str, robot_id: str) -> int:
    """The rendezvous weight of a (daemon, robot) pair: the same in every process (no Python ``hash``)."""
    digest = hashlib.blake2b(f"{daemon_id}\0{robot_id}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big")


def rendezvous_owner(robot_id: str, daemons: Iterable[str]) -> str | None:
    """The daemon of ``daemons`` that maps ``robot_id`` (highest weight; ties: the larger id). None: no daemon."""
    best, best_w = None, -1
    for d in daemons:
        w = weight(d, robot_id)
        if w > best_w or (w == best_w and best is not None and d > best):
            best, best_w = d, w
    return best


def _daemon_of(key: str) -> str | None:
    parts = str(key).split("/")
    return parts[3] if len(parts) == 4 and f"{parts[0]}/{parts[1]}" == PREFIX and parts[2] == "alive" else None


class Assignment:
    """This daemon's share of the robots (see the module docstring)."""

    def __init__(self, daemon_id: str, mode: str = "all", robots: Iterable[str] = (), peers: str = "*") -> None:
        if mode not in ("all", "list", "rendezvous"):
            raise ValueError(f"assignment must be all, list or rendezvous, got {mode!r}")
        self.daemon_id = daemon_id
        self.mode = mode
        self.patterns = list(robots)
        self.peers = peers or "*"
        self._lock = threading.Lock()
        self._live: set[str] = {daemon_id}  # this daemon is always live to itself
        self._owner: dict[str, str | None] = {}
        self._owned: dict[str, None] = {}  # robots answered True (insertion-ordered, bounded)
        self._resume: set[str] = set()  # robots handed away since: reload their state when they come back
        self.changes = 0  # membership changes seen
        self.last_change: float | None = None  # time.time() of the last one
        self._sub = None

    @classmethod
    def from_settings(cls, daemon_id: str, daemon_settings: Any) -> Assignment:
        d = daemon_settings
        return cls(daemon_id, getattr(d, "assignment", "all"), getattr(d, "robots", ()), getattr(d, "peers", "*"))

    # --- membership ----------------------------------------------------------------------------------------------
    def start(self, session, timeout_s: float = 1.0) -> Assignment:
        """Follow the live daemons (rendezvous only): a liveliness subscriber with history, then a liveliness
        query (at most ``timeout_s``) so the first frames are assigned knowing the daemons already running."""
        if self.mode != "rendezvous":
            return self
        import zenoh

        def on_token(sample) -> None:  # a Zenoh thread: bookkeeping only, never the Zenoh API
            try:
                self.on_alive(_daemon_of(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                log.exception("liveliness sample %s", sample.key_expr)

        self._sub = session.liveliness().declare_subscriber(ALIVE_ANY, on_token, history=True)
        try:
            for reply in session.liveliness().get(ALIVE_ANY, timeout=timeout_s):
                if reply.ok is not None:
                    self.on_alive(_daemon_of(reply.ok.key_expr), True)
        except Exception as exc:  # the subscriber's history still brings them
            log.warning("liveliness query for the live daemons failed: %r", exc)
        log.info("robot assignment: rendezvous over %s (peers %r)", ", ".join(self.live()), self.peers)
        return self

    def stop(self) -> None:
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except Exception as exc:  # closed with its session
                log.debug("undeclare: %r", exc)
            self._sub = None

    def on_alive(self, daemon_id: str | None, present: bool) -> bool:
        """A daemon's token appeared (``present``) or vanished; returns True when the live set changed."""
        if daemon_id is None or daemon_id == self.daemon_id or not fnmatch.fnmatchcase(daemon_id, self.peers):
            return False
        with self._lock:
            if present == (daemon_id in self._live):
                return False
            if present:
                self._live.add(daemon_id)
            else:
                self._live.discard(daemon_id)
            self._owner.clear()
            self.changes += 1
            self.last_change = time.time()
        log.info("daemon %s %s: rendezvous over %d daemon(s)", daemon_id, "joined" if present else "left",
                 len(self._live))
        return True

    def live(self) -> list[str]:
        with self._lock:
            return sorted(self._live)

    # --- robots --------------------------------------------------------------------------------------------------
    def owner(self, robot_id: str) -> str | None:
        """The daemon that maps ``robot_id`` as this daemon sees it (all / list: this one or None)."""
        if self.mode == "all":
            return self.daemon_id
        if self.mode == "list":
            return self.daemon_id if any(fnmatch.fnmatchcase(robot_id, p) for p in self.patterns) else None
        with self._lock:
            if robot_id in self._owner:
                return self._owner[robot_id]
            if len(self._owner) >= _CACHE_MAX:
                self._owner.clear()
            o = self._owner[robot_id] = rendezvous_owner(robot_id, self._live)
            return o

    def owns(self, robot_id: str) -> bool:
        """Whether this daemon maps ``robot_id`` now (safe in a Zenoh callback)."""
        mine = self.owner(robot_id) == self.daemon_id
        if self.mode == "rendezvous":
            with self._lock:
                if mine:
                    self._owned[robot_id] = None
                    while len(self._owned) > _CACHE_MAX:
                        self._owned.pop(next(iter(self._owned)))
                elif self._owned.pop(robot_id, 0) is None:  # it was ours: handed away
                    self._resume.add(robot_id)
                    if len(self._resume) > _CACHE_MAX:
                        self._resume.clear()
        return mine

    def take_resume(self, robot_id: str) -> bool:
        """True once after ``robot_id`` was handed away and came back: its state must be reloaded from the map."""
        if robot_id not in self._resume or self.owner(robot_id) != self.daemon_id:
            return False  # (a frame queued before the hand-away: the flag waits for the robot's return)
        with self._lock:
            if robot_id in self._resume:
                self._resume.discard(robot_id)
                return True
            return False

    def snapshot(self) -> dict[str, Any]:
        """The ``assignment`` part of the statistics."""
        out: dict[str, Any] = {"mode": self.mode}
        if self.mode == "list":
            out["robots"] = list(self.patterns)
        elif self.mode == "rendezvous":
            out.update(peers=self.peers, daemons=self.live(), changes=self.changes, last_change=self.last_change)
        return out


__all__ = ["ALIVE_ANY", "Assignment", "DuplicateFrameError", "rendezvous_owner", "weight"]
