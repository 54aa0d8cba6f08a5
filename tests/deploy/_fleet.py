"""Several `semslam serve` on one PostgreSQL map behind one Zenoh router, on loopback, and robots publishing JPEG
frames: the compose topology of docker/compose.yaml's ``semslam-postgres`` replicas without Docker. Used by
tests/deploy/test_deploy_scaleout.py and benchmarks/bench_scaleout.py."""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[2]
PG_HOST = os.environ.get("SEMSLAM_TEST_PG", "postgres@127.0.0.1:5432")


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# --- PostgreSQL ----------------------------------------------------------------------------------------------------
def _pg_admin():
    import psycopg

    try:
        return psycopg.connect(f"postgresql://{PG_HOST}/postgres", autocommit=True, connect_timeout=3)
    except psycopg.OperationalError:
        return psycopg.connect(f"postgresql://{PG_HOST}/test", autocommit=True, connect_timeout=3)


def create_database(name: str) -> str:
    """A fresh database; returns its SQLAlchemy URL. Raises when no server is reachable."""
    with _pg_admin() as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        conn.execute(f'CREATE DATABASE "{name}"')
    return f"postgresql+psycopg://{PG_HOST}/{name}"


def drop_database(name: str) -> None:
    with contextlib.suppress(Exception), _pg_admin() as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def sql(url: str, query: str) -> list[tuple]:
    import psycopg

    with psycopg.connect(url.replace("+psycopg", ""), autocommit=True) as conn:
        return conn.execute(query).fetchall()


# --- Zenoh ---------------------------------------------------------------------------------------------------------
def open_router(port: int):
    """A Zenoh session in router mode on 127.0.0.1 (stands in for zenohd)."""
    import zenoh

    return zenoh.open(zenoh.Config.from_json5(json.dumps({
        "mode": "router", "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]}, "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}})))


