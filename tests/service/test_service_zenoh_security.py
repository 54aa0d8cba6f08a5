"""Zenoh transport security on a running daemon (in process, fake mapper): a TLS listener with mutual TLS
(throw-away CA from ``cryptography``), user-password authentication and access control built from
``[zenoh.access]``. Clients without a valid certificate / password are refused; granted clients do exactly what
their group allows (a denied put is dropped, a denied query gets no reply)."""

from __future__ import annotations

import json
import time

import cv2
import numpy as np
import pytest
import zenoh

from service import frame_decoding as fd
from service.config import ZenohSettings, load_settings
from service.daemon import Daemon
from service.zenoh_session import STATS_KEY, client_settings, frames_key, open_session
from storage import open_map_store
from tests._pki import CertificateAuthority
from tests.conftest import free_port
from tests.service._fakes import FakeProcessor

JPEG = cv2.imencode(".jpg", np.random.default_rng(2).integers(0, 255, (48, 64, 3), dtype=np.uint8))[1].tobytes()
TOKEN = "op-token"
DENIED_TIMEOUT = 1.0


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    ca = CertificateAuthority(d / "ca")
    rogue = CertificateAuthority(d / "rogue", name="rogue-ca")
    return {"ca": ca.path, "daemon": ca.issue("localhost"), "robot1": ca.issue("robot1"),
            "operator": ca.issue("operator"), "rogue": rogue.issue("robot1"), "rogue_ca": rogue.path}


def _start(zenoh_settings: dict):
    store = open_map_store("sqlite://")
    with store.write() as w:
        w.add_place("r0", 1.0)
    settings = load_settings(zenoh=zenoh_settings, http={"enabled": False, "api_token": TOKEN},
                             daemon={"daemon_id": "secure", "stats_log_interval_s": 0}, ingest={"queue_size": 100})
    proc = FakeProcessor()
    return store, proc, Daemon(settings, processor=proc, store=store).start()


def _stop(store, d) -> None:
    d.request_stop()
    d.run()
    store.close()


def _client(endpoint: str, **zenoh_fields) -> zenoh.Session:
    return open_session(client_settings(endpoint, ZenohSettings(**zenoh_fields)))


def _answers(session, selector: str, timeout: float = 5.0, **kw) -> list:
    return [r for r in session.get(selector, timeout=timeout, **kw)]


def _wait_connected(session, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if list(session.info.peers_zid()):
            return True
        time.sleep(0.05)
    return False


def _put_frames(session, robot: str, n: int) -> None:
    pub = session.declare_publisher(frames_key(robot), encoding=zenoh.Encoding.IMAGE_JPEG,
                                    congestion_control=zenoh.CongestionControl.BLOCK)
    deadline = time.monotonic() + 3
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)
    for seq in range(n):
        pub.put(JPEG, attachment=fd.pack_attachment(seq, 10.0 + seq))
    pub.undeclare()


