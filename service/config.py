"""Settings for the daemon and the offline tools: a TOML file plus ``SEMSLAM_*`` environment variables.

One section per layer. Each layer owns its own section's fields; ``Settings`` only composes them.
Environment variables use ``__`` between section and field, e.g. ``SEMSLAM_STORAGE__DATABASE_URL``.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

from service.config_base import ROBOT_ID_PATTERN, File, _Section  # noqa: F401 - re-exported
from service.config_zenoh import (  # noqa: F401 - re-exported: the [zenoh] section's models
    TLS_FILES,
    ZenohAccessGroup,
    ZenohAccessSettings,
    ZenohAuthSettings,
    ZenohSettings,
    ZenohTlsSettings,
)

#: What ``[core] profile`` sets: every field it names that the configuration does not set explicitly. ``service``
#: is the field defaults (the measured choices); ``thesis`` is the operating point of Tan (2011), each value with
#: the text it rests on (docs: the thesis page). Values equal to the service defaults are listed too, so that the
#: thesis profile stays the thesis when a service default changes.
CORE_PROFILES: dict[str, dict[str, Any]] = {
    "service": {},
    "thesis": {
        "tamura_scope": "patch",  # 4.1.3: each patch passed to Tamura.m on its own
        "directionality": "spread",  # eq. 4.18; Fig. 5.3 lists directionality values up to 2.23
        "calibration": "decimal",  # 4.1.4: calibrateinput() shifts decimal points until every value is <= 1
        "resolver_mode": "thesis",  # 4.1.1: PreRecorded() compares size, quadrant and relationship through the FIS
        "place_threshold": 5.0,  # 4.1.1: "below the threshold value of 5"; 7.1 also tries 5.2
        "hysteresis_frames": 1,  # 4.1.1: one frame below the threshold makes it the new reference
        "memory_candidates": 20,  # 5.1: "a maximum of 20 patches for each category", nearest to the mean first
        "grid_cols": 8, "grid_rows": 5,  # 3.4: 640x480 in 80x96 patches, 40 per image
        "channels": ["tamura"],  # 4.1.3: coarseness, contrast, directionality
        "vigilance": 0.885,  # 4.1.4, 5.1, 7.1
        "choice_alpha": 1e-6, "learning_beta": 1.0,  # ART_Create_Network's bias and learning rate (toolbox defaults)
        "size_weight": 1.0, "quadrant_weight": 1.0, "relationship_weight": 1.0,  # 4.1.2, 5.1: weights of 1
    },
}


def _profile_help() -> str:
    differ = {k: v for k, v in CORE_PROFILES["thesis"].items() if k not in THESIS_SAME_AS_SERVICE}
    sets = ", ".join(f"{k}={v}" for k, v in differ.items())
    return (f"service: the measured defaults below; thesis: the thesis' operating point, sets {sets} "
            "(docs/concepts.md, thesis profile). A field set explicitly wins over the profile; a map remembers the "
            "profile it was made with")


#: thesis values that are also the service defaults (listed in CORE_PROFILES so that they stay the thesis')
THESIS_SAME_AS_SERVICE = ("grid_cols", "grid_rows", "channels", "vigilance", "choice_alpha", "learning_beta",
                          "size_weight", "quadrant_weight", "relationship_weight")


class CoreSettings(_Section):
    """The thesis pipeline (semslam_core). ``profile`` picks a set of defaults; fields given explicitly win."""

    profile: str = Field("service", pattern="^(service|thesis)$", description=_profile_help())
    grid_cols: int = Field(8, ge=1, le=64, description="patch grid columns (thesis: 8)")
    grid_rows: int = Field(5, ge=1, le=64, description="patch grid rows (thesis: 5)")
    channels: list[str] = Field(default_factory=lambda: ["tamura"], description="patch signature channels")
    tamura_scope: str = Field("frame", pattern="^(frame|patch)$",
                              description="Tamura neighbourhoods over the whole frame, or each patch alone (thesis)")
    directionality: str = Field("tamura", pattern="^(tamura|spread)$",
                                description="Tamura's 1 - r * peak spread in [0, 1], or the thesis' eq. 4.18 spread")
    calibration: str = Field("ranges", pattern="^(ranges|decimal)$",
                             description="raw Tamura features into [0, 1]: fixed per-feature ranges, or the thesis' "
                             "decimal shift (/100, calibrateinput)")
    vigilance: float = Field(0.885, gt=0.0, le=1.0, description="Fuzzy ART vigilance rho (thesis: 0.885)")
    choice_alpha: float = Field(1e-6, gt=0.0, description="Fuzzy ART choice parameter alpha")
    learning_beta: float = Field(1.0, gt=0.0, le=1.0, description="Fuzzy ART learning rate beta")
    place_threshold: float = Field(5.0, ge=0.0, le=10.0, description="similarity score below which a new place starts")
    size_weight: float = Field(1.0, ge=0.0, le=1.0)
    quadrant_weight: float = Field(1.0, ge=0.0, le=1.0)
    relationship_weight: float = Field(1.0, ge=0.0, le=1.0)
    resolver_mode: str = Field("category", pattern="^(thesis|category)$",
                               description="location resolver: thesis (layout only, place_threshold) or category "
                               "(texture-category difference vs the place model + hysteresis; measured best)")
    category_weight: float = Field(1.0, ge=0.0, le=1.0, description="category mode: weight of the category rule pair")
    layout_weight: float = Field(0.0, ge=0.0, le=1.0,
                                 description="category mode: multiplies the size/quadrant/relationship rule weights")
    category_threshold: float = Field(3.6, ge=0.0, le=10.0,
                                      description="category mode: similarity below which a frame counts towards "
                                      "a new place")
    hysteresis_frames: int | None = Field(None, ge=1, le=100,
                                          description="consecutive frames below the threshold that start a new "
                                          "place (unset: 1 in thesis mode, 3 in category mode)")
    memory_candidates: int = Field(1, ge=1, le=100,
                                   description="patch memory: members per category kept and reconsidered as the "
                                   "category mean moves (pixels held in memory; thesis: 20)")

    @model_validator(mode="wrap")
    @classmethod
    def _apply_profile(cls, data: Any, handler):
        """Fields the input does not give take the profile's value. "Explicitly set" is pydantic's own notion: the
        keys of the input (TOML table, ``SEMSLAM_CORE__*`` variables, keyword arguments), i.e. ``model_fields_set``;
        it is kept as exactly those keys, so ``model_dump(exclude_unset=True)`` reloads to the same settings."""
        if not isinstance(data, dict):
            return handler(data)
        values = CORE_PROFILES.get(data.get("profile", "service"))  # an unknown name: the pattern reports it
        if not values:
            return handler(data)
        model = handler({**values, **data})
        object.__setattr__(model, "__pydantic_fields_set__", set(data) & set(cls.model_fields))
        return model

    def profile_overrides(self) -> dict[str, Any]:
        """Fields set explicitly to something other than the profile's value (what makes this not the profile)."""
        prof = CORE_PROFILES[self.profile]
        defaults = {name: f.get_default(call_default_factory=True) for name, f in type(self).model_fields.items()}
        return {name: getattr(self, name) for name in sorted(self.model_fields_set - {"profile"})
                if getattr(self, name) != prof.get(name, defaults[name])}


