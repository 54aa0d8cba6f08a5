"""service.assignment: which daemon maps which robot (all / list / rendezvous over the live daemons' liveliness
tokens), the not_assigned accounting, the hand-over between in-process daemons on one Zenoh router, and the
at-most-once write check of the real mapper on one map shared by two mappers."""

from __future__ import annotations

import json
import time
from collections import Counter

import cv2
import numpy as np
import pytest

from service import frame_decoding as fd
from service.assignment import Assignment, DuplicateFrameError, rendezvous_owner
from service.config import Settings, load_settings
from service.stats import Stats
from tests.conftest import free_port
from tests.service._fakes import FakeProcessor, FakeStore

ROBOTS = [f"r{i}" for i in range(8)]


def test_rendezvous_is_deterministic_balanced_and_moves_only_the_leavers_robots():
    daemons = ["d-a", "d-b", "d-c"]
    robots = [f"robot-{i}" for i in range(600)]
    owners = {r: rendezvous_owner(r, daemons) for r in robots}
    assert owners == {r: rendezvous_owner(r, list(reversed(daemons))) for r in robots}  # order-free
    share = Counter(owners.values())
    assert set(share) == set(daemons) and min(share.values()) > 120, share  # ~200 each
    after = {r: rendezvous_owner(r, ["d-a", "d-c"]) for r in robots}  # d-b leaves
    assert all(after[r] == owners[r] for r in robots if owners[r] != "d-b")
    assert {after[r] for r in robots if owners[r] == "d-b"} == {"d-a", "d-c"}
    assert rendezvous_owner("r1", []) is None


def test_modes_all_list_and_rendezvous_membership():
    assert Assignment("me").owns("anything")
    lst = Assignment("me", "list", ["r1", "fleet-*"])
    assert lst.owns("r1") and lst.owns("fleet-7") and not lst.owns("r2")
    assert lst.snapshot() == {"mode": "list", "robots": ["r1", "fleet-*"]}
    a = Assignment("d-a", "rendezvous", peers="d-*")
    assert all(a.owns(r) for r in ROBOTS)  # alone: every robot
    assert a.on_alive("d-b", True) and not a.on_alive("d-b", True)  # a change once
    assert not a.on_alive("other-map-daemon", True)  # not a peer: ignored
    assert not a.on_alive("d-a", False)  # never removes itself
    mine = {r for r in ROBOTS if a.owns(r)}
    assert mine == {r for r in ROBOTS if rendezvous_owner(r, ["d-a", "d-b"]) == "d-a"}
    assert mine and mine != set(ROBOTS)
    assert a.snapshot()["daemons"] == ["d-a", "d-b"] and a.snapshot()["changes"] == 1
    assert not any(a.take_resume(r) for r in ROBOTS)  # nothing was handed away and back yet
    a.on_alive("d-b", False)
    assert all(a.owns(r) for r in ROBOTS)
    a.on_alive("d-b", True)
    gone = {r for r in ROBOTS if not a.owns(r)}  # handed to d-b again ...
    a.on_alive("d-b", False)
    assert all(a.owns(r) for r in ROBOTS)  # ... and back: those resume from the map, once
    assert {r for r in ROBOTS if a.take_resume(r)} == gone and not any(a.take_resume(r) for r in ROBOTS)
    with pytest.raises(ValueError):
        Assignment("me", "hash")


def test_settings_default_keeps_one_daemon_and_daemon_id_host_template(monkeypatch):
    import socket

    d = Settings().daemon
    assert (d.assignment, d.robots, d.peers) == ("all", [], "*")
    monkeypatch.setattr(socket, "gethostname", lambda: "box 7")
    got = load_settings(daemon={"daemon_id": "pg-{host}", "assignment": "rendezvous", "peers": "pg-*"}).daemon
    assert got.daemon_id == "pg-box-7" and got.assignment == "rendezvous"
    with pytest.raises(ValueError):
        load_settings(daemon={"assignment": "hash"})


