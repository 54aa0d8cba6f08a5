"""Deployment files: docker/compose.yaml and docker/Dockerfile (Docker cannot run here, so they are parsed and
checked against the project: services, ports, volumes, profile, environment accepted by the real settings
model, health check) and the health check script, run against a live Zenoh stats queryable."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
import yaml

from service.config import Settings
from tests.conftest import free_port

REPO = Path(__file__).resolve().parents[2]
DOCKER = REPO / "docker"


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((DOCKER / "compose.yaml").read_text())


def _ports(service: dict) -> dict[int, int]:
    out = {}
    for p in service.get("ports", []):
        host, _, container = str(p).rpartition(":")
        out[int(container.split("/")[0])] = int(host.split("-")[0])  # a range (replicas): its first port
    return out


def _settings_from(env: dict, monkeypatch) -> Settings:
    """Build the daemon's settings exactly as the container would: from its SEMSLAM_* environment."""
    for k in list(os.environ):
        if k.startswith("SEMSLAM_"):
            monkeypatch.delenv(k)
    for k, v in env.items():
        monkeypatch.setenv(k, re.sub(r"\$\{(\w+):-([^}]*)\}", r"\2", str(v)))  # compose's ${VAR:-default}
    return Settings()


def test_services_and_profile(compose):
    s = compose["services"]
    assert {"zenoh", "semslam", "postgres", "semslam-postgres"} <= set(s)
    assert s["zenoh"]["image"].split(":")[0].endswith("eclipse/zenoh")
    assert "profiles" not in s["zenoh"] and "profiles" not in s["semslam"]  # the default stack
    assert s["postgres"]["profiles"] == ["postgres"] == s["semslam-postgres"]["profiles"]
    assert s["postgres"]["image"].startswith("postgres:")
    for name in ("semslam", "semslam-postgres"):
        assert s[name]["build"]["dockerfile"] == "docker/Dockerfile"
        assert (DOCKER / s[name]["build"]["context"] / s[name]["build"]["dockerfile"]).resolve() == (
            DOCKER / "Dockerfile"
        ).resolve()
        assert "zenoh" in s[name]["depends_on"]
    assert s["semslam-postgres"]["depends_on"]["postgres"]["condition"] == "service_healthy"


def test_ports(compose):
    s = compose["services"]
    assert _ports(s["zenoh"])[7447] == 7447  # robots connect to the router
    assert 8000 in _ports(s["zenoh"])  # router REST plugin (curl .../semslam/v1/stats)
    assert _ports(s["semslam"])[8080] == 8080
    assert _ports(s["semslam-postgres"])[8080] != 8080  # both daemons can run side by side
    cmd = s["zenoh"]["command"]
    assert cmd[cmd.index("--listen") + 1].endswith(":7447")


def test_volumes(compose):
    s = compose["services"]
    named = set(compose["volumes"])
    mounts = dict(v.split(":", 1) for v in s["semslam"]["volumes"])
    assert mounts.get("semslam-data") == "/data" and "semslam-data" in named
    pg = dict(v.split(":", 1) for v in s["postgres"]["volumes"])
    assert pg.get("postgres-data") == "/var/lib/postgresql/data" and "postgres-data" in named


def test_sqlite_daemon_env_is_valid_and_a_zenoh_client(compose, monkeypatch):
    st = _settings_from(compose["services"]["semslam"]["environment"], monkeypatch)
    assert st.zenoh.mode == "client" and st.zenoh.connect == ["tcp/zenoh:7447"] and st.zenoh.listen == []
    assert st.storage.database_url.startswith("sqlite:////data/")  # inside the volume
    assert st.http.host == "0.0.0.0" and st.http.port == 8080


def test_postgres_daemon_env_points_at_the_postgres_service(compose, monkeypatch):
    s = compose["services"]
    st = _settings_from(s["semslam-postgres"]["environment"], monkeypatch)
    url = st.storage.database_url
    assert url.startswith("postgresql+psycopg://") and "@postgres:5432/" in url
    pg = s["postgres"]["environment"]
    assert url.rsplit("/", 1)[1] == pg["POSTGRES_DB"] and f"//{pg['POSTGRES_USER']}:" in url
    assert st.zenoh.mode == "client"
    assert st.daemon.daemon_id != _settings_from(s["semslam"]["environment"], monkeypatch).daemon.daemon_id