class RevisitSettings(_Section):
    """Revisit (loop-closure) detection (docs/revisits.md has the measurements behind the defaults).
    The keyframe sampling is ``storage.frame_sample_every``; revisit recall needs it at 1 (measured)."""

    enabled: bool = True
    recent_window: int = Field(20, ge=0, description="a robot's last n frames are never revisit candidates")
    threshold: float = Field(14.0, ge=0.0, description="accumulated revisit score that declares a revisit")
    gamma: float = Field(0.9, ge=0.0, lt=1.0, description="temporal filter: decay of the previous hypotheses")
    max_step: int = Field(2, ge=0, le=8, description="temporal filter: keyframes a hypothesis may advance per frame")
    retrieve_k: int = Field(20, ge=1, le=1000, description="retrieval candidates per channel")
    verify_top: int = Field(8, ge=0, le=100, description="candidates that get the geometric check")
    verify_top_tracking: int = Field(3, ge=0, le=100, description="candidates that get the geometric check while "
                                     "the robot tracks a revisit (its best hypothesis reached the threshold at the "
                                     "previous frame; 3, 4 and 5 gave the same revisits as 8, measured)")
    orb_features: int = Field(300, ge=0, le=5000, description="ORB keypoints per frame (0: no local features)")
    orb_width: int = Field(320, ge=32, le=4096, description="frames are resized to this width before ORB")
    new_word_distance: int = Field(40, ge=1, le=256, description="Hamming bits beyond which a new visual word starts")
    max_words: int = Field(20_000, ge=1, description="visual vocabulary size cap (bounds the per-frame cost)")
    words_weight: float = Field(1.0, ge=0.0, description="fusion weight of the visual-word channel")
    gradient_weight: float = Field(2.0, ge=0.0, description="fusion weight of the gradient-grid channel")
    layout_weight: float = Field(0.5, ge=0.0, description="fusion weight of the ART category layout channel")
    hog_weight: float = Field(0.0, ge=0.0, description="fusion weight of the condition-robust hog channel "
                              "(regional gradient blocks, centred on the map mean) in revisit detection along a "
                              "route (0: on the corridor it matched the same traversal's look-alikes, measured)")
    sparse_stats: str = Field("all", pattern="^(all|shared)$",
                              description="revisit detection: z-scores of the sparse channels over all rows or over "
                              "the rows sharing a term with the frame (lookups always use shared)")
    lookup_words_weight: float = Field(1.0, ge=0.0, description="lookups / localization: visual-word weight")
    lookup_gradient_weight: float = Field(1.0, ge=0.0, description="lookups / localization: gradient-grid weight")
    lookup_layout_weight: float = Field(0.0, ge=0.0, description="lookups / localization: ART layout weight")
    lookup_hog_weight: float = Field(3.0, ge=0.0, description="lookups / localization: hog channel weight (single "
                                     "images under appearance change: nordland summer -> winter, measured)")
    semantic_weight: float = Field(0.0, ge=0.0, description="evidence weight of the thesis FIS similarity")
    ransac_threshold: float = Field(1.0, gt=0.0, description="RANSAC reprojection threshold (original pixels)")
    geometric_model: str = Field("fundamental", pattern="^(fundamental|homography)$")
    ransac_max_iters: int = Field(200, ge=10, le=100_000, description="robust-estimation iterations of a candidate's "
                                  "geometric check (USAC_FAST; 500 gave the same revisits at 1.6x the time, measured)")
    cache_size: int = Field(512, ge=16, description="keyframes whose keypoints stay in memory (~15 KB each, the "
                            "others are read from the database when they are verified)")
    dense_storage: str = Field("uint8", pattern="^(float32|int16|int8|uint8)$", description="in-memory rows of "
                               "the index's gradient / hog channels: float32, or int16 / int8 / uint8 codes with a "
                               "scale per row (2x / 4x / 4x fewer bytes per keyframe). uint8: codes 0..255 of rows "
                               "with no negative value (the gradient grid and hog are histograms); no recognition "
                               "figure worse than int16's (corridor revisits R@100%P 0.505 -> 0.514), int8 moved "
                               "them (measured)")
    stationary_similarity: float = Field(0.98, gt=0.0, description="gradient-grid cosine to the robot's previous "
                                         "frame above which a frame adds no revisit evidence (standing still)")
    recent_moving: bool = Field(True, description="recent_window counts moving frames only (frames of a standing "
                                "robot between them are recent too)")
    sequence_length: int = Field(10, ge=0, le=100, description="sequence-aware evidence: frames in the best-aligned "
                                 "diagonal of similarities over the robot's recent frames (SeqSLAM; 0: off)")
    sequence_min_lag: int = Field(80, ge=0, description="no sequence evidence for the robot's own frames fewer than "
                                  "this many frames back (they correlate through its slow motion)")
    sequence_channel: str = Field("hog", pattern="^(hog|gradient)$", description="channel the sequences compare")
    sequence_velocities: list[float] = Field([0.8, 1.0, 1.25], min_length=1, description="stored keyframes per "
                                             "robot frame the diagonals may advance by")
    lookup_margin_ranks: int = Field(2, ge=0, description="lookups: a candidate's margin is its score minus the best "
                                     "score more than this many keyframes away on the route (or on another robot's)")
    sequence_weight: float = Field(1.0, ge=0.0, description="evidence per z above 1 of a candidate's sequence score "
                                   "(the mean z-score along its best diagonal)")
    route_margin_ranks: int = Field(0, ge=0, description="revisit scores minus the best score more than this many "
                                    "keyframes from the best candidate (0: off; docs/revisits.md)")
    thumbnail_width: int = Field(160, ge=0, le=1024, description="stored JPEG thumbnail width (0: none)")