def test_mutual_tls_listener_refuses_clients_without_a_valid_certificate(pki):
    port = free_port()
    ep = f"tls/localhost:{port}"
    cert, key = pki["daemon"]
    store, proc, d = _start({
        "listen": [ep],
        "tls": {"root_ca_certificate": pki["ca"], "listen_certificate": cert, "listen_private_key": key,
                "enable_mtls": True},
        "access": {"enabled": True, "groups": [
            {"name": "robots", "cert_common_names": ["robot1"], "publish_frames": ["robot1"]},
            {"name": "operators", "cert_common_names": ["operator"], "read_map": True, "mutate_map": True}]}})
    try:
        def tls(who: str, ca: str = pki["ca"]) -> dict:
            c, k = pki[who]
            return {"root_ca_certificate": ca, "connect_certificate": c, "connect_private_key": k,
                    "enable_mtls": True}

        # refused: no certificate, a certificate of another CA, plain TCP on the TLS port
        for fields, endpoint in (({"tls": {"root_ca_certificate": pki["ca"]}}, ep),
                                 ({"tls": tls("rogue")}, ep),
                                 ({}, f"tcp/localhost:{port}")):
            with _client(endpoint, **fields) as s:
                assert not _wait_connected(s, 1.0), fields
                assert _answers(s, STATS_KEY, timeout=DENIED_TIMEOUT) == []
        # the robot's certificate: its own frames go in, another robot's are dropped, no map queries
        with _client(ep, tls=tls("robot1")) as robot:
            assert _wait_connected(robot)
            stats = _answers(robot, STATS_KEY)
            assert stats and stats[0].ok is not None
            _put_frames(robot, "robot1", 3)
            _put_frames(robot, "robot2", 2)
            assert _answers(robot, "semslam/v1/map/info", timeout=DENIED_TIMEOUT) == []
            deadline = time.monotonic() + 10
            while len(proc.calls) < 3 and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.3)
            assert sorted((r, s) for r, s, _ in proc.calls) == [("robot1", 0), ("robot1", 1), ("robot1", 2)]
        # the operator's certificate: map reads and, with the api token, mutations
        with _client(ep, tls=tls("operator")) as op:
            assert _wait_connected(op)
            info = _answers(op, "semslam/v1/map/info")
            assert info and json.loads(info[0].ok.payload.to_bytes())["places"] >= 1
            r = _answers(op, "semslam/v1/map/places/1/label", payload=b'{"label": "dock"}',
                         attachment=f"Bearer {TOKEN}".encode())
            assert r and r[0].ok is not None and json.loads(r[0].ok.payload.to_bytes())["label"] == "dock"
    finally:
        _stop(store, d)


