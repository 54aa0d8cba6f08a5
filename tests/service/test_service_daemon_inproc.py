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
            while len(events) < 5 and time.monotonic() < deadline:
                time.sleep(0.01)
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
        assert time.monotonic() - t0 < 5
