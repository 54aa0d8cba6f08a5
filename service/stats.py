"""Daemon statistics: counters, per-robot rates and latency percentiles, cheap to update and to snapshot.

Updated from the receive and processing threads under one short lock; ``snapshot()`` (the ``semslam/v1/stats``
reply and the periodic info log) copies a few numbers and takes percentiles of fixed-size windows.
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

_WINDOW = 2048  # latency samples kept for the percentiles
_RATE_WINDOW_S = 10.0  # per-robot rates are over the last 10 s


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


@dataclass
class RobotStats:
    received: int = 0
    processed: int = 0
    dropped: int = 0
    rejected: int = 0
    last_seq: int | None = None
    last_rx_seq: int | None = None
    missing: int = 0
    places: int = 0
    revisits: int = 0
    processed_times: deque = field(default_factory=deque)
    received_times: deque = field(default_factory=deque)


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
    """Counters of one daemon run (plus the map's place count at start, so ``places`` is the map's total)."""

    def __init__(self, daemon_id: str = "", places_at_start: int = 0) -> None:
        self._lock = threading.Lock()
        self.daemon_id = daemon_id
        self.started = time.time()
        self.received = 0
        self.processed = 0
        self.dropped = Counter()  # "queue_full" / "shutdown"
        self.rejected = Counter()  # by reason
        self.missing = 0  # sequence numbers skipped by robots (frames that never reached the daemon)
        self.failed = 0  # processing raised (mapper error): logged, counted, the daemon goes on
        self.places_at_start = places_at_start
        self.new_places = 0
        self.revisits = 0
        self.robots: dict[str, RobotStats] = {}
        self.processing_ms = LatencyWindow()
        self.receive_to_event_ms = LatencyWindow()
        self.queue_depth = 0

    def _robot(self, robot_id: str) -> RobotStats:
        r = self.robots.get(robot_id)
        if r is None:
            r = self.robots[robot_id] = RobotStats()
        return r

    def on_received(self, robot_id: str | None) -> None:
        with self._lock:
            self.received += 1
            if robot_id is None:  # rejected before a robot was known (bad key, too many robots)
                return
            r = self._robot(robot_id)
            r.received += 1
            _stamp(r.received_times, time.monotonic())

    def on_sequence(self, robot_id: str, seq: int) -> None:
        """Note an accepted frame's sequence number: a jump forward counts the frames that never arrived (lost
        upstream, or in the receive ring when the receive thread was starved). A jump back (robot restarted)
        is not counted."""
        with self._lock:
            r = self._robot(robot_id)
            if r.last_rx_seq is not None and seq > r.last_rx_seq + 1:
                self.missing += seq - r.last_rx_seq - 1
                r.missing += seq - r.last_rx_seq - 1
            r.last_rx_seq = seq

    def on_rejected(self, reason: str, robot_id: str | None = None) -> None:
        with self._lock:
            self.rejected[reason] += 1
            if robot_id is not None and robot_id in self.robots:
                self.robots[robot_id].rejected += 1

    def on_dropped(self, robot_id: str, why: str, n: int = 1) -> None:
        with self._lock:
            self.dropped[why] += n
            self._robot(robot_id).dropped += n

    def on_failed(self) -> None:
        with self._lock:
            self.failed += 1

    def on_processed(self, robot_id: str, seq: int, processing_ms: float, total_ms: float,
                     new_place: bool, revisit: bool) -> None:
        with self._lock:
            self.processed += 1
            r = self._robot(robot_id)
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

    def snapshot(self) -> dict[str, Any]:
        now = time.monotonic()
        with self._lock:
            robots = {
                rid: {
                    "received": r.received,
                    "processed": r.processed,
                    "dropped": r.dropped,
                    "rejected": r.rejected,
                    "last_seq": r.last_seq,
                    "missing": r.missing,
                    "new_places": r.places,
                    "revisits": r.revisits,
                    "rate_in_hz": round(_rate(r.received_times, now), 2),
                    "rate_processed_hz": round(_rate(r.processed_times, now), 2),
                }
                for rid, r in self.robots.items()
            }
            return {
                "daemon_id": self.daemon_id,
                "uptime_s": round(time.time() - self.started, 3),
                "received": self.received,
                "processed": self.processed,
                "dropped": dict(self.dropped),
                "dropped_total": sum(self.dropped.values()),
                "rejected": dict(self.rejected),
                "rejected_total": sum(self.rejected.values()),
                "failed": self.failed,
                "missing": self.missing,
                "queued": self.queue_depth,
                "places": self.places_at_start + self.new_places,
                "new_places": self.new_places,
                "revisits": self.revisits,
                "latency_ms": {
                    "processing": self.processing_ms.summary(),
                    "receive_to_event": self.receive_to_event_ms.summary(),
                },
                "robots": robots,
            }

    def log_line(self) -> str:
        s = self.snapshot()
        lat = s["latency_ms"]["processing"]
        return (
            f"received={s['received']} processed={s['processed']} dropped={s['dropped_total']} "
            f"rejected={s['rejected_total']}{' ' + str(s['rejected']) if s['rejected'] else ''} "
            f"missing={s['missing']} queued={s['queued']} places={s['places']} "
            f"revisits={s['revisits']} robots={len(s['robots'])} processing p50={lat['p50']} p99={lat['p99']} ms"
        )
