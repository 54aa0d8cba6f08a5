"""A live view of the daemon in Foxglove: a foxglove-sdk WebSocket server (``[foxglove]`` settings, off by default,
bound to 127.0.0.1) with each robot's latest frame and events, the place graph as a scene and the map counts.

Topics and schemas: ``api.foxglove_scene``. Frames are logged as they are processed, and only while a client
is subscribed to that robot's image topic (so an idle server costs nothing per frame). A background thread
publishes the scene and the counts every ``scene_interval_s`` when the map changed (the store's change counter)
or a client subscribed since; the SDK's own context keeps this server apart from any MCAP export in the process.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

from . import foxglove_scene as fs

log = logging.getLogger(__name__)


def _setting(settings: Any, name: str, default: Any) -> Any:
    return getattr(settings, name, default) if settings is not None else default


class _Listener:
    """foxglove ``ServerListener``: a subscription to the scene or counts asks for a re-send."""

    def __init__(self, owner: FoxgloveServer) -> None:
        self.owner = owner

    def on_subscribe(self, client, channel) -> None:  # noqa: ANN001 - the SDK's protocol
        if channel.topic in (fs.SCENE_TOPIC, fs.COUNTS_TOPIC):
            self.owner.resend.set()

    def on_unsubscribe(self, client, channel) -> None:  # noqa: ANN001
        pass


class FoxgloveServer:
    """``start()`` / ``on_frame(...)`` from the processing workers / ``stop()``. ``settings``: ``FoxgloveSettings``
    (host, port, scene_interval_s, scale_m, message_backlog)."""

    def __init__(self, store: Any, settings: Any = None, name: str = "semslam") -> None:
        import foxglove

        self.store = store
        self.host = str(_setting(settings, "host", "127.0.0.1"))
        self.port_wanted = int(_setting(settings, "port", 8765))
        self.interval = float(_setting(settings, "scene_interval_s", 2.0))
        self.scale_m = float(_setting(settings, "scale_m", 50.0))
        self.backlog = int(_setting(settings, "message_backlog", 256))
        self.name = name
        self.context = foxglove.Context()
        self.resend = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._robot_channels: dict[str, tuple[Any, Any]] = {}
        self._failed: set[str] = set()
        self._server = None
        self._thread: threading.Thread | None = None
        self._seen_rev: int | None = None
        self.published = {"images": 0, "events": 0, "scenes": 0}

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> FoxgloveServer:
        import foxglove
        from foxglove.channels import SceneUpdateChannel

        self.scene_channel = SceneUpdateChannel(fs.SCENE_TOPIC, context=self.context)
        self.counts_channel = foxglove.Channel(fs.COUNTS_TOPIC, schema=fs.COUNTS_SCHEMA, context=self.context)
        self._server = foxglove.start_server(name=self.name, host=self.host, port=self.port_wanted,
                                             context=self.context, server_listener=_Listener(self),
                                             message_backlog_size=self.backlog)
        self._thread = threading.Thread(target=self._scene_loop, name="semslam-foxglove", daemon=True)
        self._thread.start()
        log.info("Foxglove WebSocket server on ws://%s:%d", self.host, self.port)
        return self

    @property
    def port(self) -> int:
        return int(self._server.port) if self._server is not None else self.port_wanted

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def stop(self) -> None:
        self._stop.set()
        self.resend.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self._server is not None:
            self._server.stop()
            self._server = None

    # ------------------------------------------------------------------ per frame (worker threads)
    def _channels(self, robot_id: str) -> tuple[Any, Any]:
        ch = self._robot_channels.get(robot_id)
        if ch is None:
            import foxglove
            from foxglove.channels import CompressedImageChannel

            with self._lock:
                ch = self._robot_channels.get(robot_id)
                if ch is None:
                    ch = (CompressedImageChannel(fs.image_topic(robot_id), context=self.context),
                          foxglove.Channel(fs.events_topic(robot_id), schema=fs.EVENT_SCHEMA, context=self.context))
                    self._robot_channels[robot_id] = ch
        return ch

    def on_frame(self, robot_id: str, stamp: float, kind: str, data: Any, event: dict[str, Any] | None,
                 order: str = "bgr8") -> None:
        """One processed frame: ``kind`` "jpeg" / "png" (``data`` = the file bytes) or "pixels" (an array in
        ``order``, JPEG-encoded here only when a client watches the robot's images). Never raises."""
        try:
            image_ch, event_ch = self._channels(robot_id)
            log_time = int(stamp * 1e9)
            if image_ch.has_sinks():
                payload, fmt = self._encode(kind, data, order)
                if payload is not None:
                    image_ch.log(fs.compressed_image(payload, fmt, stamp, robot_id), log_time=log_time)
                    self.published["images"] += 1
            if event is not None and event_ch.has_sinks():
                event_ch.log(event, log_time=log_time)
                self.published["events"] += 1
        except Exception as exc:  # the live view must never disturb the mapping: logged once per robot
            (log.debug if robot_id in self._failed else log.warning)(
                "foxglove: frame of %s not published: %r", robot_id, exc)
            self._failed.add(robot_id)

    @staticmethod
    def _encode(kind: str, data: Any, order: str) -> tuple[bytes | None, str]:
        if kind in ("jpeg", "png"):
            return bytes(data), kind
        import cv2
        import numpy as np

        img = np.asarray(data)
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        if img.ndim == 3 and order.startswith("rgb"):
            img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR if img.shape[2] == 3 else cv2.COLOR_RGBA2BGR)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
        return (buf.tobytes(), "jpeg") if ok else (None, "")

    # ------------------------------------------------------------------ the map (own thread)
    def publish_map(self) -> None:
        """Publish the scene and the counts now (what the background thread does when the map changed)."""
        graph = self.store.graph().to_networkx()
        stats = self.store.stats()
        now = time.time()
        positions, sphere = fs.place_layout(graph, self.scale_m)
        self.scene_channel.log(fs.scene_update(graph, positions, now, sphere_m=sphere),
                               log_time=int(now * 1e9))
        self.counts_channel.log(fs.counts_of(graph, stats.get("frames", 0)), log_time=int(now * 1e9))
        self.published["scenes"] += 1

    def _scene_loop(self) -> None:
        while not self._stop.is_set():
            try:
                rev = int(self.store.current_rev())
                if rev != self._seen_rev or self.resend.is_set():
                    self.resend.clear()
                    if self.scene_channel.has_sinks() or self.counts_channel.has_sinks():
                        self.publish_map()
                        self._seen_rev = rev
            except Exception as exc:
                log.warning("foxglove: map not published: %r", exc)
            self.resend.wait(self.interval)  # a new subscriber (or stop()) wakes it early
