"""Frames in: Zenoh callback (count) -> receive buffer -> receive thread (check) -> per-robot queues -> workers.

* ``Receiver``: one subscriber per key expression (native frames, each configured ROS 2 topic) with a callback that
  only counts the sample as received for its robot (``Stats.on_received``) and appends it to one bounded buffer
  (``ingest.receive_buffer``); it never blocks and never calls the Zenoh API, so the session's network thread never
  waits on us. A full buffer drops the sample, counted under ``dropped["receive_buffer"]``. One receive thread
  drains the buffer, checks each frame (``frame_decoding.check_*``: no pixel decoding) and offers it.
* ``FrameQueues``: one bounded queue per robot with an explicit full-queue policy (``drop_oldest`` keeps the
  newest; ``drop_newest`` keeps what is queued), every drop counted; one byte budget
  (``ingest.max_queued_bytes``) over all queues bounds the memory whatever the number of robots.
  ``ingest.workers`` threads take frames; a robot is never in two workers at once, so each robot's frames are
  processed in order while robots are independent. Workers decode (JPEG / PNG / WebP / raw -> BGR or grey uint8),
  call ``processor.process_frame`` and hand the outcome to ``on_outcome`` (the daemon publishes the event).
* Every sample ends once: processed, rejected (``frame_decoding.REJECT_REASONS``) or dropped, in the statistics
  bucket it was received in, so ``received == processed + rejected + dropped + queued`` holds at every snapshot
  (``service.stats``). A robot id takes a slot only with its first valid frame; idle slots are freed
  (``ingest.robot_idle_s``).
* Rejections are logged at most once per reason per ``ingest.reject_log_interval_s`` and published as a
  ``rejected`` event on the robot's events key at most once per robot per ``ingest.reject_event_interval_s``.
  Nothing on this path touches stored data before a frame is accepted.
"""

from __future__ import annotations

import inspect
import logging
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from service import frame_decoding as fd
from service import ros2_cdr
from service.assignment import Assignment, DuplicateFrameError
from service.config import ROBOT_ID_PATTERN, ROBOT_PLACEHOLDER, IngestSettings, Ros2TopicSettings
from service.odometry import PoseTracks, odometry_key
from service.stats import RobotStats, Stats
from service.zenoh_session import FRAMES_ANY_ROBOT, robot_of_frames_key

log = logging.getLogger(__name__)


class FrameProcessor(Protocol):
    """What the workers drive: ``service.mapper.Mapper`` (or a fake in tests)."""

    def process_frame(self, robot_id: str, image: np.ndarray, seq: int, stamp: float,
                      source: str | None = None) -> Any: ...


OutcomeHandler = Callable[[fd.PendingFrame, Any, float, float], None]  # frame, outcome, processing ms, total ms
RejectHandler = Callable[[str, dict], None]  # robot id, the `rejected` event


