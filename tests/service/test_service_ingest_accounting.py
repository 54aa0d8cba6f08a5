"""Exact accounting over Zenoh: every sample is counted before any buffer can drop it, and
received == processed + rejected + dropped + queued at every snapshot; robot slots; publishers as they are."""

from __future__ import annotations

import json
import threading
import time

import cv2
import numpy as np

from service import frame_decoding as fd
from service.config import load_settings
from service.daemon import Daemon
from service.zenoh_session import STATS_KEY, client_settings, events_key, frames_key, open_session
from tests.conftest import free_port
from tests.service._fakes import FakeProcessor, FakeStore

IMG = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
JPEG = cv2.imencode(".jpg", IMG)[1].tobytes()
PNG = cv2.imencode(".png", IMG)[1].tobytes()


def _daemon(ep: str, proc, **ingest):
    settings = load_settings(zenoh={"listen": [ep]}, http={"enabled": False},
                             daemon={"daemon_id": "acct", "stats_log_interval_s": 0}, ingest=ingest)
    return Daemon(settings, processor=proc, store=FakeStore()).start()


def _stats(session) -> dict:
    for r in session.get(STATS_KEY, timeout=2.0):
        if r.ok:
            return json.loads(r.ok.payload.to_bytes())
    raise AssertionError("no stats reply")


def _check(snap: dict) -> None:
    assert snap["received"] == snap["processed"] + snap["rejected_total"] + snap["dropped_total"] + snap["queued"]
    for name, b in (*snap["robots"].items(), ("unknown", snap["unknown_robots"])):
        assert b["received"] == b["processed"] + b["rejected"] + b["dropped"] + b["queued"], (name, b)
        assert b["queued"] >= 0, (name, b)


def _wait_matching(session, key: str) -> None:
    probe = session.declare_publisher(key)
    deadline = time.monotonic() + 5
    while not probe.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)
    probe.undeclare()


def test_flood_of_valid_and_garbage_robots_is_counted_exactly():
    import zenoh

    ep = f"tcp/127.0.0.1:{free_port()}"
    proc = FakeProcessor(delay_s=0.002)
    d = _daemon(ep, proc, queue_size=4, receive_buffer=16, workers=2, max_robots=4)
    snaps: list[dict] = []
    done = threading.Event()
    n_valid, n_junk_ids = 300, 300
    try:
        with open_session(client_settings(ep)) as robot, open_session(client_settings(ep)) as observer:
            _wait_matching(robot, frames_key("probe"))

            def watch():  # snapshots over the Zenoh stats queryable while the flood runs
                while not done.is_set():
                    snaps.append(_stats(observer))

            watcher = threading.Thread(target=watch)
            watcher.start()
            pubs = {r: robot.declare_publisher(frames_key(r), congestion_control=zenoh.CongestionControl.BLOCK)
                    for r in ("r1", "r2")}
            sent_junk = 0
            for i in range(n_valid):
                pubs["r1"].put(JPEG, attachment=fd.pack_attachment(i, 1.0 + i))  # native attachment
                pubs["r2"].put(PNG)  # plain put: no encoding, no attachment
                robot.put(frames_key(f"junk{i % n_junk_ids}"), b"\x00garbage" * 8,
                          congestion_control=zenoh.CongestionControl.BLOCK)
                robot.put(frames_key("r1"), b"not an image", encoding=zenoh.Encoding.IMAGE_JPEG,
                          congestion_control=zenoh.CongestionControl.BLOCK)
                sent_junk += 2
            total = 2 * n_valid + sent_junk

            def settle():
                deadline = time.monotonic() + 60
                while time.monotonic() < deadline:
                    snap = _stats(observer)
                    if snap["received"] >= total and snap["queued"] == 0:
                        return
                    time.sleep(0.05)

            settle()
            # a robot that shows up after the garbage flood still gets a slot
            late = robot.declare_publisher(frames_key("late"), congestion_control=zenoh.CongestionControl.BLOCK)
            for _ in range(3):
                late.put(JPEG, encoding=zenoh.Encoding.IMAGE_JPEG)
            total += 3
            settle()
            done.set()
            watcher.join(10)
            final = _stats(observer)
    finally:
        done.set()
        d.request_stop()
        d.run()
    print(f"\n{len(snaps)} snapshots during the flood; final: received {final['received']} processed "
          f"{final['processed']} rejected {final['rejected']} dropped {final['dropped']} queued {final['queued']}")
    assert len(snaps) > 3
    for snap in snaps:
        _check(snap)
    _check(final)
    assert final["received"] == total, final
    assert final["queued"] == 0
    # garbage: all rejected (never processed), none of the junk ids took a robot slot
    assert final["rejected_total"] + final["dropped_total"] >= sent_junk
    assert set(final["robots"]) == {"r1", "r2", "late"}
    assert final["unknown_robots"]["processed"] == 0
    r1, r2 = final["robots"]["r1"], final["robots"]["r2"]
    # a robot's samples before its first valid frame got it a slot count in the unknown bucket
    assert sum(r["received"] for r in final["robots"].values()) + final["unknown_robots"]["received"] == total
    assert r1["received"] <= 2 * n_valid and r2["received"] <= n_valid and r2["rejected"] == 0
    assert r1["processed"] + r2["processed"] + 3 == final["processed"]
    assert final["robots"]["late"]["processed"] == 3
    assert final["processed"] == len(proc.calls)
    assert set(final["dropped"]) <= {"receive_buffer", "queue_full", "memory_budget"}
    # r1's rejected frames had no sequence number; the valid ones are 0..n-1: nothing missing but drops upstream
    assert final["robots"]["r1"]["missing"] <= final["robots"]["r1"]["dropped"]
    assert [s for r, s, _ in proc.calls if r == "late"] == [0, 1, 2]


