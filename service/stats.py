"""Daemon statistics: exact frame accounting, per-robot rates and latency percentiles, cheap to update and snapshot.

Accounting (one lock, so every ``snapshot()`` is exact)::

    received == processed + rejected + dropped + not_assigned + queued   (globally, per robot, unknown bucket)

``received`` is counted in the Zenoh callback, before any buffer can drop the sample. ``queued`` is every sample
received but not yet at an end: in the receive buffer, in a robot queue, or in a worker's hands (being decoded or
mapped). Each sample ends exactly once, as processed, rejected (by reason) or dropped (by reason), in the bucket it
was received in; ``queued`` is that difference, so it is exact by construction, also during shutdown.
``not_assigned``: frames of robots another daemon maps (``service.assignment``), ended in the Zenoh callback.

Buckets: a robot gets a slot (``robots[id]``) with its first valid frame; samples of ids without a slot (bad ids,
unknown ids, one robot too many, the first frames of a new robot) count in the one ``unknown`` bucket, so garbage
ids cannot grow the statistics. A new robot's first valid frame moves its ``received`` from ``unknown`` to the new
slot (``admit``). Slots of robots silent for ``ingest.robot_idle_s`` with nothing queued are freed (``expire_idle``).

``missing``: sequence numbers never received. A forward jump counts the skipped numbers, less the frames of that
robot received since the last known sequence number whose own number is unknown (dropped in the receive buffer,
or rejected before their attachment was read). A jump back, or forward by more than ``MAX_SEQ_JUMP``, restarts the
count (a publisher restart; logged).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

_WINDOW = 2048  # latency samples kept for the percentiles
_RATE_WINDOW_S = 10.0  # per-robot rates are over the last 10 s
MAX_SEQ_JUMP = 1_000_000  # a larger forward jump of a sequence number restarts the count instead of adding to missing
UNKNOWN = "(unknown)"


class LatencyWindow:
    """The last ``size`` latencies (ms) in a ring; p50 / p99 / max over them."""

    def __init__(self, size: int = _WINDOW) -> None:
        self._values = np.zeros(size, dtype=np.float64)
        self._n = 0

    def add(self, ms: float) -> None:
        self._values[self._n % len(self._values)] = ms
        self._n += 1

    def summary(self) -> dict[str, float | int | None]:
        k = min(self._n, len(self._values))
        if k == 0:
            return {"count": 0, "p50": None, "p99": None, "max": None}
        v = self._values[:k]
        p50, p99 = np.percentile(v, [50, 99])
        return {"count": self._n, "p50": round(float(p50), 3), "p99": round(float(p99), 3),
                "max": round(float(v.max()), 3)}


@dataclass(eq=False)
class RobotStats:
    """One bucket: a robot's slot, or the unknown-robot bucket."""

    robot_id: str
    received: int = 0
    processed: int = 0
    dropped: int = 0
    rejected: int = 0
    not_assigned: int = 0  # frames of this robot another daemon maps (service.assignment)
    last_seq: int | None = None  # of the last processed frame
    last_rx_seq: int | None = None  # the last sequence number received
    unseq: int = 0  # frames received since last_rx_seq whose own sequence number is unknown
    missing: int = 0
    seq_restarts: int = 0
    places: int = 0
    revisits: int = 0
    next_auto_seq: int | None = None  # sequence numbers for publishers that send none (None: not started)
    last_seen: float = field(default_factory=time.monotonic)
    processed_times: deque = field(default_factory=deque)
    received_times: deque = field(default_factory=deque)

    @property
    def queued(self) -> int:
        return self.received - self.processed - self.rejected - self.dropped - self.not_assigned

    def counts(self) -> dict[str, int]:
        return {"received": self.received, "processed": self.processed, "rejected": self.rejected,
                "dropped": self.dropped, "not_assigned": self.not_assigned, "queued": self.queued}


def _stamp(times: deque, now: float) -> None:
    """Append ``now``, forgetting stamps older than the rate window (and beyond 20,000 entries)."""
    times.append(now)
    while times and (now - times[0] > _RATE_WINDOW_S or len(times) > 20_000):
        times.popleft()


def _rate(times: deque, now: float) -> float:
    """Events per second over the stamps kept (the last 10 s)."""
    while times and now - times[0] > _RATE_WINDOW_S:
        times.popleft()
    if len(times) < 2:
        return len(times) / _RATE_WINDOW_S
    return (len(times) - 1) / max(times[-1] - times[0], 1e-3)


