"""A stand-in for service.mapper.Mapper in ingest unit tests: records calls, can be made slow or blocked."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field


@dataclass
class FakeOutcome:
    robot_id: str
    seq: int
    stamp: float
    place_id: int = 1
    new_place: bool = False
    similarity: float = 8.0
    frame_id: int | None = None
    revisit: object = None
    candidates: list = field(default_factory=list)
    timings_ms: dict = field(default_factory=dict)


class FakeProcessor:
    def __init__(self, delay_s: float = 0.0) -> None:
        self.delay_s = delay_s
        self.calls: list[tuple[str, int, tuple]] = []
        self.gate = threading.Event()
        self.gate.set()
        self.active: dict[str, int] = {}
        self.overlap = False  # set if one robot was ever in two workers at once
        self._lock = threading.Lock()

    def process_frame(self, robot_id, image, seq, stamp, source=None):
        with self._lock:
            self.active[robot_id] = self.active.get(robot_id, 0) + 1
            if self.active[robot_id] > 1:
                self.overlap = True
        try:
            self.gate.wait(10)
            if self.delay_s:
                time.sleep(self.delay_s)
            with self._lock:
                self.calls.append((robot_id, seq, image.shape))
            return FakeOutcome(robot_id, seq, stamp, new_place=seq == 0)
        finally:
            with self._lock:
                self.active[robot_id] -= 1


class FakeStore:
    """A map store stand-in for a daemon with a fake processor (the daemon asks it for the place count)."""

    def __init__(self, places: int = 0) -> None:
        self.places = places

    def count_places(self):
        return self.places

    def close(self):
        pass
