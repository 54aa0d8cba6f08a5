"""Zenoh configuration from the ``[zenoh]`` settings, and the key space of semslam v1.

Defaults differ from the library's on purpose: peer mode listening on ``tcp/127.0.0.1:7447`` only (the library
listens on every interface), multicast and gossip scouting off. ``extra_json5`` is passed through: any key of the
Zenoh configuration set there wins over the fields above.
"""

from __future__ import annotations

import json
from typing import Any

from service.config import ROBOT_ID_PATTERN, ZenohSettings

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
    return {
        "mode": mode or z.mode,
        "listen/endpoints": list(z.listen if listen is None else listen),
        "connect/endpoints": list(z.connect if connect is None else connect),
        "scouting/multicast/enabled": z.multicast_scouting,
        "scouting/gossip/enabled": z.gossip_scouting,
    }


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
    return base.model_copy(update={"mode": "peer", "listen": [], "connect": eps})