def test_not_assigned_accounting():
    st = Stats("d")
    b = st.bucket_of("r1")
    for _ in range(3):
        st.on_received(b)
        st.on_not_assigned(b)
    slot = st.admit("r2", st.bucket_of("r2"), 8) if (st.on_received(st.bucket_of("r2")) or True) else None
    st.on_processed(slot, 0, 1.0, 1.0, True, False)
    s = st.snapshot()
    assert s["received"] == 4 and s["not_assigned"] == 3 and s["queued"] == 0
    assert s["received"] == s["processed"] + s["rejected_total"] + s["dropped_total"] + s["not_assigned"] + \
        s["queued"]
    assert s["unknown_robots"] == {"received": 3, "processed": 0, "rejected": 0, "dropped": 0, "not_assigned": 3,
                                   "queued": 0}


# --- two daemons in process on one Zenoh router, fake mapper ----------------------------------------------------


class ResumingProcessor(FakeProcessor):
    def __init__(self) -> None:
        super().__init__()
        self.resumed: list[str] = []

    def resume_robot(self, robot_id: str) -> None:
        self.resumed.append(robot_id)


JPEG = cv2.imencode(".jpg", np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8))[1].tobytes()


def _daemon(ep: str, did: str, proc):
    from service.daemon import Daemon

    s = load_settings(zenoh={"mode": "client", "connect": [ep], "listen": []}, http={"enabled": False},
                      daemon={"daemon_id": did, "stats_log_interval_s": 0, "assignment": "rendezvous",
                              "peers": "d-*"}, ingest={"queue_size": 100})
    return Daemon(s, processor=proc, store=FakeStore()).start()


