"""Settings of the Zenoh session (``[zenoh]``, with its ``tls``, ``auth`` and ``access`` tables): split out of
``service.config``, which re-exports every name here."""

from __future__ import annotations

from pydantic import Field, SecretStr, field_validator, model_validator

from service.config_base import ROBOT_ID_PATTERN, File, _Section

TLS_FILES = ("root_ca_certificate", "listen_certificate", "listen_private_key", "connect_certificate",
             "connect_private_key")


class ZenohTlsSettings(_Section):
    """TLS on the daemon's Zenoh links (PEM files), for endpoints written ``tls/<host>:<port>``."""

    root_ca_certificate: File | None = Field(None, description="CA certificate the peers' certificates are checked "
                                            "against (clients: the daemon's; with enable_mtls: the clients')")
    listen_certificate: File | None = Field(None, description="this session's certificate on tls/ listeners")
    listen_private_key: File | None = Field(None, description="its private key")
    connect_certificate: File | None = Field(None, description="certificate presented when connecting (mutual TLS)")
    connect_private_key: File | None = Field(None, description="its private key")
    enable_mtls: bool = Field(False, description="mutual TLS: a peer must present a certificate signed by "
                              "root_ca_certificate (set it on both sides)")
    verify_name_on_connect: bool = Field(True, description="check the server certificate's name when connecting")
    close_link_on_expiration: bool = Field(False, description="close a link when the peer's certificate expires")


class ZenohAuthSettings(_Section):
    """User-password authentication of Zenoh sessions (Zenoh's usrpwd): who may open a session with the daemon."""

    user: str | None = Field(None, description="the name this session authenticates with when it connects")
    password: SecretStr | None = Field(None, description="its password")
    dictionary_file: File | None = Field(None, description="file of user:password lines: the sessions this one "
                                        "accepts (a listener without it accepts anyone)")

    @model_validator(mode="after")
    def _pair(self) -> ZenohAuthSettings:
        if (self.user is None) != (self.password is None):
            raise ValueError("zenoh.auth: user and password go together")
        return self


class ZenohAccessGroup(_Section):
    """One group of clients, identified by TLS certificate common name, user name and / or network interface, and
    what it may do on the daemon's session."""

    name: str = Field(..., pattern=r"^[A-Za-z0-9_\-]{1,40}$", description="group id (unique)")
    cert_common_names: list[str] = Field(default_factory=list, description="TLS certificate CNs (mutual TLS)")
    usernames: list[str] = Field(default_factory=list, description="usrpwd user names")
    interfaces: list[str] = Field(default_factory=list, description="network interfaces, e.g. lo")
    publish_frames: list[str] = Field(default_factory=list, description="robot ids whose frames the group may "
                                      "publish on semslam/v1/robots/<id>/frames (\"*\": any robot)")
    publish_keys: list[str] = Field(default_factory=list, description="further key expressions it may put on "
                                    "(ROS 2 image topics)")
    read_map: bool = Field(False, description="map and stats queries, loop-closure lookups, events, liveliness")
    mutate_map: bool = Field(False, description="label, note and link mutations (they still need the api token)")

    @field_validator("publish_frames")
    @classmethod
    def _robots(cls, values: list[str]) -> list[str]:
        for v in values:
            if v != "*" and not ROBOT_ID_PATTERN.fullmatch(v):
                raise ValueError(f"publish_frames: {v!r} is not a robot id (or \"*\")")
        return values

    @model_validator(mode="after")
    def _identified(self) -> ZenohAccessGroup:
        if not (self.cert_common_names or self.usernames or self.interfaces):
            raise ValueError(f"access group {self.name!r}: give cert_common_names, usernames or interfaces")
        return self


class ZenohAccessSettings(_Section):
    """Access control (Zenoh ACL) on the daemon's session: with ``enabled``, everything not granted to a group is
    denied (a denied query gets no reply: the client times out)."""

    enabled: bool = Field(False, description="deny by default; grant per group")
    groups: list[ZenohAccessGroup] = Field(default_factory=list, description="who may do what")

    @model_validator(mode="after")
    def _unique(self) -> ZenohAccessSettings:
        names = [g.name for g in self.groups]
        if len(set(names)) != len(names):
            raise ValueError(f"zenoh.access: group names must be unique, got {names}")
        return self


class ZenohSettings(_Section):
    """The Zenoh session of the daemon (and the defaults of ``semslam replay``).

    The library's own default listens on every interface; semslam listens on loopback only unless told otherwise.
    """

    mode: str = Field("peer", pattern="^(peer|client|router)$", description="Zenoh mode: peer, client or router")
    listen: list[str] = Field(
        default_factory=lambda: ["tcp/127.0.0.1:7447"], description="endpoints to listen on, e.g. tcp/0.0.0.0:7447"
    )
    connect: list[str] = Field(default_factory=list, description="endpoints to connect to, e.g. tcp/10.0.0.2:7447")
    multicast_scouting: bool = Field(False, description="discover peers by UDP multicast")
    gossip_scouting: bool = Field(False, description="learn of further peers from connected ones")
    extra_json5: str = Field(
        "", description="extra Zenoh config as a JSON5 object, merged over the above (any key of the Zenoh config)"
    )
    max_message_bytes: int = Field(
        32 * 1024 * 1024, ge=65536, description="largest Zenoh message received (frames, lookup images); larger ones "
        "are dropped by Zenoh (its own default: 1 GiB)")
    tls: ZenohTlsSettings = Field(default_factory=ZenohTlsSettings)
    auth: ZenohAuthSettings = Field(default_factory=ZenohAuthSettings)
    access: ZenohAccessSettings = Field(default_factory=ZenohAccessSettings)

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, values: list[str]) -> list[str]:
        for v in values:
            if "/" not in v or v.startswith("/") or v.endswith("/"):
                raise ValueError(f"not a Zenoh endpoint: {v!r} (expected e.g. tcp/127.0.0.1:7447)")
        return values

    @model_validator(mode="after")
    def _tls_files(self) -> ZenohSettings:
        secure = [e for e in self.listen if e.split("/", 1)[0] in ("tls", "quic")]
        if secure and not (self.tls.listen_certificate and self.tls.listen_private_key):
            raise ValueError(f"zenoh.listen {secure} needs zenoh.tls.listen_certificate and listen_private_key")
        if self.tls.enable_mtls and not self.tls.root_ca_certificate:
            raise ValueError("zenoh.tls.enable_mtls needs zenoh.tls.root_ca_certificate (the CA of the peers)")
        return self

    @field_validator("extra_json5")
    @classmethod
    def _json5(cls, value: str) -> str:
        if value.strip():
            import zenoh  # local: keep `import service.config` light

            try:
                zenoh.Config.from_json5(value)
            except Exception as exc:
                raise ValueError(f"extra_json5 is not a valid Zenoh config: {exc}") from None
        return value
