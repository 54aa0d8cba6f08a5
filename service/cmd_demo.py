"""`semslam demo`: the one-command tour of semslam on one machine.

Generates a simulated robot tour, starts `semslam serve` as a child process (SQLite file in the work directory,
Zenoh peer on loopback), replays the tour over Zenoh as a robot, waits until the daemon has processed it (polling
the ``semslam/v1/stats`` query), prints a map summary and the web viewer's URL, then stops the daemon (or keeps
serving with ``--keep-serving``). Child processes are terminated on every exit path, Ctrl-C included.

The Zenoh stats helpers here (``health_endpoints``, ``query_stats``) are also what the Docker health check uses.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

HELP = "one-command demo: simulated robot -> Zenoh -> semslam serve; prints the map summary and viewer URL"

STATS_KEY = "semslam/v1/stats"


def health_endpoints(settings: Any) -> list[str]:
    """Where to reach the daemon described by ``settings`` (a ``service.config.Settings``): its router when it
    runs as a Zenoh client, else its own listen endpoints (wildcard addresses mapped to loopback)."""
    z = settings.zenoh
    if z.mode == "client":
        return list(z.connect)
    eps = []
    for ep in z.listen:
        proto, _, addr = ep.partition("/")
        host, _, port = addr.rpartition(":")
        if host in ("0.0.0.0", "[::]", "::", ""):
            host = "127.0.0.1"
        eps.append(f"{proto}/{host}:{port}")
    return eps or list(z.connect)


def zenoh_client_config(endpoints: list[str]) -> str:
    """JSON5 of a Zenoh client session connecting to ``endpoints`` only (no scouting, no listening)."""
    return json.dumps({
        "mode": "client",
        "connect": {"endpoints": list(endpoints)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    })


def query_stats(session: Any, timeout: float = 3.0, daemon_id: str | None = None) -> list[dict]:
    """The JSON replies to ``semslam/v1/stats`` (one per daemon answering); replies that are errors or not JSON
    objects are skipped. With ``daemon_id``, only replies whose ``daemon_id`` field (if any) matches."""
    out = []
    for reply in session.get(STATS_KEY, timeout=timeout):
        if reply.ok is None:
            continue
        try:
            data = json.loads(reply.ok.payload.to_bytes())
        except (ValueError, UnicodeDecodeError):
            continue
        if not isinstance(data, dict):
            continue
        if daemon_id and data.get("daemon_id") not in (None, daemon_id):
            continue
        out.append(data)
    return out


def check_health(settings: Any, timeout: float = 5.0) -> tuple[bool, str]:
    """Open a short Zenoh client session to the daemon of ``settings`` and ask for its statistics."""
    import zenoh

    endpoints = health_endpoints(settings)
    if not endpoints:
        return False, "no Zenoh endpoint to reach the daemon (zenoh.listen and zenoh.connect are empty)"
    try:
        session = zenoh.open(zenoh.Config.from_json5(zenoh_client_config(endpoints)))
    except Exception as exc:  # zenoh.ZError: nothing listening there
        return False, f"cannot reach {endpoints}: {exc}"
    try:
        replies = query_stats(session, timeout=timeout, daemon_id=settings.daemon.daemon_id)
    finally:
        session.close()
    if not replies:
        return False, f"no reply to {STATS_KEY} via {endpoints}"
    return True, json.dumps(replies[0])[:200]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    pass


def run(args: argparse.Namespace) -> int:
    import sys

    print("semslam demo: needs `semslam serve` and `semslam replay`, not built yet", file=sys.stderr)
    return 1
