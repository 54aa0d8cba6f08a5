"""Zenoh configuration from the ``[zenoh]`` settings, and the key space of semslam v1.

Defaults differ from the library's on purpose: peer mode listening on ``tcp/127.0.0.1:7447`` only (the library
listens on every interface), multicast and gossip scouting off, messages above ``max_message_bytes`` (32 MiB,
the library: 1 GiB) dropped. ``[zenoh.tls]``, ``[zenoh.auth]`` and ``[zenoh.access]`` become Zenoh's own
``transport/link/tls``, ``transport/auth/usrpwd`` and ``access_control`` (``access_control()`` builds the ACL from
the groups). ``extra_json5`` is passed through: any key of the Zenoh configuration set there wins over the rest.
"""

from __future__ import annotations

import json
from typing import Any

from service.config import ROBOT_ID_PATTERN, TLS_FILES, ZenohAccessSettings, ZenohSettings

PREFIX = "semslam/v1"
FRAMES_ANY_ROBOT = f"{PREFIX}/robots/*/frames"
STATS_KEY = f"{PREFIX}/stats"


def frames_key(robot_id: str) -> str:
    return f"{PREFIX}/robots/{robot_id}/frames"


def events_key(robot_id: str) -> str:
    return f"{PREFIX}/robots/{robot_id}/events"


def alive_key(daemon_id: str) -> str:
    return f"{PREFIX}/alive/{daemon_id}"


def robot_of_frames_key(key: str) -> str | None:
    """``<robot_id>`` of ``semslam/v1/robots/<robot_id>/frames``, or None when it is not a valid robot id."""
    parts = key.split("/")
    if len(parts) != 5 or parts[:3] != ["semslam", "v1", "robots"] or parts[4] != "frames":
        return None
    rid = parts[3]
    return rid if ROBOT_ID_PATTERN.fullmatch(rid) else None


def config_dict(z: ZenohSettings, *, mode: str | None = None, listen: list[str] | None = None,
                connect: list[str] | None = None) -> dict[str, Any]:
    """The keys semslam sets (before ``extra_json5``), as ``path -> value``."""
    d: dict[str, Any] = {
        "mode": mode or z.mode,
        "listen/endpoints": list(z.listen if listen is None else listen),
        "connect/endpoints": list(z.connect if connect is None else connect),
        "scouting/multicast/enabled": z.multicast_scouting,
        "scouting/gossip/enabled": z.gossip_scouting,
        "transport/link/rx/max_message_size": z.max_message_bytes,
    }
    tls = z.tls
    for name in TLS_FILES:
        if getattr(tls, name):
            d[f"transport/link/tls/{name}"] = getattr(tls, name)
    if tls.enable_mtls:
        d["transport/link/tls/enable_mtls"] = True
    if not tls.verify_name_on_connect:
        d["transport/link/tls/verify_name_on_connect"] = False
    if tls.close_link_on_expiration:
        d["transport/link/tls/close_link_on_expiration"] = True
    if z.auth.user:
        d["transport/auth/usrpwd/user"] = z.auth.user
        d["transport/auth/usrpwd/password"] = z.auth.password.get_secret_value()
    if z.auth.dictionary_file:
        d["transport/auth/usrpwd/dictionary_file"] = z.auth.dictionary_file
    if z.access.enabled:
        d["access_control"] = access_control(z.access)
    return d


# what the groups of [zenoh.access] may do, as key expressions of the semslam v1 key space
_EVENTS_ANY_ROBOT = f"{PREFIX}/robots/*/events"
_ALIVE = f"{PREFIX}/alive/**"


def access_control(access: ZenohAccessSettings) -> dict[str, Any]:
    """Zenoh's ``access_control`` block for ``[zenoh.access]``: deny by default; per group, rules for what it was
    granted, on the daemon's session (ingress: what the group sends, egress: what it is told / answered).

    ``publish_frames``: put on the robots' frame keys, see the daemon's frame subscribers, its robots' events and
    the stats; ``read_map``: the read-only map keys, lookups, stats, every robot's events, liveliness;
    ``mutate_map``: the mutation keys. Everyone granted anything sees the daemon's queryables and gets replies."""
    from api.zenoh_transport import MUTATION_KEYS, READ_KEYS

    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for g in access.groups:
        mine: list[str] = []

        def allow(what: str, messages: list[str], flow: str, keys: list[str], g=g, mine=mine) -> None:
            rid = f"{g.name}-{what}"
            rules.append({"id": rid, "messages": messages, "flows": [flow], "permission": "allow",
                          "key_exprs": list(dict.fromkeys(keys))})
            mine.append(rid)

        frames = [FRAMES_ANY_ROBOT if r == "*" else frames_key(r) for r in g.publish_frames]
        if frames or g.publish_keys:
            allow("put-frames", ["put"], "ingress", frames + g.publish_keys)
            # the declaration is checked against the daemon's own (wildcard) subscriber key expressions
            allow("see-frame-subscribers", ["declare_subscriber"], "egress", [FRAMES_ANY_ROBOT, *g.publish_keys])
        events = [_EVENTS_ANY_ROBOT if r == "*" else events_key(r) for r in g.publish_frames]
        queries = [STATS_KEY] if frames or g.publish_keys else []
        if g.read_map:
            events = [_EVENTS_ANY_ROBOT]
            queries += [*READ_KEYS, STATS_KEY]
            allow("liveliness", ["liveliness_query", "declare_liveliness_subscriber"], "ingress", [_ALIVE])
            allow("see-liveliness", ["liveliness_token"], "egress", [_ALIVE])
        if g.mutate_map:
            queries += list(MUTATION_KEYS)
        if events:
            allow("subscribe-events", ["declare_subscriber"], "ingress", events)
            allow("get-events", ["put"], "egress", events)
        if queries:
            allow("query", ["query"], "ingress", queries)
            allow("see-queryables", ["declare_queryable", "reply"], "egress", [f"{PREFIX}/**"])
        subject = {"id": g.name}
        for field in ("cert_common_names", "usernames", "interfaces"):
            if getattr(g, field):
                subject[field] = list(getattr(g, field))
        subjects.append(subject)
        if mine:
            policies.append({"id": g.name, "rules": mine, "subjects": [g.name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def build_config(z: ZenohSettings, **overrides: Any):
    """A ``zenoh.Config``: the settings' fields, then ``extra_json5`` over them. ``overrides`` (mode, listen,
    connect) replace fields, e.g. ``listen=[]`` for a robot-side session that only connects."""
    import zenoh

    extra = z.extra_json5.strip()
    conf = zenoh.Config.from_json5(extra) if extra else zenoh.Config()
    library_default = zenoh.Config()
    for path, value in config_dict(z, **overrides).items():
        if extra and conf.get_json(path) != library_default.get_json(path):
            continue  # the pass-through block sets it (unset keys read as the library default, often null)
        conf.insert_json5(path, json.dumps(value))
    return conf


def open_session(z: ZenohSettings, **overrides: Any):
    import zenoh

    return zenoh.open(build_config(z, **overrides))


def client_settings(connect: str | list[str], base: ZenohSettings | None = None) -> ZenohSettings:
    """Settings of a session that connects to ``connect`` and listens nowhere (robots, tests, tools)."""
    eps = [connect] if isinstance(connect, str) else list(connect)
    base = base or ZenohSettings()
    # TLS and user-password settings carry over (the client side of them); access control is the daemon's
    return base.model_copy(update={"mode": "peer", "listen": [], "connect": eps, "access": ZenohAccessSettings()})
