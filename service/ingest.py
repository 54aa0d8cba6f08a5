"""Frames in: Zenoh receive threads -> bounded per-robot queues -> processing workers -> the mapper.

* ``Receiver``: one subscriber per key expression (native frames, each configured ROS 2 topic), each with a
  ``RingChannel`` (the network thread never waits on us: a full ring drops its oldest sample) drained by its own
  thread. The thread only checks the frame (``frame_decoding.check_*``: no pixel decoding) and offers it.
* ``FrameQueues``: one bounded queue per robot with an explicit full-queue policy (``drop_oldest`` keeps the
  newest; ``drop_newest`` keeps what is queued), every drop counted; one byte budget
  (``ingest.max_queued_bytes``) over all queues bounds the memory whatever the number of robots.
  ``ingest.workers`` threads take frames; a robot is never in two workers at once, so each robot's frames are
  processed in order while robots are independent. Workers decode (JPEG / PNG / raw -> BGR or grey uint8), call
  ``processor.process_frame`` and hand the outcome to ``on_outcome`` (the daemon publishes the event).
* Rejections are counted by reason (``frame_decoding.REJECT_REASONS``) and logged at most once per reason per
  ``ingest.reject_log_interval_s``. Nothing on this path touches stored data before a frame is accepted.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from service import frame_decoding as fd
from service.config import ROBOT_ID_PATTERN, IngestSettings, Ros2TopicSettings
from service.stats import Stats
from service.zenoh_session import FRAMES_ANY_ROBOT, robot_of_frames_key

log = logging.getLogger(__name__)


class FrameProcessor(Protocol):
    """What the workers drive: ``service.mapper.Mapper`` (or a fake in tests)."""

    def process_frame(self, robot_id: str, image: np.ndarray, seq: int, stamp: float,
                      source: str | None = None) -> Any: ...


OutcomeHandler = Callable[[fd.PendingFrame, Any, float, float], None]  # frame, outcome, processing ms, total ms


class RateLimitedLog:
    """At most one warning per key per interval; the next one says how many were suppressed."""

    def __init__(self, interval_s: float, logger: logging.Logger = log) -> None:
        self.interval_s = interval_s
        self._logger = logger
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self._lock = threading.Lock()

    def warning(self, key: str, msg: str) -> None:
        now = time.monotonic()
        with self._lock:
            if now - self._last.get(key, -1e18) < self.interval_s:
                self._suppressed[key] = self._suppressed.get(key, 0) + 1
                return
            self._last[key] = now
            n = self._suppressed.pop(key, 0)
        self._logger.warning("%s%s", msg, f" (+{n} more like it since the last report)" if n else "")


class FrameQueues:
    """Bounded per-robot queues and the processing workers (see the module docstring)."""

    def __init__(self, processor: FrameProcessor, settings: IngestSettings, stats: Stats,
                 on_outcome: OutcomeHandler | None = None, reject_log: RateLimitedLog | None = None) -> None:
        self.processor = processor
        self.settings = settings
        self.stats = stats
        self.on_outcome = on_outcome
        self.reject_log = reject_log or RateLimitedLog(settings.reject_log_interval_s)
        self._fail_log = RateLimitedLog(settings.reject_log_interval_s)
        self._cond = threading.Condition()
        self._queues: dict[str, deque[fd.PendingFrame]] = {}
        self._ready: deque[str] = deque()  # robots with queued frames and no worker on them
        self._busy: set[str] = set()
        self._queued = 0
        self._queued_bytes = 0
        self._stopping = False
        self._accepting = True
        self._threads: list[threading.Thread] = []

    # --- receive side (never blocks beyond a short lock) -------------------------------------------------------
    def admit(self, robot_id: str) -> None:
        """Raise ``Rejected`` for an invalid robot id or one robot too many."""
        if not ROBOT_ID_PATTERN.fullmatch(robot_id):
            raise fd.Rejected("bad_robot_id", f"{robot_id!r}")
        if robot_id not in self._queues:
            with self._cond:
                if robot_id not in self._queues:
                    if len(self._queues) >= self.settings.max_robots:
                        raise fd.Rejected("too_many_robots", f"{robot_id!r}: already {len(self._queues)} robots")
                    self._queues[robot_id] = deque()

    def offer(self, frame: fd.PendingFrame) -> bool:
        """Queue a checked frame; returns False when it was dropped (full queue under drop_newest, or stopping)."""
        with self._cond:
            if not self._accepting:
                self.stats.on_dropped(frame.robot_id, "shutdown")
                return False
            q = self._queues.setdefault(frame.robot_id, deque())
            if len(q) >= self.settings.queue_size:
                self.stats.on_dropped(frame.robot_id, "queue_full")
                if self.settings.queue_policy == "drop_newest":
                    return False
                self._queued_bytes -= q.popleft().nbytes
                self._queued -= 1
            # one budget for all queues: make room from this robot's own queue first (under drop_oldest)
            while self._queued_bytes + frame.nbytes > self.settings.max_queued_bytes:
                if not q or self.settings.queue_policy == "drop_newest":
                    self.stats.on_dropped(frame.robot_id, "memory_budget")
                    return False
                self._queued_bytes -= q.popleft().nbytes
                self._queued -= 1
                self.stats.on_dropped(frame.robot_id, "memory_budget")
            q.append(frame)
            self._queued += 1
            self._queued_bytes += frame.nbytes
            self.stats.queue_depth = self._queued
            if frame.robot_id not in self._busy and frame.robot_id not in self._ready:
                self._ready.append(frame.robot_id)
                self._cond.notify()
        return True

    def reject(self, exc: fd.Rejected, robot_id: str | None, source: str) -> None:
        self.stats.on_rejected(exc.reason, robot_id)
        self.reject_log.warning(exc.reason, f"rejected frame from {source}: {exc}")

    # --- workers -----------------------------------------------------------------------------------------------
    def start(self) -> None:
        for i in range(self.settings.workers):
            t = threading.Thread(target=self._work, name=f"semslam-worker-{i}", daemon=True)
            t.start()
            self._threads.append(t)

    def _take(self) -> fd.PendingFrame | None:
        with self._cond:
            while not self._ready and not self._stopping:
                self._cond.wait()
            if self._stopping:
                return None
            rid = self._ready.popleft()
            frame = self._queues[rid].popleft()
            self._queued -= 1
            self._queued_bytes -= frame.nbytes
            self.stats.queue_depth = self._queued
            self._busy.add(rid)
            return frame

    def _done(self, robot_id: str) -> None:
        with self._cond:
            self._busy.discard(robot_id)
            if self._queues[robot_id] and not self._stopping:
                self._ready.append(robot_id)
                self._cond.notify()
            self._cond.notify_all()  # wake wait_idle

    def _work(self) -> None:
        while True:
            frame = self._take()
            if frame is None:
                return
            try:
                self._process(frame)
            finally:
                self._done(frame.robot_id)

    def _process(self, frame: fd.PendingFrame) -> None:
        t0 = time.monotonic()
        try:
            image = fd.decode_pixels(frame)
        except fd.Rejected as exc:
            self.reject(exc, frame.robot_id, frame.source)
            return
        try:
            outcome = self.processor.process_frame(frame.robot_id, image, frame.seq, frame.stamp, frame.source)
        except Exception as exc:  # a mapper failure on one frame must not stop the daemon
            self.stats.on_failed()
            self._fail_log.warning(type(exc).__name__, f"processing {frame.source} failed: {exc!r}")
            log.debug("processing failed", exc_info=True)
            return
        t1 = time.monotonic()
        processing_ms = (t1 - t0) * 1e3
        total_ms = (t1 - frame.received) * 1e3
        self.stats.on_processed(
            frame.robot_id, frame.seq, processing_ms, total_ms,
            bool(getattr(outcome, "new_place", False)), getattr(outcome, "revisit", None) is not None,
        )  # fmt: skip
        if self.on_outcome is not None:
            try:
                self.on_outcome(frame, outcome, processing_ms, total_ms)
            except Exception as exc:
                self._fail_log.warning("on_outcome", f"publishing the event of {frame.source} failed: {exc!r}")

    def stop_accepting(self) -> None:
        with self._cond:
            self._accepting = False

    def stop(self, timeout: float = 5.0) -> bool:
        """Stop taking frames, drop what is queued (counted as ``shutdown``), let workers finish the frame in hand.
        Returns True when every worker ended within ``timeout``."""
        with self._cond:
            self._accepting = False
            self._stopping = True
            for rid, q in self._queues.items():
                if q:
                    self.stats.on_dropped(rid, "shutdown", len(q))
                    q.clear()
            self._queued = 0
            self._queued_bytes = 0
            self.stats.queue_depth = 0
            self._ready.clear()
            self._cond.notify_all()
        deadline = time.monotonic() + timeout
        for t in self._threads:
            t.join(max(0.0, deadline - time.monotonic()))
        return not any(t.is_alive() for t in self._threads)

    def wait_idle(self, timeout: float) -> bool:
        """Wait until nothing is queued or in hand (tests, benchmarks)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._queued or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.05))
        return True


