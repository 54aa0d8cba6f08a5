"""ROS 2 graph presence over rmw_zenoh: the daemon appears as a node with one subscription per followed topic, so
``ros2 topic info`` counts it and publishers that only send to subscribers (image_transport skips a transport
whose ``getNumSubscribers()`` is 0) start sending.

rmw_zenoh_cpp announces every entity with a Zenoh liveliness token. Key format, as built by
``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp`` (``Entity::Entity``, ``qos_to_keyexpr``, ``mangle_name``) in
the zenoh-cpp based releases: Jazzy 0.2.x and the Kilted / Rolling line (0.6 and later)::

    @ros2_lv/<domain>/<session zid>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node name>
            [/<topic>/<DDS type>/<type hash>/<qos>]

* ``kind``: ``NN`` node (its entity id is its node id), ``MS`` subscription, ``MP`` publisher;
* names are mangled: every ``/`` becomes ``%`` (enclave ``/`` -> ``%``, topic ``/r1/camera/image_raw`` ->
  ``%r1%camera%image_raw``); the DDS type is ``sensor_msgs::msg::dds_::Image_``; the type hash is the RIHS01
  hash of the message definition (computed by the ``rosbags`` type store; Humble's rmw_zenoh writes
  ``TypeHashNotSupported`` and does not match on it);
* qos: ``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<lease
  s>,<ns>`` with the rmw enum values (``rmw/types.h``); a field equal to rmw_zenoh's default may be left empty.
  Defaults changed between releases (durability became volatile in 0.2.3), so we write reliability, durability,
  history and depth explicitly (every release parses explicit values) and leave the durations empty (infinite
  in every release).

A fleet topic (``{robot}`` part) has no single topic name: ``Ros2Graph`` watches the publishers' ``MP`` tokens
(``liveliness().declare_subscriber(..., history=True)``, from a callback that only appends to a bounded queue)
and declares a subscription token for each concrete topic that matches, from its own thread.
"""

from __future__ import annotations

import functools
import logging
import re
import threading
from collections import deque
from dataclasses import dataclass

from service.config import ROBOT_ID_PATTERN, ROBOT_PLACEHOLDER, IngestSettings, Ros2TopicSettings

log = logging.getLogger(__name__)

ADMIN_SPACE = "@ros2_lv"
#: rmw/types.h enum values
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
MESSAGE_TYPES = {"image": "sensor_msgs/msg/Image", "compressed": "sensor_msgs/msg/CompressedImage",
                 "odometry": "nav_msgs/msg/Odometry"}
MAX_FLEET_TOPICS = 1024  # subscription tokens declared for discovered fleet topics, at most


def mangle(name: str) -> str:
    """rmw_zenoh's ``mangle_name``: ``/`` -> ``%``."""
    return name.replace("/", "%")


def dds_type(ros_type: str) -> str:
    """``sensor_msgs/msg/Image`` -> ``sensor_msgs::msg::dds_::Image_`` (the type as rmw_zenoh writes it)."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


@functools.cache
def type_hash(ros_type: str) -> str:
    """The RIHS01 type hash of a ROS 2 message type (from the rosbags type store of ROS 2 Jazzy)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY).hash_rihs01(ros_type)


def qos_string(reliability: int = BEST_EFFORT, durability: int = VOLATILE, history: int = KEEP_LAST,
               depth: int = 10) -> str:
    """rmw_zenoh's compact QoS part (``qos_to_keyexpr``), with reliability / durability / history / depth
    explicit and infinite deadline, lifespan, lease; automatic liveliness (rmw_zenoh's defaults)."""
    return f"{reliability}:{durability}:{history},{depth}:,:,:,,"


def node_token(domain_id: int, zid: str, node_id: int, name: str, namespace: str = "/", enclave: str = "/") -> str:
    return "/".join((ADMIN_SPACE, str(domain_id), zid, str(node_id), str(node_id), "NN", mangle(enclave),
                     mangle(namespace), name))


def subscription_token(domain_id: int, zid: str, node_id: int, entity_id: int, node_name: str, topic: str,
                       ros_type: str, qos: str, namespace: str = "/", enclave: str = "/") -> str:
    topic = "/" + topic.strip("/")
    return "/".join((ADMIN_SPACE, str(domain_id), zid, str(node_id), str(entity_id), "MS", mangle(enclave),
                     mangle(namespace), node_name, mangle(topic), dds_type(ros_type), type_hash(ros_type), qos))


@dataclass
class _Fleet:
    """A ``{robot}`` topic: which concrete topic names match it."""

    topic: Ros2TopicSettings
    pattern: re.Pattern

    @classmethod
    def of(cls, t: Ros2TopicSettings) -> _Fleet:
        parts = ["([^/]+)" if p == ROBOT_PLACEHOLDER else re.escape(p) for p in t.topic.strip("/").split("/")]
        return cls(t, re.compile("/" + "/".join(parts)))