class StorageSettings(_Section):
    """Where the map lives."""

    database_url: str = Field("sqlite:///semslam.db", description="SQLAlchemy URL (sqlite:/// or postgresql+psycopg://)")
    keep_last_frames: int | None = Field(
        None, ge=0, description="retention (opt-in): keep each place's reference frame and its last N other frames "
        "(None: all; pruned frames are no revisit candidates)")
    frame_sample_every: int = Field(
        1, ge=0, description="besides keyframes (new place / revisit), keep every Nth frame (0: keyframes only; "
        "revisit recall needs 1, measured)")
    busy_timeout_s: float = Field(30.0, gt=0.0, description="how long a SQLite reader / writer waits for a lock")
    frames_per_transaction: int = Field(
        1, ge=1, le=100, description="processed frames per database transaction (a crash loses at most these)")
    max_batch_delay_s: float = Field(
        1.0, gt=0.0, description="with frames_per_transaction > 1: commit a pending batch after this long")


ROBOT_PLACEHOLDER = "{robot}"


class Ros2TopicSettings(_Section):
    """One ROS 2 image topic to follow, published through rmw_zenoh or zenoh-bridge-ros2dds (no ROS needed).
    A fleet is one entry whose topic has a ``{robot}`` name part (``/fleet/{robot}/camera/image_raw``): that part
    is the robot id."""

    topic: str = Field(..., min_length=2, description="ROS 2 topic name, e.g. /robot1/camera/image_raw, or with "
                       "a {robot} name part for a fleet: /fleet/{robot}/camera/image_raw")
    message: str = Field("image", pattern="^(image|compressed)$", description="sensor_msgs Image or CompressedImage")
    transport: str = Field("rmw_zenoh", pattern="^(rmw_zenoh|bridge)$", description="rmw_zenoh or zenoh-bridge-ros2dds")
    domain_id: int = Field(0, ge=0, le=232, description="ROS_DOMAIN_ID (rmw_zenoh keys start with it)")
    bridge_namespace: str = Field("", description="zenoh-bridge-ros2dds namespace prefixed to the topic, if any")
    robot_id: str | None = Field(None, description="robot id for this topic; default: the {robot} part, else the "
                                 "bridge namespace (its last part), else the topic's first name part")
    key: str | None = Field(None, description="explicit Zenoh key expression (overrides the one built from the above)")
    odom_topic: str | None = Field(None, description="nav_msgs/Odometry topic of the same robot(s) (same transport "
                                   "and domain; with {robot} when the topic has it): each frame gets the nearest pose")

    @field_validator("topic", "odom_topic")
    @classmethod
    def _topic(cls, value: str | None) -> str | None:
        if value is None:
            return value
        parts = value.strip("/").split("/")
        if not value.strip("/") or any(c in value.replace(ROBOT_PLACEHOLDER, "") for c in "*$#? {}") or "" in parts:
            raise ValueError(f"not a ROS 2 topic name: {value!r}")
        if parts.count(ROBOT_PLACEHOLDER) > 1:
            raise ValueError(f"topic {value!r}: at most one {ROBOT_PLACEHOLDER} name part")
        if ROBOT_PLACEHOLDER in value and ROBOT_PLACEHOLDER not in parts:
            raise ValueError(f"topic {value!r}: {ROBOT_PLACEHOLDER} must be a whole name part")
        return value

    @field_validator("robot_id")
    @classmethod
    def _robot(cls, value: str | None) -> str | None:
        if value is not None and not ROBOT_ID_PATTERN.fullmatch(value):
            raise ValueError(f"robot_id {value!r} must match {ROBOT_ID_PATTERN.pattern}")
        return value

    @model_validator(mode="after")
    def _odometry(self) -> Ros2TopicSettings:
        if self.odom_topic is not None and (ROBOT_PLACEHOLDER in self.topic) != (ROBOT_PLACEHOLDER in self.odom_topic):
            raise ValueError(f"odom_topic {self.odom_topic!r} needs a {ROBOT_PLACEHOLDER} part exactly when topic "
                             f"{self.topic!r} has one")
        return self