def open_client(port: int):
    import zenoh

    return zenoh.open(zenoh.Config.from_json5(json.dumps({
        "mode": "client", "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}})))


def stats_by_daemon(session, timeout: float = 2.0) -> dict[str, dict]:
    """Every daemon's answer to semslam/v1/stats, by daemon id."""
    import zenoh

    out = {}  # every daemon's reply: all queryables, no consolidation (the replies share one key)
    for reply in session.get("semslam/v1/stats", timeout=timeout, target=zenoh.QueryTarget.ALL,
                             consolidation=zenoh.ConsolidationMode.NONE):
        if reply.ok is not None:
            with contextlib.suppress(ValueError):
                snap = json.loads(reply.ok.payload.to_bytes())
                out[snap.get("daemon_id")] = snap
    return out


# --- daemons -------------------------------------------------------------------------------------------------------
def compose_env(service: str = "semslam-postgres") -> dict[str, str]:
    """The SEMSLAM_* environment of a compose service, ${VAR:-default} resolved to the default."""
    compose = yaml.safe_load((REPO / "docker" / "compose.yaml").read_text())
    env = compose["services"][service]["environment"]
    return {k: re.sub(r"\$\{(\w+):-([^}]*)\}", r"\2", str(v)) for k, v in env.items()}


class Serve:
    """``python -m service.cli -v serve`` with a SEMSLAM_* environment (compose's, with loopback changes)."""

    def __init__(self, workdir: Path, env: dict[str, str], name: str, nice: int = 0) -> None:
        self.env, self.name, self.nice = env, name, nice
        self.log_path = Path(workdir) / f"serve-{name}.log"
        self.proc: subprocess.Popen | None = None

    def start(self) -> Serve:
        full = {k: v for k, v in os.environ.items() if not k.startswith("SEMSLAM_")} | self.env
        full["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
        self._log = open(self.log_path, "ab")  # noqa: SIM115 - closed in wait()
        cmd = [sys.executable, "-m", "service.cli", "-v", "serve"]
        if self.nice:
            cmd = ["nice", "-n", str(self.nice), *cmd]
        self.proc = subprocess.Popen(cmd, env=full, stdout=self._log, stderr=subprocess.STDOUT, cwd=REPO)
        return self

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def signal(self, sig: int = signal.SIGTERM) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)

    def wait(self, timeout: float = 60.0) -> int | None:
        if self.proc is None:
            return None
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait(10)
        finally:
            with contextlib.suppress(Exception):
                self._log.close()


def daemon_env(router_port: int, db_url: str, daemon_id: str, **extra: str) -> dict[str, str]:
    """The semslam-postgres replica's environment on loopback: the router's address, the test database, its own
    daemon id (one host here, so {host} alone would not tell replicas apart), no HTTP."""
    env = compose_env("semslam-postgres")
    env = {k: v.replace("tcp/zenoh:7447", f"tcp/127.0.0.1:{router_port}") for k, v in env.items()}
    env |= {"SEMSLAM_STORAGE__DATABASE_URL": db_url, "SEMSLAM_DAEMON__DAEMON_ID": daemon_id,
            "SEMSLAM_HTTP__ENABLED": "false", "SEMSLAM_DAEMON__STATS_LOG_INTERVAL_S": "5"}
    return env | extra


def wait_live(session, ids: list[str], timeout: float = 120.0, procs: list[Serve] = ()) -> dict[str, dict]:
    """Until every daemon of ``ids`` answers stats and sees exactly ``ids`` as the live daemons."""
    deadline = time.monotonic() + timeout
    snaps: dict[str, dict] = {}
    while time.monotonic() < deadline:
        for p in procs:
            if p.proc is not None and p.proc.poll() is not None:
                raise AssertionError(f"{p.name} exited with {p.proc.returncode}:\n{p.log()[-3000:]}")
        snaps = stats_by_daemon(session, timeout=1.0)
        if all(sorted(snaps.get(d, {}).get("assignment", {}).get("daemons", [])) == sorted(ids) for d in ids):
            return snaps
        time.sleep(0.2)
    raise AssertionError(f"daemons {ids} not all up and seeing each other in {timeout} s: "
                         f"{ {d: s.get('assignment') for d, s in snaps.items()} }")


# --- robots --------------------------------------------------------------------------------------------------------
def jpeg_frames(n: int = 40, size: tuple[int, int] = (160, 120), seed: int = 0) -> list[bytes]:
    import cv2

    from simulator import iter_frames

    return [cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes()
            for _i, img, _t, _w in iter_frames(seed, n, size)]


class Robots:
    """Robots publishing JPEG frames (native attachment: sequence number + capture stamp) and the events of
    every daemon, recorded as (robot, seq, daemon id, type, arrival time)."""

    def __init__(self, session, robots: list[str], frames: list[bytes]) -> None:
        import zenoh

        from service.zenoh_session import frames_key

        self.session, self.robots, self.frames = session, robots, frames
        self.seq = dict.fromkeys(robots, 0)
        self.events: list[tuple[str, int, str, str, float]] = []
        self._lock = threading.Lock()
        self.pubs = {r: session.declare_publisher(frames_key(r), encoding=zenoh.Encoding.IMAGE_JPEG,
                                                  congestion_control=zenoh.CongestionControl.BLOCK)
                     for r in robots}
        self._sub = session.declare_subscriber("semslam/v1/robots/*/events", self._on_event)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.published = 0

    def _on_event(self, sample) -> None:
        try:
            e = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with self._lock:
            self.events.append((e.get("robot_id"), e.get("seq"), e.get("daemon_id"), e.get("type"), time.time()))

    def publish(self, robot: str) -> None:
        from service.frame_decoding import pack_attachment

        s = self.seq[robot]
        self.pubs[robot].put(self.frames[s % len(self.frames)], attachment=pack_attachment(s, time.time()))
        self.seq[robot] = s + 1
        self.published += 1

    def start(self, hz_per_robot: float) -> Robots:
        """Publish every robot's next frame at ``hz_per_robot`` in a thread until ``stop()``."""
        def run() -> None:
            period, nxt = 1.0 / hz_per_robot, time.monotonic()
            while not self._stop.is_set():
                for r in self.robots:
                    self.publish(r)
                nxt += period
                self._stop.wait(max(0.0, nxt - time.monotonic()))

        self._stop.clear()
        self._thread = threading.Thread(target=run, name="robots", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)

    def snapshot(self) -> list[tuple[str, int, str, str, float]]:
        with self._lock:
            return list(self.events)

    def close(self) -> None:
        self.stop()
        with contextlib.suppress(Exception):
            self._sub.undeclare()


def robots_per_daemon(daemons: list[str], per_daemon: int) -> list[str]:
    """Robot ids ``bot<i>`` such that each daemon owns ``per_daemon`` of them (rendezvous over ``daemons``),
    grouped by daemon in the order given."""
    from collections import defaultdict

    from service.assignment import rendezvous_owner

    out: dict[str, list[str]] = defaultdict(list)
    i = 0
    while any(len(out[d]) < per_daemon for d in daemons):
        r = f"bot{i}"
        o = rendezvous_owner(r, daemons)
        if len(out[o]) < per_daemon:
            out[o].append(r)
        i += 1
    return [r for d in daemons for r in out[d]]


def stop_all(procs, sig: int = signal.SIGTERM, timeout: float = 60.0) -> None:
    """Signal every daemon first, then wait for each (they stop in parallel)."""
    for p in procs:
        p.signal(sig)
    for p in procs:
        p.wait(timeout)