# --- Zenoh side ----------------------------------------------------------------------------------------------------


@dataclass
class Subscription:
    """One key expression to follow and how to read what arrives on it."""

    key: str
    kind: str  # "native" or "ros2"
    message: str = "image"  # ros2: "image" / "compressed"
    robot_id: str | None = None  # ros2: fixed robot id; None: from the key
    robot_chunk: int = 1  # ros2 without robot_id: index of the key chunk naming the robot
    _seq: int = 0

    def next_seq(self) -> int:
        self._seq += 1
        return self._seq - 1


def ros2_subscription(t: Ros2TopicSettings) -> Subscription:
    """The key expression and robot id for a configured ROS 2 topic (see docs/readme/30-service.md)."""
    topic = t.topic.strip("/")
    type_name = "Image_" if t.message == "image" else "CompressedImage_"
    ns = t.bridge_namespace.strip("/")
    if t.key:
        key = t.key
    elif t.transport == "rmw_zenoh":
        key = f"{t.domain_id}/{topic}/sensor_msgs::msg::dds_::{type_name}/*"
    else:
        key = f"{ns}/{topic}" if ns else topic
    robot_chunk = 1 if t.transport == "rmw_zenoh" else (len(ns.split("/")) if ns else 0)
    robot_id = t.robot_id
    if robot_id is None and not t.key:
        robot_id = topic.split("/")[0]
        if not ROBOT_ID_PATTERN.fullmatch(robot_id):
            raise ValueError(f"ROS 2 topic {t.topic!r}: cannot use {robot_id!r} as robot id; set robot_id")
    return Subscription(key, "ros2", t.message, robot_id, robot_chunk)