class IngestSettings(_Section):
    """How frames come in: bounded per-robot queues, limits on what is accepted, ROS 2 topics."""

    queue_size: int = Field(4, ge=1, le=100_000, description="frames waiting per robot before the policy applies")
    queue_policy: str = Field(
        "drop_oldest", pattern="^(drop_oldest|drop_newest)$", description="full queue: drop_oldest keeps the newest"
    )
    receive_buffer: int = Field(
        1024, ge=1, le=100_000, description="samples between the Zenoh callback (which counts them) and the "
        "receive thread; overflow is counted as dropped (receive_buffer)"
    )
    workers: int = Field(2, ge=1, le=64, description="processing threads (one robot is never processed by two at once)")
    max_queued_bytes: int = Field(
        256 * 1024 * 1024, ge=1024, description="payload bytes waiting in all robot queues together (drops beyond)"
    )
    max_payload_bytes: int = Field(16 * 1024 * 1024, ge=1024, description="larger payloads are rejected (16 MiB)")
    max_image_pixels: int = Field(4096 * 4096, ge=1, description="decoded width x height above this is rejected")
    max_robots: int = Field(256, ge=1, description="frames from further robot ids are rejected")
    native_frames: bool = Field(True, description="subscribe to semslam/v1/robots/*/frames")
    ros2: list[Ros2TopicSettings] = Field(default_factory=list, description="ROS 2 image topics to follow")
    ros2_node: str = Field("semslam", pattern=r"^[A-Za-z_][A-Za-z0-9_]*$",
                           description="ROS 2 node name of the daemon's rmw_zenoh graph presence")
    ros2_graph: bool = Field(True, description="declare rmw_zenoh liveliness tokens (node + one subscription per "
                             "topic) so ROS 2 publishers see a subscriber")
    reject_log_interval_s: float = Field(5.0, gt=0.0, description="at most one log line per reason per interval")
    reject_event_interval_s: float = Field(
        1.0, gt=0.0, description="at most one `rejected` event per robot id per interval (the next says how many "
        "were suppressed)")
    robot_idle_s: float = Field(600.0, gt=0.0, description="a robot slot (stats, queue) silent this long is freed")


