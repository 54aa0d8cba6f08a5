"""service.daemon in-process with a fake mapper: events, stats queryable, liveliness token, clean shutdown."""

from __future__ import annotations

import json
import time

import cv2
import numpy as np

from service import frame_decoding as fd
from service.config import load_settings
from service.daemon import Daemon
from service.zenoh_session import STATS_KEY, client_settings, events_key, frames_key, open_session
from tests.conftest import free_port
from tests.service._fakes import FakeProcessor

JPEG = cv2.imencode(".jpg", np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8))[1].tobytes()


class FakeStore:
    def count_places(self):
        return 3

    def close(self):
        pass


def test_daemon_events_stats_liveliness_and_shutdown():
    import zenoh

    ep = f"tcp/127.0.0.1:{free_port()}"
    settings = load_settings(zenoh={"listen": [ep]}, http={"enabled": False},
                             daemon={"daemon_id": "test-daemon", "stats_log_interval_s": 0},
                             ingest={"queue_size": 100})
    proc = FakeProcessor()
    d = Daemon(settings, processor=proc, store=FakeStore()).start()
    try:
        with open_session(client_settings(ep)) as robot:
            events = []
            sub = robot.declare_subscriber(events_key("r1"), lambda s: events.append(json.loads(s.payload.to_bytes())))
            alive = [str(r.ok.key_expr) for r in robot.liveliness().get("semslam/v1/alive/**", timeout=2.0) if r.ok]
            assert alive == ["semslam/v1/alive/test-daemon"]
            pub = robot.declare_publisher(frames_key("r1"), encoding=zenoh.Encoding.IMAGE_JPEG,
                                          congestion_control=zenoh.CongestionControl.BLOCK)
            deadline = time.monotonic() + 5
            while not pub.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            for seq in range(5):
                pub.put(JPEG, attachment=fd.pack_attachment(seq, 100.0 + seq))
            pub.put(b"garbage", attachment=fd.pack_attachment(9, 1.0))
            deadline = time.monotonic() + 10
            while len(events) < 6 and time.monotonic() < deadline:
                time.sleep(0.01)
            rejected = [e for e in events if e["type"] == "rejected"]
            events = [e for e in events if e["type"] != "rejected"]
            assert [(e["reason"], e["seq"], e["robot_id"]) for e in rejected] == [("corrupt_image", 9, "r1")]
            assert [e["seq"] for e in events] == [0, 1, 2, 3, 4]
            assert events[0]["type"] == "new_place" and events[1]["type"] == "frame"
            assert events[0]["stamp"] == 100.0 and events[0]["daemon_id"] == "test-daemon"
            replies = list(robot.get(STATS_KEY, timeout=2.0))
            snap = json.loads(replies[0].ok.payload.to_bytes())
            assert snap["processed"] == 5 and snap["rejected"] == {"corrupt_image": 1}
            assert snap["places"] == 3 + 1 and snap["robots"]["r1"]["processed"] == 5
            sub.undeclare()
    finally:
        t0 = time.monotonic()
        d.request_stop()
        assert d.run() == 0
        assert time.monotonic() - t0 < 30  # liveness (no hung stop), not speed


def test_ros2_topics_rmw_zenoh_and_bridge():
    from service import ros2_cdr
    from tests.service._ros2_msgs import CompressedImage, Header, Image, Time

    ep = f"tcp/127.0.0.1:{free_port()}"
    ros2 = [
        {"topic": "/robot1/camera/image_raw"},  # rmw_zenoh, Image, robot id from the topic
        {"topic": "/camera/image_raw/compressed", "message": "compressed", "transport": "bridge",
         "bridge_namespace": "bot2"},
    ]
    settings = load_settings(zenoh={"listen": [ep]}, http={"enabled": False},
                             daemon={"stats_log_interval_s": 0},
                             ingest={"queue_size": 100, "ros2": ros2, "native_frames": False})
    proc = FakeProcessor()
    d = Daemon(settings, processor=proc, store=FakeStore()).start()
    img = np.random.default_rng(3).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    try:
        with open_session(client_settings(ep)) as robot:
            rmw_key = "0/robot1/camera/image_raw/sensor_msgs::msg::dds_::Image_/RIHS01_abc"
            for key in (rmw_key, "bot2/camera/image_raw/compressed"):
                probe = robot.declare_publisher(key)
                deadline = time.monotonic() + 5
                while not probe.matching_status.matching and time.monotonic() < deadline:
                    time.sleep(0.01)
                probe.undeclare()
            for seq in range(3):
                msg = Image(Header(Time(10 + seq, 0), "cam"), 48, 64, "rgb8", 0, 64 * 3, img[:, :, ::-1].tobytes())
                robot.put(rmw_key, msg.serialize(), attachment=ros2_cdr.build_rmw_attachment(100 + seq, 0))
            robot.put(rmw_key, b"\x00\x01\x00\x00\x01", attachment=ros2_cdr.build_rmw_attachment(7, 0))  # broken CDR
            jpeg = cv2.imencode(".jpg", img)[1].tobytes()
            for seq in range(2):
                robot.put("bot2/camera/image_raw/compressed",
                          CompressedImage(Header(Time(20 + seq, 0), "cam"), "jpeg", jpeg).serialize())
            deadline = time.monotonic() + 10
            while len(proc.calls) < 5 and time.monotonic() < deadline:
                time.sleep(0.01)
    finally:
        d.request_stop()
        d.run()
    calls = sorted(proc.calls)
    assert calls == [("bot2", 0, (48, 64, 3)), ("bot2", 1, (48, 64, 3)),
                     ("robot1", 100, (48, 64, 3)), ("robot1", 101, (48, 64, 3)), ("robot1", 102, (48, 64, 3))]
    assert d.stats.snapshot()["rejected"] == {"bad_cdr": 1}


def test_daemon_hosts_the_map_api_over_zenoh_and_http():
    import httpx

    from storage import open_map_store

    ep = f"tcp/127.0.0.1:{free_port()}"
    store = open_map_store("sqlite://")
    with store.write() as w:
        w.add_place("r1", 1.0)
    settings = load_settings(zenoh={"listen": [ep]}, http={"enabled": True, "port": 0},
                             daemon={"stats_log_interval_s": 0})
    d = Daemon(settings, processor=FakeProcessor(), store=store).start()
    try:
        assert d.stats.places_at_start == 1
        with open_session(client_settings(ep)) as s:
            replies = list(s.get("semslam/v1/map/info", timeout=5.0))
            assert replies and replies[0].ok is not None, replies
            info = json.loads(replies[0].ok.payload.to_bytes())
            assert "1" in json.dumps(info)
        r = httpx.get(f"{d.http_url}/api/v1/places", timeout=5.0)
        assert r.status_code == 200, r.text
    finally:
        d.request_stop()
        d.run()
        store.close()