def test_plain_zenoh_puts_reach_the_map_and_rejections_are_published():
    import zenoh

    ep = f"tcp/127.0.0.1:{free_port()}"
    proc = FakeProcessor()
    d = _daemon(ep, proc, queue_size=100, reject_event_interval_s=60.0)
    events = []
    try:
        with open_session(client_settings(ep)) as robot:
            sub = robot.declare_subscriber(events_key("r1"), lambda s: events.append(json.loads(s.payload.to_bytes())))
            _wait_matching(robot, frames_key("r1"))
            t0 = time.time()
            robot.put(frames_key("r1"), JPEG)  # what a new user tries first
            robot.put(frames_key("r1"), JPEG, encoding=zenoh.Encoding.IMAGE_JPEG)
            robot.put(frames_key("r1"), PNG, encoding=zenoh.Encoding.APPLICATION_OCTET_STREAM)
            for _ in range(20):
                robot.put(frames_key("r1"), b"\x01\x02\x03 definitely not an image")
            deadline = time.monotonic() + 10
            while (len(proc.calls) < 3 or not any(e["type"] == "rejected" for e in events)) \
                    and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(0.2)
            snap = _stats(robot)
            sub.undeclare()
    finally:
        d.request_stop()
        d.run()
    assert [(r, s) for r, s, _ in proc.calls] == [("r1", 0), ("r1", 1), ("r1", 2)]
    frames = [e for e in events if e["type"] != "rejected"]
    assert all(t0 - 1 <= e["stamp"] <= time.time() + 1 for e in frames)  # the receive time as the stamp
    rejected = [e for e in events if e["type"] == "rejected"]
    assert len(rejected) == 1  # rate-limited: one event for 20 rejections within the interval
    assert rejected[0]["reason"] == "unknown_encoding" and "signature" in rejected[0]["detail"]
    assert snap["rejected"] == {"unknown_encoding": 20} and snap["processed"] == 3
    _check(snap)


def test_idle_robot_slots_are_freed():
    ep = f"tcp/127.0.0.1:{free_port()}"
    proc = FakeProcessor()
    d = _daemon(ep, proc, robot_idle_s=0.3, max_robots=1)
    try:
        with open_session(client_settings(ep)) as robot:
            _wait_matching(robot, frames_key("a"))
            robot.put(frames_key("a"), JPEG)
            deadline = time.monotonic() + 10
            while "a" not in _stats(robot)["robots"] and time.monotonic() < deadline:
                time.sleep(0.02)
            robot.put(frames_key("b"), JPEG)  # one slot only: refused while a holds it
            while _stats(robot)["rejected"].get("too_many_robots", 0) < 1 and time.monotonic() < deadline:
                time.sleep(0.02)
            while _stats(robot)["robots"] and time.monotonic() < deadline:  # a goes silent: its slot is freed
                time.sleep(0.05)
            robot.put(frames_key("b"), JPEG)
            while "b" not in _stats(robot)["robots"] and time.monotonic() < deadline:
                time.sleep(0.02)
            snap = _stats(robot)
    finally:
        d.request_stop()
        d.run()
    assert list(snap["robots"]) == ["b"] and snap["robots_expired"] == 1
    assert snap["rejected"] == {"too_many_robots": 1} and snap["processed"] == 2
    assert [r for r, _, _ in proc.calls] == ["a", "b"]


def test_robots_without_sequence_numbers_continue_their_stored_numbering(tmp_path):
    from service.daemon import Daemon
    from storage import FrameRecord, open_map_store

    store = open_map_store(f"sqlite:///{tmp_path / 'm.db'}")
    with store.write() as w:  # a previous run stored r1's frames up to seq 41
        pid = w.add_place("r1", 1.0)
        w.add_frame(FrameRecord(robot_id="r1", seq=41, stamp=1.0, place_id=pid))
    ep = f"tcp/127.0.0.1:{free_port()}"
    settings = load_settings(zenoh={"listen": [ep]}, http={"enabled": False}, daemon={"stats_log_interval_s": 0})
    proc = FakeProcessor()
    d = Daemon(settings, processor=proc, store=store).start()
    try:
        with open_session(client_settings(ep)) as robot:
            _wait_matching(robot, frames_key("r1"))
            for r in ("r1", "r1", "new"):
                robot.put(frames_key(r), JPEG)
            deadline = time.monotonic() + 10
            while len(proc.calls) < 3 and time.monotonic() < deadline:
                time.sleep(0.01)
    finally:
        d.request_stop()
        d.run()
        store.close()
    assert sorted((r, s) for r, s, _ in proc.calls) == [("new", 0), ("r1", 42), ("r1", 43)]