class DaemonSettings(_Section):
    """The `semslam serve` process."""

    daemon_id: str | None = Field(None, description="liveliness token id ({host}: this host's name, so replicas "
                                  "of one container image differ); default: semslam-<host>-<pid>")
    stats_log_interval_s: float = Field(30.0, ge=0.0, description="info log of the statistics every N s (0: off)")
    events_every_frame: bool = Field(
        True, description="publish an event for every processed frame, not only new places and revisits"
    )
    shutdown_timeout_s: float = Field(5.0, gt=0.0, description="wait at most this long for the frame in hand")
    query_workers: int = Field(4, ge=1, le=64, description="threads answering map queries over Zenoh")
    mode: str = Field("map", pattern="^(map|localize)$",
                      description="map: robots' frames build the map; localize: every robot's frames are only "
                      "matched to the existing map (no places, no learning, no writes; the matched place is in "
                      "the events)")
    localize_robots: list[str] = Field(default_factory=list,
                                       description="robots localized on the map while the others map (mode = map)")
    assignment: str = Field("all", pattern="^(all|rendezvous|list)$",
                            description="robots this daemon maps: all it receives; rendezvous: each robot by one of "
                            "the live daemons matching peers (docs/daemon.md); list: those matching robots")
    robots: list[str] = Field(default_factory=list, description="assignment = list: robot ids (glob patterns)")
    peers: str = Field("*", description="assignment = rendezvous: glob over the live daemon ids that share the "
                       "robots (all on one map)")

    @field_validator("daemon_id")
    @classmethod
    def _daemon_id(cls, value: str | None) -> str | None:
        if value is not None and "{host}" in value:
            import socket

            host = re.sub(r"[^A-Za-z0-9_.\-]", "-", socket.gethostname())[:40].strip("-.") or "host"
            value = value.replace("{host}", host)[:64]
        if value is not None and not ROBOT_ID_PATTERN.fullmatch(value):
            raise ValueError(f"daemon_id {value!r} must match {ROBOT_ID_PATTERN.pattern}")
        return value