class Stats:
    """Counters of one daemon run (plus the map's place count at start, so ``places`` is the map's total).

    Receive side: ``bucket_of(id)`` + ``on_received(bucket)`` in the Zenoh callback; every sample then ends with
    one of ``on_processed`` / ``on_rejected`` / ``on_dropped`` on the bucket it was received in."""

    def __init__(self, daemon_id: str = "", places_at_start: int = 0) -> None:
        self._lock = threading.Lock()
        self.daemon_id = daemon_id
        self.started = time.time()
        self.received = 0
        self.processed = 0
        self.dropped = Counter()  # by reason: receive_buffer, queue_full, memory_budget, shutdown
        self.rejected = Counter()  # by reason (frame_decoding.REJECT_REASONS)
        self.warnings = Counter()  # accepted with a fallback (e.g. an rmw attachment that did not parse)
        self.not_assigned = 0  # frames of robots another daemon maps
        self.missing = 0
        self.seq_restarts = 0
        self.places_at_start = places_at_start
        self.new_places = 0
        self.revisits = 0
        self.robots_expired = 0
        self.unknown = RobotStats(UNKNOWN)
        self.robots: dict[str, RobotStats] = {}
        #: the mapper's view of the map (``Mapper.map_info``: own / map / catch_up, kept by its follower thread,
        #: no database access here); None: ``places`` counts the places at start plus this daemon's new ones
        self.map_view: Any = None
        self.processing_ms = LatencyWindow()
        self.receive_to_event_ms = LatencyWindow()

    # --- buckets -------------------------------------------------------------------------------------------------
    def bucket_of(self, robot_id: str | None) -> RobotStats:
        """The robot's slot if it has one, else the unknown bucket (a dict read: safe in a Zenoh callback)."""
        return (self.robots.get(robot_id) if robot_id is not None else None) or self.unknown

    def admit(self, robot_id: str, bucket: RobotStats, max_robots: int) -> RobotStats | None:
        """A valid frame of ``robot_id`` received in ``bucket``: the robot's slot (created, and the frame's
        ``received`` moved into it, when the robot is new), or None when ``max_robots`` slots are taken."""
        with self._lock:
            r = self.robots.get(robot_id)
            if r is None:
                if len(self.robots) >= max_robots:
                    return None
                r = self.robots[robot_id] = RobotStats(robot_id)
            if bucket is not r:
                bucket.received -= 1
                r.received += 1
                _stamp(r.received_times, time.monotonic())
            return r

    def expire_idle(self, idle_s: float, now: float | None = None) -> list[str]:
        """Free the slots of robots silent for ``idle_s`` with nothing queued; returns their ids."""
        now = time.monotonic() if now is None else now
        with self._lock:
            gone = [rid for rid, r in self.robots.items() if now - r.last_seen > idle_s and r.queued == 0]
            for rid in gone:
                del self.robots[rid]
            self.robots_expired += len(gone)
        return gone

    # --- events --------------------------------------------------------------------------------------------------
    def on_received(self, bucket: RobotStats) -> None:
        now = time.monotonic()
        with self._lock:
            self.received += 1
            bucket.received += 1
            bucket.last_seen = now
            if bucket is not self.unknown:
                _stamp(bucket.received_times, now)

    def on_sequence(self, bucket: RobotStats, seq: int | None) -> None:
        """Note a received frame's sequence number (None: a frame whose number is unknown)."""
        with self._lock:
            if seq is None:
                bucket.unseq += 1
                return
            last = bucket.last_rx_seq
            if last is not None:
                jump = seq - last
                if jump > MAX_SEQ_JUMP or jump <= 0:
                    bucket.seq_restarts += 1
                    self.seq_restarts += 1
                    log.info("robot %s: sequence number %d after %d: counting from here (publisher restart?)",
                             bucket.robot_id, seq, last)
                else:
                    gap = max(0, jump - 1 - bucket.unseq)
                    bucket.missing += gap
                    self.missing += gap
            bucket.last_rx_seq = seq
            bucket.unseq = 0

    def auto_seq(self, bucket: RobotStats, start: Callable[[], int] | None = None) -> int:
        """The next sequence number for a robot whose publisher sends none; the first one is ``start()`` (e.g.
        after the robot's last stored sequence number, so a restarted daemon continues its numbering), else 0."""
        if bucket.next_auto_seq is None:  # only the receive thread assigns: no race on the first one
            first = start() if start is not None else 0
            with self._lock:
                if bucket.next_auto_seq is None:
                    bucket.next_auto_seq = first
        with self._lock:
            bucket.next_auto_seq += 1
            return bucket.next_auto_seq - 1

    def on_rejected(self, reason: str, bucket: RobotStats | None = None) -> None:
        with self._lock:
            self.rejected[reason] += 1
            (bucket or self.unknown).rejected += 1

    def on_dropped(self, bucket: RobotStats, why: str, n: int = 1) -> None:
        with self._lock:
            self.dropped[why] += n
            bucket.dropped += n

    def on_not_assigned(self, bucket: RobotStats) -> None:
        """A frame of a robot another daemon maps: ends here; its sequence number counts as unknown (no
        ``missing`` gap when the robot comes back)."""
        with self._lock:
            self.not_assigned += 1
            bucket.not_assigned += 1
            bucket.unseq += 1

    def on_warning(self, reason: str) -> None:
        with self._lock:
            self.warnings[reason] += 1

    def on_processed(self, bucket: RobotStats, seq: int, processing_ms: float, total_ms: float,
                     new_place: bool, revisit: bool) -> None:
        with self._lock:
            self.processed += 1
            r = bucket
            r.processed += 1
            r.last_seq = seq
            _stamp(r.processed_times, time.monotonic())
            if new_place:
                self.new_places += 1
                r.places += 1
            if revisit:
                self.revisits += 1
                r.revisits += 1
            self.processing_ms.add(processing_ms)
            self.receive_to_event_ms.add(total_ms)

    # --- reading -------------------------------------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        view = None
        if self.map_view is not None:
            try:
                view = self.map_view()
            except Exception:  # a stats answer never fails over it
                view = None
        snap = self._snapshot()
        if view:
            mp = view.get("map") or {}
            if "places" in mp:
                snap["places"] = max(int(mp["places"]), snap["places"])  # the map's (others' places too)
            snap["map"] = mp
            snap["own"] = view.get("own")
            snap["catch_up"] = view.get("catch_up")
        return snap

    def _snapshot(self) -> dict[str, Any]:
        now = time.monotonic()
        with self._lock:
            robots = {
                rid: {
                    **r.counts(),
                    "last_seq": r.last_seq,
                    "missing": r.missing,
                    "seq_restarts": r.seq_restarts,
                    "new_places": r.places,
                    "revisits": r.revisits,
                    "idle_s": round(now - r.last_seen, 3),
                    "rate_in_hz": round(_rate(r.received_times, now), 2),
                    "rate_processed_hz": round(_rate(r.processed_times, now), 2),
                }
                for rid, r in self.robots.items()
            }
            dropped_total = sum(self.dropped.values())
            rejected_total = sum(self.rejected.values())
            return {
                "daemon_id": self.daemon_id,
                "uptime_s": round(time.time() - self.started, 3),
                "received": self.received,
                "processed": self.processed,
                "dropped": dict(self.dropped),
                "dropped_total": dropped_total,
                "rejected": dict(self.rejected),
                "rejected_total": rejected_total,
                "not_assigned": self.not_assigned,
                "queued": self.received - self.processed - dropped_total - rejected_total - self.not_assigned,
                "failed": self.rejected.get("processing_failed", 0),
                "warnings": dict(self.warnings),
                "missing": self.missing,
                "seq_restarts": self.seq_restarts,
                "places": self.places_at_start + self.new_places,
                "new_places": self.new_places,
                "revisits": self.revisits,
                "robots_expired": self.robots_expired,
                "latency_ms": {
                    "processing": self.processing_ms.summary(),
                    "receive_to_event": self.receive_to_event_ms.summary(),
                },
                "unknown_robots": self.unknown.counts(),
                "robots": robots,
            }

    def log_line(self) -> str:
        s = self.snapshot()
        lat = s["latency_ms"]["processing"]
        na = f" not_assigned={s['not_assigned']}" if s["not_assigned"] else ""
        return (
            f"received={s['received']} processed={s['processed']} dropped={s['dropped_total']}"
            f"{' ' + str(s['dropped']) if s['dropped'] else ''} "
            f"rejected={s['rejected_total']}{' ' + str(s['rejected']) if s['rejected'] else ''} "
            f"queued={s['queued']}{na} missing={s['missing']} places={s['places']} "
            f"revisits={s['revisits']} robots={len(s['robots'])} processing p50={lat['p50']} p99={lat['p99']} ms"
        )