def _until(cond, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


def _balanced(snap: dict) -> bool:
    return snap["received"] == snap["processed"] + snap["rejected_total"] + snap["dropped_total"] + \
        snap["not_assigned"] + snap["queued"]


def test_two_daemons_split_the_robots_and_hand_over_when_one_leaves():
    import zenoh

    from service.zenoh_session import frames_key

    ep = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(zenoh.Config.from_json5(json.dumps(
        {"mode": "router", "listen": {"endpoints": [ep]}, "scouting": {"multicast": {"enabled": False}}})))
    pa, pb = ResumingProcessor(), ResumingProcessor()
    a = b = a2 = None
    try:
        a, b = _daemon(ep, "d-a", pa), _daemon(ep, "d-b", pb)
        _until(lambda: a.assignment.live() == b.assignment.live() == ["d-a", "d-b"])
        robot = zenoh.open(zenoh.Config.from_json5(json.dumps({"mode": "client", "connect": {"endpoints": [ep]}})))
        pubs = {r: robot.declare_publisher(frames_key(r), congestion_control=zenoh.CongestionControl.BLOCK)
                for r in ROBOTS}
        _until(lambda: all(p.matching_status.matching for p in pubs.values()))
        seq = 0

        def burst(n=3):
            nonlocal seq
            for _ in range(n):
                for r in ROBOTS:
                    pubs[r].put(JPEG, attachment=fd.pack_attachment(seq, 1000.0 + seq))
                seq += 1

        def done(d, proc, n):
            return lambda: d.stats.snapshot()["received"] == n and d.queues.wait_idle(0.01)

        burst()
        owner = {r: rendezvous_owner(r, ["d-a", "d-b"]) for r in ROBOTS}
        _until(done(a, pa, 24))
        _until(done(b, pb, 24))
        assert {c[0] for c in pa.calls} == {r for r in ROBOTS if owner[r] == "d-a"}
        assert {c[0] for c in pb.calls} == {r for r in ROBOTS if owner[r] == "d-b"}
        assert len(pa.calls) + len(pb.calls) == 24  # each frame mapped once, by one daemon
        for d in (a, b):
            s = d.stats.snapshot()
            assert _balanced(s) and s["not_assigned"] == 24 - s["processed"], s
        a.request_stop()
        a.run()  # shutdown: the token goes first, b takes a's robots
        a = None
        _until(lambda: b.assignment.live() == ["d-b"])
        burst()
        _until(done(b, pb, 48))
        assert Counter(c[0] for c in pb.calls[-24:]) == dict.fromkeys(ROBOTS, 3)
        assert pb.resumed == []  # a's robots are new to b: its mapper reads their state from the map anyway
        a2 = _daemon(ep, "d-a", ResumingProcessor())  # a back: its robots go back to it ...
        _until(lambda: b.assignment.live() == ["d-a", "d-b"])
        burst()
        _until(done(b, pb, 72))
        a2.request_stop()
        a2.run()
        a2 = None
        _until(lambda: b.assignment.live() == ["d-b"])
        burst()  # ... and to b again when it leaves: b reloads their state from the map first
        _until(done(b, pb, 96))
        assert sorted(pb.resumed) == sorted(r for r in ROBOTS if owner[r] == "d-a")
        s = b.stats.snapshot()
        n_b = sum(o == "d-b" for o in owner.values())
        assert _balanced(s) and s["processed"] == 6 * n_b + 48 and s["not_assigned"] == 96 - s["processed"]
        robot.close()
    finally:
        for d in (a, b, a2):
            if d is not None:
                d.request_stop()
                d.run()
        router.close()


def test_list_mode_maps_only_its_robots():
    import zenoh

    from service.daemon import Daemon
    from service.zenoh_session import client_settings, frames_key, open_session

    ep = f"tcp/127.0.0.1:{free_port()}"
    s = load_settings(zenoh={"listen": [ep]}, http={"enabled": False}, ingest={"queue_size": 100},
                      daemon={"daemon_id": "d-list", "stats_log_interval_s": 0, "assignment": "list",
                              "robots": ["fleet-a-*"]})
    proc = FakeProcessor()
    d = Daemon(s, processor=proc, store=FakeStore()).start()
    try:
        with open_session(client_settings(ep)) as robot:
            pubs = {r: robot.declare_publisher(frames_key(r), congestion_control=zenoh.CongestionControl.BLOCK)
                    for r in ("fleet-a-1", "fleet-b-1")}
            _until(lambda: all(p.matching_status.matching for p in pubs.values()))
            for seq in range(3):
                for p in pubs.values():
                    p.put(JPEG, attachment=fd.pack_attachment(seq, 50.0 + seq))
            _until(lambda: d.stats.snapshot()["received"] == 6 and d.queues.wait_idle(0.01))
        snap = d.stats.snapshot()
        assert {c[0] for c in proc.calls} == {"fleet-a-1"} and snap["not_assigned"] == 3 and _balanced(snap)
        assert "fleet-b-1" not in snap["robots"] and snap["unknown_robots"]["not_assigned"] == 3  # no slot taken
    finally:
        d.request_stop()
        d.run()


# --- at most once per frame: two real mappers on one map --------------------------------------------------------


def test_a_frame_written_by_another_mapper_is_refused(tmp_path):
    pytest.importorskip("service.mapper", reason="the daemon's mapper is not built yet")
    from service.mapper import Mapper
    from storage import open_map_store
    from tests.service._sequence import layout_a

    url = f"sqlite:///{tmp_path / 'map.db'}"
    images = [layout_a(i) for i in range(4)]
    s1, s2 = open_map_store(url), open_map_store(url)
    try:
        m1, m2 = Mapper(s1, Settings()), Mapper(s2, Settings())
        for seq, img in enumerate(images[:3]):
            last = m1.process_frame("r1", img, seq, 10.0 + seq)
        with pytest.raises(DuplicateFrameError):  # the hand-over overlap: the other daemon wrote seq 2 already
            m2.process_frame("r1", images[2], 2, 12.0)
        out = m2.process_frame("r1", images[3], 3, 13.0)  # the next frame is the new owner's ...
        assert (out.place_id, out.new_place) == (last.place_id, False)  # ... resumed at the robot's stored place
        m1.process_frame("r1", images[0], 0, 20.0)  # a publisher restart (seq again, new stamp): a new frame
        m1.process_frame("r1", images[0], 0, 20.0)  # the same daemon's session: as before (no check)
        m2.close()  # a clean stop ends m2's session: its frames may be sent again (a replay after a restart)
        m3 = Mapper(s2, Settings())
        m3.process_frame("r1", images[3], 3, 13.0)
        with pytest.raises(DuplicateFrameError):  # m1's session is open (running, or killed)
            m3.process_frame("r1", images[2], 2, 12.0)
        import sqlite3

        with sqlite3.connect(tmp_path / "map.db") as db:
            pairs = Counter(db.execute("SELECT seq, stamp FROM frame WHERE robot_id = 'r1'").fetchall())
        assert pairs == {(0, 10.0): 1, (1, 11.0): 1, (2, 12.0): 1, (3, 13.0): 2, (0, 20.0): 2}
    finally:
        s1.close()
        s2.close()
