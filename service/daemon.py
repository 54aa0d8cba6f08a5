"""The semslam daemon: frames in over Zenoh, the mapper, events / stats / the map API out.

Threads (none of them ever calls into Zenoh from a Zenoh callback; every subscriber / queryable uses a channel):

* the receive thread (``ingest.Receiver``): frame subscribers' callbacks only count and buffer (frames of robots
  another daemon maps end there: ``service.assignment``); it checks + enqueues; ``ros2_graph.Ros2Graph``
  declares the rmw_zenoh liveliness tokens (ROS 2 graph presence);
* processing workers (``ingest.FrameQueues``): decode, ``Mapper.process_frame``, publish the event;
* the stats thread: answers ``semslam/v1/stats`` from a snapshot of counters (no database, no mapper lock);
* the map API (``api.zenoh_transport.ZenohQueryServer`` with its own workers, ``api.http_transport.HttpServer``);
* the main thread: waits for SIGTERM / SIGINT and logs the statistics every ``daemon.stats_log_interval_s``.

Shutdown: undeclare the frame subscribers (no new frames), stop the map API (queries still waiting are answered
503 ``unavailable``, those in hand finish), drop the queued frames (counted), let the workers finish the frame in
hand, close the mapper (its commits are done), close the session.
"""

from __future__ import annotations

import json
import logging
import os
import re
import socket
import threading
import time
from typing import Any

from service.assignment import Assignment
from service.config import ROBOT_ID_PATTERN, Settings
from service.ingest import FrameProcessor, FrameQueues, Receiver
from service.stats import Stats
from service.zenoh_session import STATS_KEY, alive_key, events_key, open_session

log = logging.getLogger("semslam.daemon")


def default_daemon_id() -> str:
    host = re.sub(r"[^A-Za-z0-9_.\-]", "-", socket.gethostname())[:40].strip("-.") or "host"
    did = f"semslam-{host}-{os.getpid()}"
    return did if ROBOT_ID_PATTERN.fullmatch(did) else f"semslam-{os.getpid()}"


def _plain(v: Any) -> Any:
    """JSON-friendly copy of an outcome field (dataclasses, numpy scalars)."""
    if v is None or isinstance(v, str | bool | int):
        return v
    if isinstance(v, float):
        return round(v, 6)
    if hasattr(v, "__dataclass_fields__"):
        return {k: _plain(getattr(v, k)) for k in v.__dataclass_fields__}
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if hasattr(v, "item"):  # numpy scalar
        return _plain(v.item())
    return str(v)


def event_of(outcome: Any, daemon_id: str, processing_ms: float, total_ms: float) -> dict[str, Any]:
    """The JSON event of one processed frame (``type``: revisit, new_place or frame)."""
    revisit = getattr(outcome, "revisit", None)
    new_place = bool(getattr(outcome, "new_place", False))
    kind = "revisit" if revisit is not None else "new_place" if new_place else "frame"
    return {
        "type": kind,
        "daemon_id": daemon_id,
        "robot_id": outcome.robot_id,
        "seq": outcome.seq,
        "stamp": outcome.stamp,
        "place_id": _plain(getattr(outcome, "place_id", None)),
        "new_place": new_place,
        "similarity": _plain(getattr(outcome, "similarity", None)),
        "frame_id": _plain(getattr(outcome, "frame_id", None)),
        "revisit": _plain(revisit),
        "mode": getattr(outcome, "mode", "map"),  # "localize": matched to the saved map, nothing added
        "candidates": _plain(list(getattr(outcome, "candidates", None) or [])[:5]),
        "latency_ms": {"processing": round(processing_ms, 3), "receive_to_event": round(total_ms, 3)},
        "timings_ms": _plain(getattr(outcome, "timings_ms", None) or {}),
        "processed_at": time.time(),
    }