def test_healthchecks(compose):
    s = compose["services"]
    for name in ("semslam", "semslam-postgres"):
        test = s[name]["healthcheck"]["test"]
        assert test[0] == "CMD" and "/app/healthcheck.py" in test
    assert "pg_isready" in " ".join(s["postgres"]["healthcheck"]["test"])


def test_dockerfile():
    text = (DOCKER / "Dockerfile").read_text()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    assert re.match(r"FROM python:3\.11-slim\b", lines[0])
    users = [ln.split()[1] for ln in lines if ln.startswith("USER ")]
    assert users and users[-1] not in ("root", "0")
    assert any(ln.startswith("HEALTHCHECK") for ln in lines) and "/app/healthcheck.py" in text
    assert re.search(r"pip install \.", text)
    # every package the project declares is copied into the image, and every COPY source exists
    include = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]["include"]
    copied = [ln.split()[1:-1] for ln in lines if ln.startswith("COPY ")]
    sources = {src for c in copied for src in c}
    for pkg in include:
        assert pkg.rstrip("*") in sources, pkg
    for src in sources:
        assert (REPO / src).exists(), src
    assert 'ENTRYPOINT ["semslam"]' in text and "serve" in text.split("CMD [")[-1]
    # the build context never includes the venv or local databases
    ignore = (DOCKER / "Dockerfile.dockerignore").read_text().split()
    assert ".venv" in ignore and "*.db" in ignore


def _healthcheck(env: dict, timeout: float = 2.0) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if not k.startswith("SEMSLAM_")} | env
    return subprocess.run([sys.executable, str(DOCKER / "healthcheck.py"), "--timeout", str(timeout)],
                          env=full, capture_output=True, text=True, timeout=60, cwd=REPO)


def test_healthcheck_fails_without_a_daemon():
    port = free_port()
    out = _healthcheck({"SEMSLAM_ZENOH__MODE": "client", "SEMSLAM_ZENOH__CONNECT": f'["tcp/127.0.0.1:{port}"]',
                        "SEMSLAM_ZENOH__LISTEN": "[]"})
    assert out.returncode == 1 and "unhealthy" in out.stderr


def test_healthcheck_passes_when_stats_answer():
    """A Zenoh peer listening on loopback answers semslam/v1/stats like a daemon; the check (configured as that
    daemon, peer mode) reaches it on its listen endpoint and exits 0. A second run names another daemon id."""
    import zenoh

    port = free_port()
    conf = zenoh.Config.from_json5(json.dumps({
        "mode": "peer", "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]}, "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }))
    with zenoh.open(conf) as session:
        def answer(q):
            q.reply(q.key_expr, json.dumps({"daemon_id": "d1", "frames_processed": 3}))

        qbl = session.declare_queryable("semslam/v1/stats", answer)
        time.sleep(0.2)
        env = {"SEMSLAM_ZENOH__LISTEN": f'["tcp/0.0.0.0:{port}"]', "SEMSLAM_DAEMON__DAEMON_ID": "d1"}
        ok = _healthcheck(env)
        assert ok.returncode == 0, ok.stderr
        assert "healthy" in ok.stdout and "frames_processed" in ok.stdout
        other = _healthcheck(env | {"SEMSLAM_DAEMON__DAEMON_ID": "d2"})
        assert other.returncode == 1
        qbl.undeclare()