class HttpSettings(_Section):
    """The operators' HTTP API and web viewer."""

    enabled: bool = True
    host: str = "127.0.0.1"
    port: int = Field(8080, ge=0, le=65535)
    api_token: SecretStr | None = Field(
        None, description="bearer token for mutations (label, note, operator links); unset: mutations refused"
    )
    max_lookup_image_bytes: int = Field(8 * 1024 * 1024, ge=1024, description="largest loop-closure lookup image")
    max_lookup_image_pixels: int = Field(4096 * 4096, ge=64, description="largest lookup image (width x height)")
    tls_certificate: File | None = Field(None, description="serve HTTPS with this certificate (PEM; with "
                                        "tls_private_key), or leave TLS to a reverse proxy")
    tls_private_key: File | None = Field(None, description="the certificate's private key (PEM)")
    tls_client_ca: File | None = Field(None, description="require client certificates signed by this CA (mutual TLS)")

    @model_validator(mode="after")
    def _tls_pair(self) -> HttpSettings:
        if (self.tls_certificate is None) != (self.tls_private_key is None):
            raise ValueError("http.tls_certificate and http.tls_private_key go together")
        if self.tls_client_ca and not self.tls_certificate:
            raise ValueError("http.tls_client_ca needs http.tls_certificate (mutual TLS is TLS)")
        return self


class ApiSettings(_Section):
    """Limits of the map query API on both transports (Zenoh and HTTP); what a refused client gets back is in the
    query-API docs. The lookup image limits and the token are in ``[http]``."""

    max_body_bytes: int = Field(64 * 1024, ge=256, le=16 * 1024 * 1024,
                                description="largest request body except lookup images (mutation JSON); larger: 413 "
                                "before the body is read")
    max_pending_queries: int = Field(64, ge=1, le=100_000, description="map queries (not lookups) in progress or "
                                     "waiting, both transports together; beyond: 503 busy at once")
    max_pending_lookups: int = Field(8, ge=1, le=10_000, description="loop-closure lookups in progress or waiting; "
                                     "beyond: 503 busy at once (each holds up to max_lookup_image_bytes)")
    lookup_workers: int = Field(2, ge=1, le=64, description="threads answering Zenoh lookups (the map queries have "
                                "daemon.query_workers)")
    busy_retry_after_s: float = Field(1.0, gt=0.0, le=3600.0, description="Retry-After of a busy answer (s)")
    body_timeout_s: float = Field(10.0, gt=0.0, le=600.0, description="HTTP: a request body not complete after "
                                  "this long is refused with 408 (a trickling client holds an admission slot)")
    refusal_log_interval_s: float = Field(5.0, gt=0.0, description="at most one busy log line per interval")


class FoxgloveSettings(_Section):
    """A live view in Foxglove: a foxglove-sdk WebSocket server in the daemon (docs/operators.md), off by default."""

    enabled: bool = Field(False, description="start the Foxglove WebSocket server with the daemon")
    host: str = Field("127.0.0.1", description="address to bind (loopback by default)")
    port: int = Field(8765, ge=0, le=65535, description="WebSocket port (0: any free port)")
    scene_interval_s: float = Field(2.0, gt=0, le=3600, description="publish the place graph scene and the counts "
                                    "at most this often (only when the map changed or a client subscribed)")
    scale_m: float = Field(50.0, gt=0, description="the extent in metres of the places without a pose (laid out "
                           "as in the viewer)")
    message_backlog: int = Field(256, ge=1, le=100000, description="messages queued per client before the oldest "
                                 "are dropped (a slow client never holds up the daemon)")


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="SEMSLAM_", env_nested_delimiter="__", extra="forbid")

    core: CoreSettings = Field(default_factory=CoreSettings)
    revisit: RevisitSettings = Field(default_factory=RevisitSettings)
    storage: StorageSettings = Field(default_factory=StorageSettings)
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings)
    http: HttpSettings = Field(default_factory=HttpSettings)
    api: ApiSettings = Field(default_factory=ApiSettings)
    ingest: IngestSettings = Field(default_factory=IngestSettings)
    daemon: DaemonSettings = Field(default_factory=DaemonSettings)
    foxglove: FoxgloveSettings = Field(default_factory=FoxgloveSettings)

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        # Environment variables override the TOML file, which is passed as init arguments.
        return env_settings, init_settings


