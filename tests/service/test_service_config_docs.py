"""Settings: zenoh config building, validation messages, the configuration reference covering the sections."""

from __future__ import annotations

import pytest

from service.config import DaemonSettings, IngestSettings, Ros2TopicSettings, ZenohSettings, load_settings
from service.zenoh_session import build_config, client_settings, robot_of_frames_key
from tests.conftest import REPO

DOC = REPO / "docs" / "configuration.md"


def test_default_zenoh_config_listens_on_loopback_only():
    conf = build_config(ZenohSettings())
    assert conf.get_json("mode") == '"peer"'
    assert conf.get_json("listen/endpoints") == '["tcp/127.0.0.1:7447"]'
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert conf.get_json("scouting/gossip/enabled") == "false"


def test_extra_json5_passes_through_and_wins():
    z = ZenohSettings(extra_json5='{scouting: {multicast: {enabled: true}}, transport: {link: {tx: {lease: 5000}}}}')
    conf = build_config(z)
    assert conf.get_json("scouting/multicast/enabled") == "true"
    assert conf.get_json("transport/link/tx/lease") == "5000"
    assert conf.get_json("listen/endpoints") == '["tcp/127.0.0.1:7447"]'


def test_client_side_settings_listen_nowhere():
    conf = build_config(client_settings("tcp/127.0.0.1:9999"))
    assert conf.get_json("listen/endpoints") == "[]"
    assert conf.get_json("connect/endpoints") == '["tcp/127.0.0.1:9999"]'


@pytest.mark.parametrize(
    "section,values,needle",
    [
        ("zenoh", {"mode": "server"}, "zenoh.mode"),
        ("zenoh", {"listen": ["127.0.0.1:7447"]}, "not a Zenoh endpoint"),
        ("zenoh", {"extra_json5": "{oops"}, "extra_json5"),
        ("ingest", {"queue_policy": "block"}, "ingest.queue_policy"),
        ("ingest", {"queue_size": 0}, "ingest.queue_size"),
        ("ingest", {"ros2": [{"topic": "/a/b", "robot_id": "@x"}]}, "robot_id"),
        ("daemon", {"daemon_id": "a/b"}, "daemon_id"),
    ],
)
def test_bad_settings_have_clear_messages(section, values, needle):
    with pytest.raises(ValueError, match="invalid configuration") as ei:
        load_settings(**{section: values})
    assert needle in str(ei.value)


def test_toml_and_environment(tmp_path, monkeypatch):
    cfg = tmp_path / "s.toml"
    cfg.write_text('[ingest]\nqueue_size = 9\n[[ingest.ros2]]\ntopic = "/r7/cam"\n'
                   '[zenoh]\nconnect = ["tcp/1.2.3.4:7447"]\n')
    monkeypatch.setenv("SEMSLAM_INGEST__WORKERS", "3")
    s = load_settings(cfg)
    assert s.ingest.queue_size == 9 and s.ingest.workers == 3 and s.ingest.ros2[0].topic == "/r7/cam"
    assert s.zenoh.connect == ["tcp/1.2.3.4:7447"]
    with pytest.raises(ValueError, match="s.toml"):
        cfg.write_text("[ingest]\nqueue_size = 'many'\n")
        load_settings(cfg)


def test_robot_of_frames_key():
    assert robot_of_frames_key("semslam/v1/robots/r1/frames") == "r1"
    assert robot_of_frames_key("semslam/v1/robots/@r1/frames") is None
    assert robot_of_frames_key("semslam/v1/robots/r1/events") is None


def test_readme_documents_every_service_setting():
    text = DOC.read_text()
    for model in (ZenohSettings, IngestSettings, DaemonSettings, Ros2TopicSettings):
        for name in model.model_fields:
            assert f"`{name}`" in text, f"{model.__name__}.{name} missing from {DOC.name}"
    for section in ("core", "revisit", "storage", "zenoh", "http", "ingest", "daemon"):
        assert f"### `[{section}]`" in text