class RejectEvents:
    """At most one ``rejected`` event per robot id per ``interval_s`` (the next one carries the count of those
    suppressed meanwhile). The per-id state is an LRU of ``max_ids`` entries, so garbage ids cannot grow it."""

    def __init__(self, interval_s: float, publish: RejectHandler, max_ids: int = 1024) -> None:
        self.interval_s = interval_s
        self.publish = publish
        self.max_ids = max_ids
        self._state: OrderedDict[str, list] = OrderedDict()  # robot id -> [last sent (monotonic), suppressed]
        self._lock = threading.Lock()

    def note(self, robot_id: str, reason: str, detail: str, seq: int | None = None) -> bool:
        now = time.monotonic()
        with self._lock:
            st = self._state.get(robot_id)
            if st is not None and now - st[0] < self.interval_s:
                st[1] += 1
                return False
            suppressed = st[1] if st is not None else 0
            self._state[robot_id] = [now, 0]
            self._state.move_to_end(robot_id)
            while len(self._state) > self.max_ids:
                self._state.popitem(last=False)
        event = {"type": "rejected", "robot_id": robot_id, "reason": reason, "detail": detail[:500], "seq": seq,
                 "suppressed_since_last": suppressed, "at": time.time()}
        try:
            self.publish(robot_id, event)
        except Exception as exc:  # publishing must never break the frame path
            log.debug("rejected event for %s: %r", robot_id, exc)
        return True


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
                 on_outcome: OutcomeHandler | None = None, reject_log: RateLimitedLog | None = None,
                 on_reject: RejectHandler | None = None, before_frame: Callable[[str], None] | None = None) -> None:
        self.processor = processor
        self.before_frame = before_frame  # called in the worker before each frame (the daemon: hand-over resume)
        self.settings = settings
        self.stats = stats
        self.on_outcome = on_outcome
        self.reject_log = reject_log or RateLimitedLog(settings.reject_log_interval_s)
        self.reject_events = RejectEvents(settings.reject_event_interval_s, on_reject) if on_reject else None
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
        try:
            self._takes_pose = "pose" in inspect.signature(processor.process_frame).parameters
        except (TypeError, ValueError):
            self._takes_pose = False

    @property
    def depth(self) -> int:
        """Frames waiting in the robot queues (not counting those in a worker's hands)."""
        return self._queued

    # --- receive side (never blocks beyond a short lock) -------------------------------------------------------
    def offer(self, frame: fd.PendingFrame) -> bool:
        """Queue a checked frame; returns False when it was dropped (full queue under drop_newest, or stopping).
        A frame offered without a statistics bucket (tests, benchmarks) is counted as received here."""
        if frame.bucket is None:
            self.stats.on_received(self.stats.bucket_of(frame.robot_id))
            frame.bucket = self.stats.admit(frame.robot_id, self.stats.bucket_of(frame.robot_id), 1 << 30)
        bucket = frame.bucket
        with self._cond:
            if not self._accepting:
                self.stats.on_dropped(bucket, "shutdown")
                return False
            q = self._queues.setdefault(frame.robot_id, deque())
            if len(q) >= self.settings.queue_size:
                if self.settings.queue_policy == "drop_newest":
                    self.stats.on_dropped(bucket, "queue_full")
                    return False
                self._drop_oldest(q, "queue_full")
            # one budget for all queues: make room from this robot's own queue first (under drop_oldest)
            while self._queued_bytes + frame.nbytes > self.settings.max_queued_bytes:
                if not q or self.settings.queue_policy == "drop_newest":
                    self.stats.on_dropped(bucket, "memory_budget")
                    return False
                self._drop_oldest(q, "memory_budget")
            q.append(frame)
            self._queued += 1
            self._queued_bytes += frame.nbytes
            if frame.robot_id not in self._busy and frame.robot_id not in self._ready:
                self._ready.append(frame.robot_id)
                self._cond.notify()
        return True

    def _drop_oldest(self, q: deque, why: str) -> None:
        old = q.popleft()
        self._queued_bytes -= old.nbytes
        self._queued -= 1
        self.stats.on_dropped(old.bucket, why)

    def reject(self, exc: fd.Rejected, bucket: RobotStats | None, robot_id: str | None, source: str) -> None:
        """Count a rejected sample in ``bucket``, log it (rate-limited), publish the ``rejected`` event."""
        self.stats.on_rejected(exc.reason, bucket)
        self.reject_log.warning(exc.reason, f"rejected frame from {source}: {exc}")
        if self.reject_events is not None and robot_id is not None and ROBOT_ID_PATTERN.fullmatch(robot_id):
            self.reject_events.note(robot_id, exc.reason, exc.detail, exc.seq)

    def expire_idle(self) -> list[str]:
        """Free the slots (statistics and queue) of robots silent for ``ingest.robot_idle_s``."""
        gone = self.stats.expire_idle(self.settings.robot_idle_s)
        if gone:
            with self._cond:
                for rid in gone:
                    q = self._queues.get(rid)
                    if q is not None and not q and rid not in self._busy:
                        del self._queues[rid]
            log.info("freed the slots of %d idle robot(s): %s", len(gone), ", ".join(gone[:10]))
        return gone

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
            exc.seq = frame.seq
            self.reject(exc, frame.bucket, frame.robot_id, frame.source)
            return
        except Exception as exc:  # a codec crash is a bad frame, not a dead worker
            self.reject(fd.Rejected("corrupt_image", f"decoder raised {exc!r}", frame.seq), frame.bucket,
                        frame.robot_id, frame.source)
            return
        try:
            if self.before_frame is not None:
                self.before_frame(frame.robot_id)
            outcome = self._call_processor(frame, image)
        except DuplicateFrameError as exc:  # another daemon wrote this frame first (a hand-over): refused, counted
            self.stats.on_rejected(DuplicateFrameError.reason, frame.bucket)
            self._fail_log.warning(DuplicateFrameError.reason, f"{frame.source}: {exc}")
            return
        except Exception as exc:  # a mapper failure on one frame must not stop the daemon
            self.stats.on_rejected("processing_failed", frame.bucket)
            self._fail_log.warning(type(exc).__name__, f"processing {frame.source} failed: {exc!r}")
            log.debug("processing failed", exc_info=True)
            return
        t1 = time.monotonic()
        processing_ms = (t1 - t0) * 1e3
        total_ms = (t1 - frame.received) * 1e3
        self.stats.on_processed(
            frame.bucket, frame.seq, processing_ms, total_ms,
            bool(getattr(outcome, "new_place", False)), getattr(outcome, "revisit", None) is not None,
        )  # fmt: skip
        if self.on_outcome is not None:
            try:
                self.on_outcome(frame, outcome, processing_ms, total_ms)
            except Exception as exc:
                self._fail_log.warning("on_outcome", f"publishing the event of {frame.source} failed: {exc!r}")

    def _call_processor(self, frame: fd.PendingFrame, image: np.ndarray) -> Any:
        if frame.pose is not None and self._takes_pose:
            return self.processor.process_frame(frame.robot_id, image, frame.seq, frame.stamp, frame.source,
                                                pose=frame.pose)
        return self.processor.process_frame(frame.robot_id, image, frame.seq, frame.stamp, frame.source)

    def stop_accepting(self) -> None:
        with self._cond:
            self._accepting = False

    def stop(self, timeout: float = 5.0) -> bool:
        """Stop taking frames, drop what is queued (counted as ``shutdown``), let workers finish the frame in hand.
        Returns True when every worker ended within ``timeout`` (a frame still in hand stays counted as queued)."""
        with self._cond:
            self._accepting = False
            self._stopping = True
            for q in self._queues.values():
                while q:
                    self.stats.on_dropped(q.popleft().bucket, "shutdown")
            self._queued = 0
            self._queued_bytes = 0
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
    kind: str  # "native", "ros2" or "odom"
    message: str = "image"  # ros2: "image" / "compressed"
    robot_id: str | None = None  # ros2: fixed robot id; None: from the key
    robot_chunk: int = 1  # ros2 without robot_id: index of the key chunk naming the robot
    topic: Ros2TopicSettings | None = None  # ros2: the configured topic (for the ROS 2 graph presence)

    def robot_of(self, key: str) -> str | None:
        """The robot id of a sample on ``key`` (None when the key names no valid robot id)."""
        if self.kind == "native":
            return robot_of_frames_key(key)
        if self.robot_id is not None:
            return self.robot_id
        parts = key.split("/")
        rid = parts[self.robot_chunk] if len(parts) > self.robot_chunk else None
        return rid if rid is not None and ROBOT_ID_PATTERN.fullmatch(rid) else None