def load_settings(path: str | Path | None = None, **overrides: Any) -> Settings:
    """Read settings from a TOML file (optional), then ``SEMSLAM_*`` variables; raise ``ValueError`` with a
    message that names the file and the bad field when validation fails."""
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except FileNotFoundError:
            raise ValueError(f"config file not found: {p}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{p}: not valid TOML: {exc}") from None
    for section, values in overrides.items():
        data.setdefault(section, {}).update(values)
    try:
        return Settings(**data)
    except Exception as exc:  # pydantic.ValidationError: re-raise with the file named
        where = f"{path}: " if path else ""
        raise ValueError(f"{where}invalid configuration:\n{exc}") from None


def _type_name(t: Any) -> str:
    """``str or None`` for ``str | None`` (also through ``Annotated``), ``list[str]`` for generics."""
    import types
    import typing

    args = typing.get_args(t)
    if typing.get_origin(t) is typing.Annotated:
        return _type_name(args[0])
    if typing.get_origin(t) in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in args)
    if t is type(None):
        return "None"
    origin = typing.get_origin(t)
    if origin is not None and args and hasattr(origin, "__name__"):
        return f"{origin.__name__}[{', '.join(_type_name(a) for a in args)}]"
    return getattr(t, "__name__", None) or str(t).replace("typing.", "")


def settings_reference() -> str:
    """Markdown tables of every settings section (field, type, default, description), from the models, so that the
    configuration reference matches the code (docs/configuration.md embeds this output: scripts/build_docs.py)."""
    import json as _json

    def table(model: type[BaseModel], prefix: str) -> list[str]:
        rows = ["| field | type | default | description |", "|---|---|---|---|"]
        for name, f in model.model_fields.items():
            ann = _type_name(f.annotation)
            if f.is_required():
                default = "(required)"
            else:
                value = f.get_default(call_default_factory=True)
                if isinstance(value, BaseModel):
                    rows.append(f"| `{prefix}{name}` | table | | the `.{name}` table below |")
                    continue
                try:
                    default = _json.dumps(value.get_secret_value() if hasattr(value, "get_secret_value") else value)
                except TypeError:
                    default = str(value)
            desc = (f.description or "").replace("|", "\\|")
            rows.append(f"| `{prefix}{name}` | {ann.replace('|', 'or')} | `{default}` | {desc} |")
        return rows

    def doc(model: type[BaseModel]) -> str:  # the docstring's first paragraph, on one line
        return " ".join((model.__doc__ or "").strip().split("\n\n")[0].split())

    out: list[str] = []

    def section(name: str, model: type[BaseModel]) -> None:
        nonlocal out
        out += [f"### `[{name}]`", "", doc(model), "", *table(model, ""), ""]
        for field, f in model.model_fields.items():  # nested sections, e.g. [zenoh.tls]
            if isinstance(f.annotation, type) and issubclass(f.annotation, BaseModel):
                section(f"{name}.{field}", f.annotation)

    for name, f in Settings.model_fields.items():
        section(name, f.annotation)
    out += ["### `[[ingest.ros2]]` (one table per topic)", "", doc(Ros2TopicSettings), "",
            *table(Ros2TopicSettings, ""), ""]
    out += ["### `[[zenoh.access.groups]]` (one table per group)", "", doc(ZenohAccessGroup), "",
            *table(ZenohAccessGroup, ""), ""]
    return "\n".join(out)