class Ros2Graph:
    """The daemon's liveliness tokens on the ROS 2 graph (rmw_zenoh topics only; see the module docstring)."""

    def __init__(self, session, settings: IngestSettings, qos_depth: int | None = None) -> None:
        self.session = session
        self.settings = settings
        self.node = settings.ros2_node
        self.depth = qos_depth or settings.queue_size
        self.topics = [t for t in settings.ros2 if t.transport == "rmw_zenoh" and not t.key]
        self.zid = str(session.info.zid())
        self._tokens: dict[str, object] = {}  # key -> token
        self._next_entity = 1
        self._fleets = [_Fleet.of(t) for t in self.topics if ROBOT_PLACEHOLDER in t.topic]
        self._events: deque = deque(maxlen=4096)  # discovered publisher token keys (callback -> thread)
        self._cond = threading.Condition()
        self._closed = False
        self._watchers: list = []
        self._thread: threading.Thread | None = None
        self._fleet_topics: set[tuple[int, str, str]] = set()

    @property
    def keys(self) -> list[str]:
        return list(self._tokens)

    def _declare(self, key: str) -> None:
        if key not in self._tokens:
            self._tokens[key] = self.session.liveliness().declare_token(key)
            log.info("ROS 2 graph: %s", key)

    def _subscribe_topic(self, domain_id: int, topic: str, message: str) -> None:
        key = subscription_token(domain_id, self.zid, 0, self._next_entity, self.node, topic, MESSAGE_TYPES[message],
                                 qos_string(depth=self.depth))
        if key not in self._tokens:
            self._next_entity += 1
            self._declare(key)

    def start(self) -> Ros2Graph:
        for domain_id in sorted({t.domain_id for t in self.topics}):
            self._declare(node_token(domain_id, self.zid, 0, self.node))
        for t in self.topics:
            if ROBOT_PLACEHOLDER not in t.topic:
                self._subscribe_topic(t.domain_id, t.topic, t.message)
                if t.odom_topic:
                    self._subscribe_topic(t.domain_id, t.odom_topic, "odometry")
        if self._fleets:
            self._thread = threading.Thread(target=self._loop, name="semslam-ros2-graph", daemon=True)
            self._thread.start()
            for domain_id in sorted({f.topic.domain_id for f in self._fleets}):
                key = f"{ADMIN_SPACE}/{domain_id}/*/*/*/MP/**"
                self._watchers.append(self.session.liveliness().declare_subscriber(key, self._on_token, history=True))
        return self

    def _on_token(self, sample) -> None:  # a Zenoh thread: append and notify only
        try:
            if str(sample.kind).endswith("PUT"):
                with self._cond:
                    self._events.append(str(sample.key_expr))
                    self._cond.notify()
        except Exception:
            log.exception("ROS 2 graph token callback")

    def _loop(self) -> None:
        while True:
            with self._cond:
                while not self._events and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                key = self._events.popleft()
            try:
                self.on_publisher(key)
            except Exception:
                log.exception("ROS 2 graph: publisher token %s", key)

    def on_publisher(self, key: str) -> None:
        """A publisher's ``MP`` token: declare our subscription when its topic and type match a fleet topic."""
        parts = key.split("/")
        if len(parts) < 13 or parts[0] != ADMIN_SPACE or parts[5] != "MP":
            return
        domain_id, topic, type_ = int(parts[1]), parts[9].replace("%", "/"), parts[10]
        for f in self._fleets:
            m = f.pattern.fullmatch(topic)
            if (m is None or f.topic.domain_id != domain_id or type_ != dds_type(MESSAGE_TYPES[f.topic.message])
                    or not ROBOT_ID_PATTERN.fullmatch(m.group(1))):
                continue
            ident = (domain_id, topic, f.topic.message)
            if ident in self._fleet_topics:
                return
            if len(self._fleet_topics) >= MAX_FLEET_TOPICS:
                log.warning("ROS 2 graph: more than %d fleet topics, not announcing %s", MAX_FLEET_TOPICS, topic)
                return
            self._fleet_topics.add(ident)
            self._subscribe_topic(domain_id, topic, f.topic.message)
            return

    def stop(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        for obj in (*self._watchers, *self._tokens.values()):
            try:
                obj.undeclare()
            except Exception as exc:  # closed with its session
                log.debug("undeclare: %r", exc)
        self._watchers.clear()
        self._tokens.clear()
        if self._thread is not None:
            self._thread.join(2.0)