def test_user_password_authentication_and_access_groups(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("robot1:r-pass\noperator:o-pass\nviewer:v-pass\n")
    ep = f"tcp/127.0.0.1:{free_port()}"
    store, proc, d = _start({
        "listen": [ep], "auth": {"dictionary_file": str(users)},
        "access": {"enabled": True, "groups": [
            {"name": "robots", "usernames": ["robot1"], "publish_frames": ["robot1"]},
            {"name": "operators", "usernames": ["operator"], "read_map": True, "mutate_map": True},
            {"name": "viewers", "usernames": ["viewer"], "read_map": True}]}})
    label = "semslam/v1/map/places/1/label"
    bearer = f"Bearer {TOKEN}".encode()
    try:
        for auth in ({}, {"user": "robot1", "password": "wrong"}):
            with _client(ep, auth=auth) as s:
                assert not _wait_connected(s, 1.0), auth
        with _client(ep, auth={"user": "viewer", "password": "v-pass"}) as viewer:
            assert _wait_connected(viewer)
            places = _answers(viewer, "semslam/v1/map/places")
            assert places and places[0].ok is not None
            assert _answers(viewer, label, timeout=DENIED_TIMEOUT, payload=b'{"label": "x"}', attachment=bearer) == []
            _put_frames(viewer, "robot1", 1)
        with _client(ep, auth={"user": "operator", "password": "o-pass"}) as op:
            assert _wait_connected(op)
            r = _answers(op, label, payload=b'{"label": "lab"}', attachment=bearer)
            assert r and r[0].ok is not None
        with _client(ep, auth={"user": "robot1", "password": "r-pass"}) as robot:
            assert _wait_connected(robot)
            _put_frames(robot, "robot1", 2)
            assert _answers(robot, label, timeout=DENIED_TIMEOUT, payload=b'{"label": "y"}', attachment=bearer) == []
            deadline = time.monotonic() + 10
            while len(proc.calls) < 2 and time.monotonic() < deadline:
                time.sleep(0.05)
        time.sleep(0.3)
        assert sorted((r, s) for r, s, _ in proc.calls) == [("robot1", 0), ("robot1", 1)]  # not the viewer's
        assert store.get_place(1).label == "lab"
    finally:
        _stop(store, d)


def test_settings_refuse_a_tls_listener_without_certificate(pki):
    with pytest.raises(ValueError, match="needs zenoh.tls.listen_certificate"):
        load_settings(zenoh={"listen": ["tls/0.0.0.0:7447"]})
    with pytest.raises(ValueError, match="no such file"):
        load_settings(zenoh={"tls": {"root_ca_certificate": "/nonexistent/ca.pem"}})
    with pytest.raises(ValueError, match="give cert_common_names, usernames or interfaces"):
        load_settings(zenoh={"access": {"enabled": True, "groups": [{"name": "all", "read_map": True}]}})


def test_http_api_over_tls_and_mutual_tls(pki, tmp_path):
    """[http] tls_certificate / tls_private_key serve HTTPS (uvicorn's ssl options); tls_client_ca requires a
    client certificate signed by that CA."""
    import ssl

    import httpx

    from api.http_transport import HttpServer
    from api.query import MapQueries

    store = open_map_store("sqlite://")
    cert, key = pki["daemon"]
    try:
        for client_ca in (None, pki["ca"]):
            s = load_settings(http={"port": 0, "host": "127.0.0.1", "tls_certificate": cert, "tls_private_key": key,
                                    "tls_client_ca": client_ca})
            srv = HttpServer(MapQueries(store, None, s), s).start()
            try:
                assert srv.url.startswith("https://127.0.0.1:")
                with pytest.raises(httpx.HTTPError):  # plain HTTP on the TLS port
                    httpx.get(srv.url.replace("https", "http") + "/api/v1/info", timeout=5)
                with pytest.raises(httpx.ConnectError):  # a client that does not trust the CA
                    httpx.get(f"{srv.url}/api/v1/info", timeout=5, verify=ssl.create_default_context())
                ctx = ssl.create_default_context(cafile=pki["ca"])
                if client_ca:
                    with pytest.raises(httpx.HTTPError):  # no client certificate
                        httpx.get(f"{srv.url}/api/v1/info", timeout=5, verify=ctx).raise_for_status()
                    ctx = ssl.create_default_context(cafile=pki["ca"])
                    ctx.load_cert_chain(*pki["operator"])
                r = httpx.get(f"{srv.url}/api/v1/info", timeout=5, verify=ctx)
                assert r.status_code == 200 and r.json()["api_version"] == "v1"
            finally:
                srv.stop()
    finally:
        store.close()


def _doc_tomls() -> list[str]:
    """The ```toml blocks of the security section of the query-API docs page."""
    import re

    from tests.conftest import REPO

    text = (REPO / "docs" / "query-api.md").read_text()
    section = text[text.index("## Who may talk to the daemon"):]
    return re.findall(r"```toml\n(.*?)```", section, flags=re.S)[:2]


def test_the_documented_example_works(pki, tmp_path):
    """The daemon and robot TOML of the docs, with the throw-away certificates and a free loopback port."""
    daemon_toml, robot_toml = _doc_tomls()
    port = free_port()
    files = {"ca.pem": pki["ca"], "daemon.pem": pki["daemon"][0], "daemon.key.pem": pki["daemon"][1],
             "robot1.pem": pki["robot1"][0], "robot1.key.pem": pki["robot1"][1]}
    for name, path in files.items():
        daemon_toml = daemon_toml.replace(f"/etc/semslam/{name}", path)
        robot_toml = robot_toml.replace(f"/etc/semslam/{name}", path)
    daemon_toml = daemon_toml.replace("tls/0.0.0.0:7447", f"tls/localhost:{port}")
    robot_toml = robot_toml.replace("tls/daemon.example:7447", f"tls/localhost:{port}")
    (tmp_path / "daemon.toml").write_text(daemon_toml + '\n[http]\nenabled = false\n[daemon]\n'
                                          'stats_log_interval_s = 0\n')
    (tmp_path / "robot.toml").write_text(robot_toml)
    settings = load_settings(tmp_path / "daemon.toml")
    store = open_map_store("sqlite://")
    proc = FakeProcessor()
    d = Daemon(settings, processor=proc, store=store).start()
    try:
        robot = load_settings(tmp_path / "robot.toml").zenoh
        with open_session(robot.model_copy(update={"listen": []})) as s:
            assert _wait_connected(s)
            _put_frames(s, "robot1", 2)
            deadline = time.monotonic() + 10
            while len(proc.calls) < 2 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert [(r, q) for r, q, _ in proc.calls] == [("robot1", 0), ("robot1", 1)]
    finally:
        _stop(store, d)