class Daemon:
    """``semslam serve``: ``start()``, then ``run()`` until ``request_stop()`` (signal handlers call it)."""

    def __init__(self, settings: Settings, *, processor: FrameProcessor | None = None, store: Any = None) -> None:
        self.settings = settings
        self.daemon_id = settings.daemon.daemon_id or default_daemon_id()
        self.processor = processor
        self.store = store
        self._own_store = store is None
        self._own_processor = processor is None
        self.session = None
        self.stats = Stats(self.daemon_id)
        self.assignment = Assignment.from_settings(self.daemon_id, settings.daemon)
        self.queues: FrameQueues | None = None
        self.receiver: Receiver | None = None
        self.graph = None
        self._stop = threading.Event()
        self._publishers: dict[str, Any] = {}
        self._pub_lock = threading.Lock()
        self._stats_qbl = None
        self._stats_thread: threading.Thread | None = None
        self._token = None
        self._zenoh_api = None
        self._http = None
        self.http_url: str | None = None
        self.foxglove = None  # api.foxglove_transport.FoxgloveServer when [foxglove] enabled

    # --- lifecycle -----------------------------------------------------------------------------------------------
    def start(self) -> Daemon:
        s = self.settings
        if self.store is None:
            from storage import open_map_store_from

            # localization mode: the saved map is only read (no places, no learning, no writes)
            self.store = open_map_store_from(s.storage, read_only=s.daemon.mode == "localize")
            log.info("map store: %s%s", s.storage.database_url, " (read-only: localize mode)"
                     if s.daemon.mode == "localize" else "")
        if self.processor is None:
            from service.map_owner import claim_owner
            from service.mapper import Mapper

            self.processor = Mapper(self.store, s, owner=claim_owner(self.store, s, self.daemon_id))
            # other daemons' keyframes and words (service/map_follow.py); localize mode: the mapping daemons'
            self.processor.follow()
            self.stats.map_view = self.processor.map_info
        try:
            self.stats.places_at_start = int(self.store.count_places())
        except Exception as exc:  # a store without count_places (fakes)
            log.debug("count_places: %r", exc)
        self.session = open_session(s.zenoh)
        log.info("zenoh %s session, listen %s, connect %s", s.zenoh.mode, s.zenoh.listen, s.zenoh.connect)
        self._start_stats()
        self._token = self.session.liveliness().declare_token(alive_key(self.daemon_id))
        self.assignment.start(self.session)
        self._start_api()
        self._start_foxglove()
        self.queues = FrameQueues(self.processor, s.ingest, self.stats, on_outcome=self._publish_event,
                                  on_reject=self._publish_rejected, before_frame=self._before_frame)
        self.queues.start()
        self.receiver = Receiver(self.session, self.queues, s.ingest, self.stats, seq_start=self._next_stored_seq,
                                 assignment=None if self.assignment.mode == "all" else self.assignment)
        self.receiver.start()
        if s.ingest.ros2_graph and any(t.transport == "rmw_zenoh" for t in s.ingest.ros2):
            from service.ros2_graph import Ros2Graph

            self.graph = Ros2Graph(self.session, s.ingest).start()
        log.info("daemon %s up: %d place(s) in the map, %d worker(s), queue %d per robot (%s)", self.daemon_id,
                 self.stats.places_at_start, s.ingest.workers, s.ingest.queue_size, s.ingest.queue_policy)
        return self

    def _start_stats(self) -> None:
        import zenoh

        self._stats_qbl = self.session.declare_queryable(STATS_KEY, zenoh.handlers.FifoChannel(64))
        self._stats_thread = threading.Thread(target=self._serve_stats, args=(self._stats_qbl.handler,),
                                              name="semslam-stats", daemon=True)
        self._stats_thread.start()

    #: a stats snapshot is reused for this long: a flood of stats queries costs one snapshot (~0.5 ms with 14
    #: robots) per interval, not per query, so the queryable's channel never fills and never blocks the session
    STATS_REUSE_S = 0.01

    def _serve_stats(self, handler) -> None:
        import zenoh

        cached: tuple[float, dict, str] | None = None  # (monotonic time, snapshot, its JSON)
        answered = snapshots = 0
        while True:
            try:
                query = handler.recv()
            except zenoh.ZError:
                return
            try:
                with query:
                    now = time.monotonic()
                    if cached is None or now - cached[0] > self.STATS_REUSE_S:
                        snap = self.stats.snapshot()
                        snap["assignment"] = self.assignment.snapshot()
                        if self._zenoh_api is not None:
                            snap["api"] = self._zenoh_api.stats()
                        snapshots += 1
                        snap["stats_queries"] = {"answered": answered + 1, "snapshots": snapshots}
                        cached = (now, snap, json.dumps(snap))
                    answered += 1
                    robot = dict(query.parameters).get("robot")
                    if robot:
                        one = dict(cached[1], robots={k: v for k, v in cached[1]["robots"].items() if k == robot})
                        body = json.dumps(one)
                    else:
                        body = cached[2]
                    query.reply(STATS_KEY, body, encoding=zenoh.Encoding.APPLICATION_JSON)
            except Exception as exc:
                log.warning("stats query failed: %r", exc)

    def _start_api(self) -> None:
        s = self.settings
        try:
            from api.query import MapQueries
        except ImportError as exc:
            log.warning("map query API not available (api.query: %s): serving frames, events and stats only", exc)
            return
        queries = MapQueries(self.store, self.processor, s)
        try:
            from api.zenoh_transport import ZenohQueryServer

            self._zenoh_api = ZenohQueryServer(self.session, queries, workers=s.daemon.query_workers,
                                               lookup_workers=s.api.lookup_workers).start()
        except ImportError as exc:
            log.warning("Zenoh map API not available (%s)", exc)
        if s.http.enabled:
            try:
                from api.http_transport import HttpServer

                self._http = HttpServer(queries, s).start()
                self.http_url = self._http.url
            except ImportError as exc:
                log.warning("HTTP API not available (%s)", exc)

    def _start_foxglove(self) -> None:
        if not self.settings.foxglove.enabled:
            return
        try:
            from api.foxglove_transport import FoxgloveServer

            self.foxglove = FoxgloveServer(self.store, self.settings.foxglove, name=self.daemon_id).start()
        except Exception as exc:  # e.g. the port is taken: the daemon maps on without the live view
            log.error("Foxglove server not started (%s:%d): %s", self.settings.foxglove.host,
                      self.settings.foxglove.port, exc)

    def _publish_event(self, frame, outcome, processing_ms: float, total_ms: float) -> None:
        if self.foxglove is not None:
            self.foxglove.on_frame(frame.robot_id, frame.stamp, frame.kind, frame.data,
                                   event_of(outcome, self.daemon_id, processing_ms, total_ms), order=frame.order)
        if not self.settings.daemon.events_every_frame and not (
            getattr(outcome, "new_place", False) or getattr(outcome, "revisit", None) is not None
        ):
            return
        import zenoh

        rid = frame.robot_id
        pub = self._publishers.get(rid)
        if pub is None:
            with self._pub_lock:
                pub = self._publishers.get(rid)
                if pub is None:
                    pub = self.session.declare_publisher(events_key(rid), encoding=zenoh.Encoding.APPLICATION_JSON)
                    self._publishers[rid] = pub
        pub.put(json.dumps(event_of(outcome, self.daemon_id, processing_ms, total_ms)))

    def _before_frame(self, robot_id: str) -> None:
        """A worker, before a robot's frame: a robot handed back to this daemon resumes from the map's state."""
        if self.assignment.take_resume(robot_id):
            resume = getattr(self.processor, "resume_robot", None)
            if resume is not None:
                log.info("robot %s is back: resuming from the map", robot_id)
                resume(robot_id)

    def _next_stored_seq(self, robot_id: str) -> int:
        """After the robot's last stored sequence number (0 for a new robot): publishers that send no sequence
        numbers continue their numbering across daemon restarts (the revisit window is counted in them)."""
        try:
            state = self.store.robot_state(robot_id)
        except Exception as exc:  # a store without robot states (fakes), or a transient database error
            log.debug("robot_state(%s): %r", robot_id, exc)
            return 0
        return 0 if state is None or state.last_seq is None else int(state.last_seq) + 1

    def _publish_rejected(self, robot_id: str, event: dict) -> None:
        """A rate-limited ``rejected`` event (``ingest.RejectEvents``) on the robot's events key."""
        import zenoh

        self.session.put(events_key(robot_id), json.dumps({**event, "daemon_id": self.daemon_id}),
                         encoding=zenoh.Encoding.APPLICATION_JSON)

    def request_stop(self) -> None:
        """Safe from a signal handler: only sets an event."""
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def run(self) -> int:
        """Block until ``request_stop()``, logging the statistics periodically; then shut down. Returns 0."""
        interval = self.settings.daemon.stats_log_interval_s
        next_log = time.monotonic() + interval
        while not self._stop.wait(0.2):
            if interval and time.monotonic() >= next_log:
                log.info("stats: %s", self.stats.log_line())
                next_log = time.monotonic() + interval
        self.shutdown()
        return 0

    def shutdown(self) -> None:
        t0 = time.monotonic()
        log.info("stopping: no new frames")
        if self.graph is not None:
            self.graph.stop()
        if self.receiver is not None:
            self.receiver.stop()
        self.assignment.stop()
        if self._token is not None:  # at once: the other daemons take this one's robots while it drains
            try:
                self._token.undeclare()
            except Exception as exc:
                log.debug("undeclare: %r", exc)
            self._token = None
        if self._http is not None:
            self._http.stop()
        if self.foxglove is not None:
            self.foxglove.stop()
        if self._zenoh_api is not None:
            self._zenoh_api.close()
        if self.queues is not None and not self.queues.stop(self.settings.daemon.shutdown_timeout_s):
            log.warning("a frame was still in processing after %.1f s", self.settings.daemon.shutdown_timeout_s)
        if self._own_processor and self.processor is not None and hasattr(self.processor, "close"):
            try:
                self.processor.close()
            except Exception:
                log.exception("closing the mapper failed")
        for obj in (*self._publishers.values(), self._stats_qbl, self._token):
            if obj is not None:
                try:
                    obj.undeclare()
                except Exception as exc:
                    log.debug("undeclare: %r", exc)
        if self._stats_thread is not None:
            self._stats_thread.join(2.0)
        log.info("stats at exit: %s", self.stats.log_line())
        if self.session is not None:
            self.session.close()
        if self._own_store and self.store is not None:
            self.store.close()
        log.info("stopped in %.2f s", time.monotonic() - t0)