def subscriptions(settings: IngestSettings) -> list[Subscription]:
    subs = [Subscription(FRAMES_ANY_ROBOT, "native")] if settings.native_frames else []
    subs += [ros2_subscription(t) for t in settings.ros2]
    return subs


class Receiver:
    """Subscribers (ring channels) and their receive threads; ``stop()`` undeclares them (no new frames)."""

    def __init__(self, session, queues: FrameQueues, settings: IngestSettings, stats: Stats) -> None:
        self.session = session
        self.queues = queues
        self.settings = settings
        self.stats = stats
        self.limits = fd.Limits(settings.max_payload_bytes, settings.max_image_pixels)
        self.subs = subscriptions(settings)
        self._declared: list[tuple[Any, threading.Thread]] = []

    def start(self) -> None:
        import zenoh

        for spec in self.subs:
            sub = self.session.declare_subscriber(spec.key, zenoh.handlers.RingChannel(self.settings.receive_buffer))
            t = threading.Thread(target=self._loop, args=(sub.handler, spec), name=f"semslam-rx-{spec.key}",
                                 daemon=True)
            self._declared.append((sub, t))
            t.start()
            log.info("following %s (%s)", spec.key, spec.kind if spec.kind == "native" else f"ROS 2 {spec.message}")

    def _loop(self, handler, spec: Subscription) -> None:
        import zenoh

        while True:
            try:
                sample = handler.recv()
            except zenoh.ZError:
                return  # undeclared: channel closed
            try:
                self.handle(sample, spec)
            except Exception:  # never let one sample end the receive thread
                self.stats.on_rejected("internal_error")
                log.exception("unexpected error on a frame from %s", spec.key)

    def handle(self, sample, spec: Subscription) -> None:
        key = str(sample.key_expr)
        if spec.kind == "native":
            robot_id = robot_of_frames_key(key)
        else:
            robot_id = spec.robot_id
            if robot_id is None:
                parts = key.split("/")
                robot_id = parts[spec.robot_chunk] if len(parts) > spec.robot_chunk else None
        if robot_id is None:
            self.stats.on_received(None)
            self.queues.reject(fd.Rejected("bad_robot_id", f"key {key!r}"), None, key)
            return
        try:
            self.queues.admit(robot_id)
        except fd.Rejected as exc:
            self.stats.on_received(None)
            self.queues.reject(exc, None, key)
            return
        self.stats.on_received(robot_id)
        att = sample.attachment
        att = att.to_bytes() if att is not None else None
        payload = sample.payload.to_bytes()
        try:
            if spec.kind == "native":
                frame = fd.check_native(robot_id, payload, str(sample.encoding), att, self.limits, source=key)
            else:
                frame = fd.check_ros2(robot_id, spec.message, payload, att, self.limits, spec.next_seq(), source=key)
        except fd.Rejected as exc:
            self.queues.reject(exc, robot_id, key)
            return
        frame.source = f"{key}#{frame.seq}"
        self.stats.on_sequence(robot_id, frame.seq)
        self.queues.offer(frame)

    def stop(self) -> None:
        for sub, _ in self._declared:
            try:
                sub.undeclare()
            except Exception as exc:  # already closed with its session
                log.debug("undeclare: %r", exc)
        for _, t in self._declared:
            t.join(2.0)
        self._declared.clear()