@pytest.mark.slow
def test_healthcheck_against_a_real_daemon(tmp_path):
    """`semslam serve` configured by environment variables only, as in the container; the health check with the
    same environment reports it healthy once it is up, and unhealthy after it stopped."""
    pytest.importorskip("service.mapper", reason="the daemon's mapper is not built yet")
    port = free_port()
    env = {
        "SEMSLAM_ZENOH__LISTEN": f'["tcp/127.0.0.1:{port}"]',  # loopback only (tests)
        "SEMSLAM_STORAGE__DATABASE_URL": f"sqlite:///{tmp_path / 'map.db'}",
        "SEMSLAM_HTTP__ENABLED": "false",
        "SEMSLAM_DAEMON__DAEMON_ID": "health-test",
    }
    full = {k: v for k, v in os.environ.items() if not k.startswith("SEMSLAM_")} | env
    log = open(tmp_path / "serve.log", "wb")  # noqa: SIM115 - closed below
    proc = subprocess.Popen([sys.executable, "-m", "service.cli", "serve"], env=full, stdout=log,
                            stderr=subprocess.STDOUT, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 120
        while (out := _healthcheck(env, timeout=1.0)).returncode != 0:
            assert proc.poll() is None, (tmp_path / "serve.log").read_text()
            assert time.monotonic() < deadline, out.stderr
            time.sleep(0.5)
        assert '"daemon_id": "health-test"' in out.stdout
    finally:
        proc.terminate()
        proc.wait(30)
        log.close()
    assert proc.returncode == 0
    assert _healthcheck(env, timeout=1.0).returncode == 1


@pytest.mark.slow
def test_compose_topology_on_loopback(tmp_path, compose):
    """The compose stack without Docker: a Zenoh router (a Python session in router mode stands in for zenohd),
    `semslam serve` with the compose service's environment (client mode; only the router's host name and the
    database path changed), frames replayed through the router, and the health check passing through it."""
    import zenoh

    pytest.importorskip("service.mapper", reason="the daemon's mapper is not built yet")
    from simulator import generate_tour

    port = free_port()
    router = zenoh.open(zenoh.Config.from_json5(json.dumps({
        "mode": "router", "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]}, "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    })))
    env = {k: str(v).replace("tcp/zenoh:7447", f"tcp/127.0.0.1:{port}")
           for k, v in compose["services"]["semslam"]["environment"].items()}
    env |= {"SEMSLAM_STORAGE__DATABASE_URL": f"sqlite:///{tmp_path / 'map.db'}", "SEMSLAM_HTTP__ENABLED": "false"}
    assert env["SEMSLAM_ZENOH__MODE"] == "client" and env["SEMSLAM_ZENOH__LISTEN"] == "[]"
    full = {k: v for k, v in os.environ.items() if not k.startswith("SEMSLAM_")} | env
    tour = generate_tour(tmp_path / "tour", seed=0, frames=20, size=(96, 72))
    log = open(tmp_path / "serve.log", "wb")  # noqa: SIM115 - closed below
    proc = subprocess.Popen([sys.executable, "-m", "service.cli", "serve"], env=full, stdout=log,
                            stderr=subprocess.STDOUT, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 120
        while (out := _healthcheck(env, timeout=1.0)).returncode != 0:
            assert proc.poll() is None, (tmp_path / "serve.log").read_text()
            assert time.monotonic() < deadline, out.stderr
            time.sleep(0.5)
        rep = subprocess.run([sys.executable, "-m", "service.cli", "replay", str(tour.out_dir / "sequence.txt"),
                              "--robot", "r1", "--fps", "0", "--no-progress", "--connect", f"tcp/127.0.0.1:{port}"],
                             env=full, capture_output=True, text=True, timeout=120)
        assert rep.returncode == 0, rep.stderr
        from service.cmd_demo import query_stats, zenoh_client_config

        deadline = time.monotonic() + 120
        with zenoh.open(zenoh.Config.from_json5(zenoh_client_config([f"tcp/127.0.0.1:{port}"]))) as client:
            while True:
                got = query_stats(client, timeout=2.0, daemon_id=env["SEMSLAM_DAEMON__DAEMON_ID"])
                r1 = got[0].get("robots", {}).get("r1", {}) if got else {}
                # unpaced replay into the default 4-frame queue (drop_oldest): what is not processed is dropped
                if r1.get("received") == 20 and r1["processed"] + r1["dropped"] + r1["rejected"] == 20:
                    assert r1["processed"] >= 4 and r1["rejected"] == 0, r1
                    break
                assert time.monotonic() < deadline, got
                time.sleep(0.5)
    finally:
        proc.terminate()
        proc.wait(30)
        log.close()
        router.close()
    assert proc.returncode == 0