def ros2_subscription(t: Ros2TopicSettings) -> Subscription:
    """The key expression and robot id for a configured ROS 2 topic (see docs/ingest.md).

    rmw_zenoh data keys are ``<domain>/<topic>/<DDS type>/<type hash>`` (any hash: ``*``); zenoh-bridge-ros2dds
    keys ``[<namespace>/]<topic>``. A ``{robot}`` name part becomes ``*`` and names the robot; else the robot id is
    ``robot_id``, else the bridge namespace (its last part), else the topic's first name part."""
    parts = t.topic.strip("/").split("/")
    type_name = "Image_" if t.message == "image" else "CompressedImage_"
    ns = t.bridge_namespace.strip("/")
    offset = 1 if t.transport == "rmw_zenoh" else (len(ns.split("/")) if ns else 0)
    fleet = ROBOT_PLACEHOLDER in parts
    topic = "/".join("*" if p == ROBOT_PLACEHOLDER else p for p in parts)
    if t.key:
        key = t.key
    elif t.transport == "rmw_zenoh":
        key = f"{t.domain_id}/{topic}/sensor_msgs::msg::dds_::{type_name}/*"
    else:
        key = f"{ns}/{topic}" if ns else topic
    robot_chunk = offset + parts.index(ROBOT_PLACEHOLDER) if fleet else offset
    robot_id = t.robot_id
    if robot_id is None and not t.key and not fleet:
        robot_id = ns.split("/")[-1] if t.transport == "bridge" and ns else parts[0]
        if not ROBOT_ID_PATTERN.fullmatch(robot_id):
            raise ValueError(f"ROS 2 topic {t.topic!r}: cannot use {robot_id!r} as robot id; set robot_id")
    return Subscription(key, "ros2", t.message, robot_id, robot_chunk, t)


