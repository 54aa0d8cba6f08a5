"""Load limits of the map API, shared by both transports (Zenoh and HTTP).

``Admission``: every query takes a slot of its class before any work is done (before an HTTP body is read, before
a Zenoh query is queued) and gives it back once it is answered. ``lookup`` (loop-closure lookups: an image decode
and the mapper) and ``query`` (everything else) have their own bounds; with no slot free the query is answered at
once with ``Busy`` (503, code ``busy``, HTTP ``Retry-After``), counted, and logged at most once per interval.
So a flood costs a counter increment per query and the memory of at most the bounded number of queries.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import Any

from .errors import Busy

log = logging.getLogger(__name__)

KINDS = ("query", "lookup")


class RateLimitedLog:
    """At most one log line per key and interval; the next line says how many were left out."""

    def __init__(self, logger: logging.Logger, interval_s: float) -> None:
        self.logger, self.interval_s = logger, float(interval_s)
        self._last: dict[str, float] = {}
        self._skipped: dict[str, int] = {}
        self._lock = threading.Lock()

    def warning(self, key: str, message: str, *args: Any) -> bool:
        now = time.monotonic()
        with self._lock:
            if now - self._last.get(key, -1e18) < self.interval_s:
                self._skipped[key] = self._skipped.get(key, 0) + 1
                return False
            self._last[key] = now
            skipped = self._skipped.pop(key, 0)
        if skipped:
            message += f" ({skipped} more since the last such line)"
        self.logger.warning(message, *args)
        return True


class Admission:
    """Bounded slots per query class. ``try_enter`` / ``leave`` (Zenoh: the pump takes the slot, the worker gives
    it back); ``slot(kind)`` context manager raising ``Busy`` (HTTP). Thread-safe."""

    def __init__(self, limits: Mapping[str, int], *, retry_after_s: float = 1.0, log_interval_s: float = 5.0,
                 on_busy: Callable[[str], None] | None = None) -> None:
        bad = [k for k, v in limits.items() if int(v) < 1]
        if bad:
            raise ValueError(f"admission limits must be >= 1: {bad}")
        self.limits = {k: int(v) for k, v in limits.items()}
        self.retry_after_s = float(retry_after_s)
        self._pending = dict.fromkeys(self.limits, 0)
        self.busy_counts = dict.fromkeys(self.limits, 0)
        self._on_busy = on_busy
        self._log = RateLimitedLog(log, log_interval_s)
        self._lock = threading.Lock()

    def try_enter(self, kind: str) -> bool:
        with self._lock:
            if self._pending[kind] >= self.limits[kind]:
                self.busy_counts[kind] += 1
                refused = True
            else:
                self._pending[kind] += 1
                refused = False
        if refused:
            if self._on_busy is not None:
                self._on_busy(kind)
            self._log.warning(kind, "map API busy: %d %s(s) in progress or waiting (the limit); refusing more "
                              "with 503 busy", self.limits[kind], kind)
        return not refused

    def leave(self, kind: str) -> None:
        with self._lock:
            if self._pending[kind] <= 0:
                raise RuntimeError(f"admission.leave({kind!r}) without a slot")
            self._pending[kind] -= 1

    def busy(self, kind: str) -> Busy:
        """The error for a refused query of ``kind``."""
        what = "lookups" if kind == "lookup" else "queries"
        return Busy(f"too many {what} in progress ({self.limits[kind]}); retry in {self.retry_after_s:g} s",
                    retry_after_s=self.retry_after_s)

    @contextmanager
    def slot(self, kind: str) -> Iterator[None]:
        if not self.try_enter(kind):
            raise self.busy(kind)
        try:
            yield
        finally:
            self.leave(kind)

    def pending(self, kind: str) -> int:
        with self._lock:
            return self._pending[kind]

    def pending_all(self) -> dict[str, int]:
        with self._lock:
            return dict(self._pending)

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {"pending": dict(self._pending), "limits": dict(self.limits), "busy": dict(self.busy_counts)}
