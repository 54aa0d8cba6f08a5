"""Fuzz: 10,000 malformed payloads mixed with valid frames into a real daemon; it stays up, counts every bad one
under its reason and processes every valid one."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

pytest.importorskip("service.mapper", reason="service.mapper (the revisit layer) not built yet")

import zenoh  # noqa: E402

from service import frame_decoding as fd  # noqa: E402
from service import ros2_cdr  # noqa: E402
from service.zenoh_session import client_settings, frames_key, open_session  # noqa: E402
from tests.service._daemon import DaemonProcess  # noqa: E402
from tests.service._ros2_msgs import Header, Image, Time  # noqa: E402
from tests.service._sequence import frames  # noqa: E402

pytestmark = pytest.mark.timeout(240)

N_BAD = 10_000
N_VALID = 40
RMW_KEY = "0/fuzzbot/camera/image_raw/sensor_msgs::msg::dds_::Image_/RIHS01_fuzz"
TOML = """
[ingest]
queue_size = 50000
receive_buffer = 50000
max_payload_bytes = 1048576

[[ingest.ros2]]
topic = "/fuzzbot/camera/image_raw"
"""


def _malformed(rng, jpeg: bytes, cdr: bytes):
    """(key kind, payload, encoding, attachment, expected reason) for one malformed frame."""
    att = fd.pack_attachment(0, time.time())
    k = int(rng.integers(0, 9))
    if k == 8 and rng.random() > 0.1:  # keep the 1 MB payloads to ~1 %
        k = 0
    if k == 0:  # random bytes as JPEG
        return "native", rng.bytes(int(rng.integers(1, 4000))), "image/jpeg", att, "corrupt_image"
    if k == 1:  # truncated JPEG
        return "native", jpeg[: int(rng.integers(1, len(jpeg) - 2))], "image/jpeg", att, "corrupt_image"
    if k == 2:  # random bytes as PNG
        return "native", rng.bytes(int(rng.integers(1, 4000))), "image/png", att, "corrupt_image"
    if k == 3:  # raw of the wrong size
        w, h = int(rng.integers(1, 64)), int(rng.integers(1, 64))
        n = w * h * 3 + int(rng.choice([-1, 1])) * int(rng.integers(1, 50))
        raw_att = fd.pack_attachment(0, time.time(), w, h, fd.PixelFormat.BGR8)
        return "native", rng.bytes(max(n, 1)) if n > 0 else b"\x00", fd.ENCODING_RAW, raw_att, "raw_size_mismatch"
    if k == 4:  # broken CDR (truncated or random after a valid header)
        if rng.random() < 0.5:
            payload = cdr[: int(rng.integers(1, len(cdr) - 1))]
        else:
            payload = b"\x00\x01\x00\x00" + rng.bytes(int(rng.integers(0, 300)))
        return "ros2", payload, "application/cdr", ros2_cdr.build_rmw_attachment(1, 0), "bad_cdr"
    if k == 5:  # empty
        return "native", b"", "image/jpeg", att, "empty_payload"
    if k == 6:  # a native attachment that is none (the attachment itself is optional)
        bad = rng.bytes(int(rng.integers(0, 70)))
        if len(bad) in (32, 64):
            bad = bad[:31]
        return "native", jpeg, "image/jpeg", bad, "bad_attachment"
    if k == 7:  # unknown encoding
        return "native", jpeg, "text/plain", att, "unknown_encoding"
    return "native", b"\xff\xd8\xff" + bytes(1_100_000), "image/jpeg", att, "payload_too_large"


def test_fuzz_10000_malformed_frames(tmp_path):
    url = f"sqlite:///{tmp_path / 'fuzz.db'}"
    rng = np.random.default_rng(1234)
    valid = [cv2.imencode(".jpg", f)[1].tobytes() for f in frames("aaaabbbbcc")]
    cdr_img = np.zeros((8, 8, 3), np.uint8)
    cdr = Image(Header(Time(1, 0), "cam"), 8, 8, "bgr8", 0, 24, cdr_img.tobytes()).serialize()
    d = DaemonProcess(tmp_path, url, toml=TOML).start()
    expected: dict[str, int] = {}
    try:
        with open_session(client_settings(d.endpoint)) as s:
            d.wait_ready(s)
            enc = {"image/jpeg": zenoh.Encoding.IMAGE_JPEG, "image/png": zenoh.Encoding.IMAGE_PNG,
                   fd.ENCODING_RAW: zenoh.Encoding.APPLICATION_OCTET_STREAM, "text/plain": zenoh.Encoding.TEXT_PLAIN,
                   "application/cdr": zenoh.Encoding.APPLICATION_CDR}
            pubs = {
                "native": s.declare_publisher(frames_key("fuzz"), congestion_control=zenoh.CongestionControl.BLOCK),
                "ros2": s.declare_publisher(RMW_KEY, congestion_control=zenoh.CongestionControl.BLOCK),
            }
            for p in pubs.values():
                deadline = time.monotonic() + 10
                while not p.matching_status.matching and time.monotonic() < deadline:
                    time.sleep(0.02)
            every = N_BAD // N_VALID
            n_valid = 0
            for i in range(N_BAD):
                if i % every == 0 and n_valid < N_VALID:
                    pubs["native"].put(valid[n_valid % len(valid)], encoding=zenoh.Encoding.IMAGE_JPEG,
                                       attachment=fd.pack_attachment(n_valid, time.time()))
                    n_valid += 1
                kind, payload, encoding, att, reason = _malformed(rng, valid[0], cdr)
                pubs[kind].put(payload, encoding=enc[encoding], attachment=att)
                expected[reason] = expected.get(reason, 0) + 1
            snap = d.wait_processed(s, N_BAD + N_VALID, timeout=120)
            assert d.proc.poll() is None, "daemon died"
        assert snap["received"] == N_BAD + N_VALID
        assert snap["rejected"] == expected
        assert snap["processed"] == N_VALID and snap["failed"] == 0 and snap["dropped_total"] == 0
        code, _ = d.stop()
        assert code == 0
    finally:
        d.kill()
    from storage import open_map_store

    store = open_map_store(url, create=False)
    try:  # only the valid frames reached the map: one robot, no frame of the all-bad ROS robot
        assert [r.robot_id for r in store.list_robots()] == ["fuzz"]
        assert store.stats()["frames"] <= N_VALID
    finally:
        store.close()