def subscriptions(settings: IngestSettings) -> list[Subscription]:
    subs = [Subscription(FRAMES_ANY_ROBOT, "native")] if settings.native_frames else []
    for t in settings.ros2:
        image = ros2_subscription(t)
        subs.append(image)
        if t.odom_topic:  # poses for the frames: not frames, not counted as received
            key, chunk = odometry_key(t)
            subs.append(Subscription(key, "odom", "odometry", image.robot_id, chunk, t))
    return subs


@dataclass
class _Received:
    """A sample between the Zenoh callback and the receive thread."""

    sample: Any
    spec: Subscription
    robot_id: str | None
    bucket: RobotStats
    received: float  # monotonic
    wall: float  # time.time() at reception (the stamp of last resort)


def _zenoh_stamp(sample) -> float | None:
    """The sample's Zenoh timestamp (seconds since the epoch), when the publisher or a router set one."""
    try:
        ts = sample.timestamp
        return ts.get_time().timestamp() if ts is not None else None
    except Exception:  # an unexpected timestamp form: use the receive time
        return None


class Receiver:
    """Callback subscribers that count and buffer, and the receive thread that checks and enqueues; ``stop()``
    undeclares them (no new frames) and counts what is left in the buffer as dropped (``shutdown``)."""

    def __init__(self, session, queues: FrameQueues, settings: IngestSettings, stats: Stats,
                 seq_start: Callable[[str], int] | None = None, assignment: Assignment | None = None) -> None:
        self.session = session
        self.assignment = assignment  # None: every robot (service.assignment: which robots this daemon maps)
        self.seq_start = seq_start  # first sequence number of a robot that sends none (default 0)
        self.queues = queues
        self.settings = settings
        self.stats = stats
        self.limits = fd.Limits(settings.max_payload_bytes, settings.max_image_pixels)
        self.subs = subscriptions(settings)
        self.poses = PoseTracks(settings.max_robots)
        self._declared: list[Any] = []
        self._buf: deque[_Received] = deque()
        self._cond = threading.Condition()
        self._closed = False
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        for spec in self.subs:
            sub = self.session.declare_subscriber(spec.key, self._callback(spec))
            self._declared.append(sub)
            log.info("following %s (%s)", spec.key, spec.kind if spec.kind == "native" else f"ROS 2 {spec.message}")
        self._thread = threading.Thread(target=self._loop, name="semslam-rx", daemon=True)
        self._thread.start()

    def _callback(self, spec: Subscription) -> Callable[[Any], None]:
        def on_sample(sample) -> None:  # a Zenoh thread: count, append, never block, never call the Zenoh API
            try:
                self.on_sample(sample, spec)
            except Exception:  # nothing may escape into the Zenoh runtime
                log.exception("frame callback on %s", spec.key)

        return on_sample

    def on_sample(self, sample, spec: Subscription) -> None:
        """Count ``sample`` as received for its robot and buffer it (or count it as dropped)."""
        rid = spec.robot_of(str(sample.key_expr))
        if spec.kind == "odom":
            self._on_odometry(sample, rid)
            return
        bucket = self.stats.bucket_of(rid)
        self.stats.on_received(bucket)
        if rid is not None and self.assignment is not None and not self.assignment.owns(rid):
            self.stats.on_not_assigned(bucket)  # another daemon maps this robot
            return
        with self._cond:
            if self._closed:
                why = "shutdown"
            elif len(self._buf) >= self.settings.receive_buffer:
                why = "receive_buffer"
            else:
                self._buf.append(_Received(sample, spec, rid, bucket, time.monotonic(), time.time()))
                self._cond.notify()
                return
        self.stats.on_dropped(bucket, why)
        self.stats.on_sequence(bucket, None)

    def _on_odometry(self, sample, rid: str | None) -> None:
        """A robot's odometry (a Zenoh thread): parse the pose (a few dozen bytes) and keep it; bad ones are
        counted under ``warnings``."""
        if rid is None:
            return
        try:
            stamp, pose = ros2_cdr.parse_odometry_pose(sample.payload.to_bytes())
        except ros2_cdr.CdrError:
            self.stats.on_warning("bad_odometry")
            return
        self.poses.add(rid, stamp, pose)

    def _loop(self) -> None:
        next_expiry = time.monotonic() + 1.0
        while True:
            with self._cond:
                while not self._buf and not self._closed:
                    self._cond.wait(1.0)
                    if time.monotonic() >= next_expiry:
                        break
                if self._closed:
                    return
                item = self._buf.popleft() if self._buf else None
            if item is not None:
                try:
                    self.handle(item)
                except Exception as exc:  # never let one sample end the receive thread
                    self.stats.on_rejected("internal_error", item.bucket)
                    log.exception("unexpected error on a frame from %s: %r", item.spec.key, exc)
            if time.monotonic() >= next_expiry:
                self.queues.expire_idle()
                next_expiry = time.monotonic() + 1.0

    def handle(self, item: _Received) -> None:
        sample, spec, rid, bucket = item.sample, item.spec, item.robot_id, item.bucket
        key = str(sample.key_expr)
        if rid is None:
            self.queues.reject(fd.Rejected("bad_robot_id", f"key {key!r}"), bucket, None, key)
            return
        att = sample.attachment
        att = att.to_bytes() if att is not None else None
        payload = sample.payload.to_bytes()
        try:
            if spec.kind == "native":
                frame = fd.check_native(rid, payload, str(sample.encoding), att, self.limits, source=key)
            else:
                frame = fd.check_ros2(rid, spec.message, payload, att, self.limits, source=key)
        except fd.Rejected as exc:
            if bucket is not self.stats.unknown:
                self.stats.on_sequence(bucket, exc.seq)
            self.queues.reject(exc, bucket, rid, key)
            return
        slot = self.stats.admit(rid, bucket, self.settings.max_robots)
        if slot is None:
            exc = fd.Rejected("too_many_robots", f"{rid!r}: already {self.settings.max_robots} robots", frame.seq)
            self.queues.reject(exc, bucket, rid, key)
            return
        frame.bucket = slot
        frame.received = item.received
        if frame.seq is None:
            start = (lambda: self.seq_start(rid)) if self.seq_start is not None else None
            frame.seq = self.stats.auto_seq(slot, start)
        else:
            self.stats.on_sequence(slot, frame.seq)
        if frame.stamp is None:
            frame.stamp = _zenoh_stamp(sample) or item.wall
        if frame.pose is None:
            frame.pose = self.poses.nearest(rid, frame.stamp)
        if frame.warning is not None:
            self.stats.on_warning(frame.warning)
        frame.source = f"{key}#{frame.seq}"
        self.queues.offer(frame)

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def stop(self) -> None:
        for sub in self._declared:
            try:
                sub.undeclare()
            except Exception as exc:  # already closed with its session
                log.debug("undeclare: %r", exc)
        self._declared.clear()
        with self._cond:
            self._closed = True
            left, self._buf = list(self._buf), deque()
            self._cond.notify_all()
        for item in left:
            self.stats.on_dropped(item.bucket, "shutdown")
        if self._thread is not None:
            self._thread.join(5.0)
