"""service.ingest: bounded per-robot queues with a counted drop policy, in-order workers, Zenoh receive path."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from service import frame_decoding as fd
from service.config import IngestSettings, Ros2TopicSettings, ZenohSettings
from service.ingest import FrameQueues, Receiver, ros2_subscription
from service.stats import Stats
from service.zenoh_session import client_settings, frames_key, open_session
from tests.conftest import free_port
from tests.service._fakes import FakeProcessor

IMG = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
JPEG = cv2.imencode(".jpg", IMG)[1].tobytes()


def _frame(robot, seq):
    return fd.check_native(robot, JPEG, "image/jpeg", fd.pack_attachment(seq, float(seq)), fd.Limits())


def _queues(proc, **kw):
    s = IngestSettings(**kw)
    stats = Stats()
    return FrameQueues(proc, s, stats), stats


def test_in_order_per_robot_and_robots_in_parallel():
    proc = FakeProcessor(delay_s=0.002)
    q, stats = _queues(proc, queue_size=100, workers=3)
    q.start()
    for seq in range(30):
        for r in ("a", "b", "c"):
            q.offer(_frame(r, seq))
    assert q.wait_idle(20)
    q.stop()
    for r in ("a", "b", "c"):
        assert [s for rid, s, _ in proc.calls if rid == r] == list(range(30))
    assert not proc.overlap
    snap = stats.snapshot()
    assert snap["processed"] == 90 and snap["dropped_total"] == 0


def test_drop_oldest_keeps_the_newest_and_counts():
    proc = FakeProcessor()
    proc.gate.clear()
    q, stats = _queues(proc, queue_size=4, workers=1)
    q.start()
    q.offer(_frame("a", 0))
    deadline = time.monotonic() + 5
    while not proc.active.get("a") and time.monotonic() < deadline:
        time.sleep(0.005)
    for seq in range(1, 11):
        q.offer(_frame("a", seq))
    proc.gate.set()
    assert q.wait_idle(10)
    q.stop()
    assert [s for _, s, _ in proc.calls] == [0, 7, 8, 9, 10]
    assert stats.snapshot()["dropped"] == {"queue_full": 6}


def test_drop_newest_keeps_the_queue():
    proc = FakeProcessor()
    proc.gate.clear()
    q, stats = _queues(proc, queue_size=2, workers=1, queue_policy="drop_newest")
    q.start()
    q.offer(_frame("a", 0))
    while not proc.active.get("a"):
        time.sleep(0.005)
    for seq in range(1, 6):
        q.offer(_frame("a", seq))
    proc.gate.set()
    assert q.wait_idle(10)
    q.stop()
    assert [s for _, s, _ in proc.calls] == [0, 1, 2]
    assert stats.snapshot()["dropped"] == {"queue_full": 3}


def test_a_slow_robot_does_not_hold_up_another():
    """While one robot's frame is held in processing, another robot's frame goes through a free worker: an
    ordering check (the slow frame is still in hand when the fast one is done), not a timing one."""
    import threading

    class SlowRobot(FakeProcessor):
        def __init__(self) -> None:
            super().__init__()
            self.slow_in_hand = threading.Event()
            self.release_slow = threading.Event()

        def process_frame(self, robot_id, image, seq, stamp, source=None):
            if robot_id == "slow":
                self.slow_in_hand.set()
                self.release_slow.wait(10)
            return super().process_frame(robot_id, image, seq, stamp, source)

    proc = SlowRobot()
    q, stats = _queues(proc, queue_size=8, workers=2)
    q.start()
    try:
        q.offer(_frame("slow", 0))
        assert proc.slow_in_hand.wait(10)
        q.offer(_frame("fast", 0))
        deadline = time.monotonic() + 10
        while not proc.calls and time.monotonic() < deadline:
            time.sleep(0.005)
        assert [r for r, _, _ in proc.calls] == ["fast"]  # done while the slow robot's frame is still in hand
        assert not proc.release_slow.is_set()
    finally:
        proc.release_slow.set()
    q.wait_idle(5)
    q.stop()


def test_stop_finishes_the_frame_in_hand_and_counts_the_rest():
    proc = FakeProcessor(delay_s=0.2)
    q, stats = _queues(proc, queue_size=50, workers=1)
    q.start()
    for seq in range(10):
        q.offer(_frame("a", seq))
    time.sleep(0.05)
    assert q.stop(timeout=3)
    assert [s for _, s, _ in proc.calls] == [0]
    snap = stats.snapshot()
    assert snap["processed"] == 1 and snap["dropped"] == {"shutdown": 9}
    assert not q.offer(_frame("a", 99))


def test_processing_failure_is_counted_and_the_worker_goes_on():
    class Boom(FakeProcessor):
        def process_frame(self, robot_id, image, seq, stamp, source=None):
            if seq == 1:
                raise RuntimeError("mapper exploded")
            return super().process_frame(robot_id, image, seq, stamp, source)

    proc = Boom()
    q, stats = _queues(proc, queue_size=10, workers=1)
    q.start()
    for seq in range(3):
        q.offer(_frame("a", seq))
    assert q.wait_idle(5)
    q.stop()
    assert [s for _, s, _ in proc.calls] == [0, 2]
    assert stats.snapshot()["failed"] == 1


def test_ros2_keys():
    s = ros2_subscription(Ros2TopicSettings(topic="/robot1/camera/image_raw"))
    assert s.key == "0/robot1/camera/image_raw/sensor_msgs::msg::dds_::Image_/*" and s.robot_id == "robot1"
    s = ros2_subscription(Ros2TopicSettings(topic="/cam/compressed", message="compressed", domain_id=3, robot_id="r9"))
    assert s.key == "3/cam/compressed/sensor_msgs::msg::dds_::CompressedImage_/*" and s.robot_id == "r9"
    s = ros2_subscription(Ros2TopicSettings(topic="/camera/image_raw", transport="bridge", bridge_namespace="bot1"))
    assert s.key == "bot1/camera/image_raw"
    assert s.robot_id == "bot1"  # the bridge namespace is the default robot id
    s = ros2_subscription(Ros2TopicSettings(topic="/x", transport="bridge", key="*/camera/image_raw"))
    assert s.robot_id is None and s.robot_chunk == 0


def test_ros2_fleet_placeholder():
    s = ros2_subscription(Ros2TopicSettings(topic="/fleet/{robot}/camera/image_raw"))
    assert s.key == "0/fleet/*/camera/image_raw/sensor_msgs::msg::dds_::Image_/*" and s.robot_id is None
    assert s.robot_of("0/fleet/robot7/camera/image_raw/sensor_msgs::msg::dds_::Image_/RIHS01_x") == "robot7"
    s = ros2_subscription(Ros2TopicSettings(topic="/{robot}/image/compressed", message="compressed",
                                            transport="bridge", bridge_namespace="site/a"))
    assert s.key == "site/a/*/image/compressed" and s.robot_of("site/a/bot3/image/compressed") == "bot3"
    assert s.robot_of("site/a/@x/image/compressed") is None
    for bad in ("/fleet/{robot}/{robot}/image", "/fleet/x{robot}/image", "/fleet/{rob}/image"):
        with pytest.raises(ValueError):
            Ros2TopicSettings(topic=bad)


def test_receiver_over_zenoh_counts_every_frame():
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    proc = FakeProcessor()
    settings = IngestSettings(queue_size=1000)
    stats = Stats()
    q = FrameQueues(proc, settings, stats)
    import zenoh

    with open_session(ZenohSettings(listen=[ep])) as daemon, open_session(client_settings(ep)) as robot:
        rx = Receiver(daemon, q, settings, stats)
        rx.start()
        q.start()
        pub = robot.declare_publisher(frames_key("r1"), encoding=zenoh.Encoding.IMAGE_JPEG,
                                      congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + 5
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        for seq in range(20):
            pub.put(JPEG, attachment=fd.pack_attachment(seq, time.time()))
            pub.put(JPEG[:100], attachment=fd.pack_attachment(seq, time.time()))  # truncated
        robot.put(frames_key("r1"), b"", attachment=fd.pack_attachment(0, 0.0))  # empty
        robot.put(frames_key("r1"), JPEG, encoding=zenoh.Encoding.TEXT_PLAIN, attachment=fd.pack_attachment(0, 0.0))
        deadline = time.monotonic() + 10
        while stats.snapshot()["received"] < 42 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert q.wait_idle(10)
        rx.stop()
        q.stop()
    snap = stats.snapshot()
    assert snap["received"] == 42
    assert snap["processed"] == 20
    assert snap["rejected"] == {"corrupt_image": 20, "empty_payload": 1, "unknown_encoding": 1}
    assert [s for _, s, _ in proc.calls] == list(range(20))


def test_memory_budget_over_all_queues():
    proc = FakeProcessor()
    proc.gate.clear()
    frame_bytes = _frame("a", 0).nbytes
    q, stats = _queues(proc, queue_size=100, workers=1, max_queued_bytes=max(1024, 3 * frame_bytes))
    q.start()
    q.offer(_frame("a", 0))
    while not proc.active.get("a"):
        time.sleep(0.005)
    for seq in range(1, 4):
        q.offer(_frame("a", seq))
    q.offer(_frame("b", 0))  # no room and b has nothing queued: the new frame is dropped
    for seq in range(4, 6):
        q.offer(_frame("a", seq))  # a makes room from its own queue
    proc.gate.set()
    assert q.wait_idle(10)
    q.stop()
    assert [(r, s) for r, s, _ in proc.calls] == [("a", 0), ("a", 3), ("a", 4), ("a", 5)]
    assert stats.snapshot()["dropped"] == {"memory_budget": 3}
