"""A lookup flood against a running daemon (in process, fake mapper with a slow lookup): every query gets exactly
one reply (a result or 503 busy, counted), the flooding session stays connected, and frames published meanwhile
(from another session and from the flooding one) all arrive and are processed. At shutdown every waiting query is
answered 503 unavailable."""

from __future__ import annotations

import json
import threading
import time

import cv2
import numpy as np
import zenoh

from service import frame_decoding as fd
from service.config import load_settings
from service.daemon import Daemon
from service.zenoh_session import STATS_KEY, client_settings, frames_key, open_session
from storage import open_map_store
from tests.api.hostile import rss_mb
from tests.conftest import free_port
from tests.service._fakes import FakeProcessor

JPEG = cv2.imencode(".jpg", np.random.default_rng(1).integers(0, 255, (48, 64, 3), dtype=np.uint8))[1].tobytes()
FLOOD = 800


class SlowLookup(FakeProcessor):
    """A frame processor whose loop-closure lookup takes ``lookup_s`` (the real one: 75-150 ms)."""

    def __init__(self, lookup_s: float) -> None:
        super().__init__()
        self.lookup_s = lookup_s
        self.lookups = 0

    def lookup(self, image=None, frame_id=None, k=5):
        time.sleep(self.lookup_s)
        with self._lock:
            self.lookups += 1
        return []


def _daemon(lookup_s: float, **api):
    ep = f"tcp/127.0.0.1:{free_port()}"
    store = open_map_store("sqlite://")
    with store.write() as w:
        w.add_place("r0", 1.0)
    settings = load_settings(zenoh={"listen": [ep]}, http={"enabled": False},
                             daemon={"daemon_id": "flooded", "stats_log_interval_s": 0, "query_workers": 2},
                             ingest={"queue_size": 100}, api={"lookup_workers": 2, **api})
    proc = SlowLookup(lookup_s)
    return ep, store, proc, Daemon(settings, processor=proc, store=store).start()


def _publisher(session, robot: str):
    pub = session.declare_publisher(frames_key(robot), encoding=zenoh.Encoding.IMAGE_JPEG,
                                    congestion_control=zenoh.CongestionControl.BLOCK)
    deadline = time.monotonic() + 10
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)
    return pub


def _classify(replies: list) -> dict[str, int]:
    """Every query: exactly one reply, a result or a typed error body."""
    out: dict[str, int] = {}
    for rs in replies:
        assert len(rs) == 1, f"{len(rs)} replies"
        r = rs[0]
        if r.ok is not None:
            key = "ok"
            json.loads(r.ok.payload.to_bytes())
        else:
            body = json.loads(r.err.payload.to_bytes())  # a timeout would be the plain text "Timeout"
            assert set(body) == {"api_version", "status", "error", "message"}
            key = f"{body['status']} {body['error']}"
        out[key] = out.get(key, 0) + 1
    return out


def _stats(session) -> dict:
    for r in session.get(STATS_KEY, timeout=5.0):
        if r.ok:
            return json.loads(r.ok.payload.to_bytes())
    raise AssertionError("no stats reply")


def test_lookup_flood_is_answered_busy_and_frames_keep_flowing():
    ep, store, proc, d = _daemon(0.1, max_pending_lookups=4)
    before = rss_mb()
    try:
        with open_session(client_settings(ep)) as flood, open_session(client_settings(ep)) as robot:
            pubs = {"r1": _publisher(robot, "r1"), "r2": _publisher(flood, "r2")}  # r2: the flooding session

            def frames() -> None:
                for seq in range(30):
                    for pub in pubs.values():
                        pub.put(JPEG, attachment=fd.pack_attachment(seq, 100.0 + seq))
                    time.sleep(0.01)

            sender = threading.Thread(target=frames)
            handlers = [flood.get("semslam/v1/loop/lookup?k=3", payload=JPEG, timeout=30.0) for _ in range(100)]
            sender.start()
            handlers += [flood.get("semslam/v1/loop/lookup?k=3", payload=JPEG, timeout=30.0)
                         for _ in range(FLOOD - 100)]
            sender.join(30)
            kinds = _classify([list(h) for h in handlers])
            assert set(kinds) <= {"ok", "503 busy"}, kinds
            assert sum(kinds.values()) == FLOOD and kinds.get("503 busy", 0) > 0 and kinds["ok"] >= 4, kinds
            assert proc.lookups == kinds["ok"]
            # the flooding session is still connected and served; every frame arrived and was processed
            info = [r for r in flood.get("semslam/v1/map/info", timeout=5.0)]
            assert info and info[0].ok is not None
            deadline = time.monotonic() + 20
            while len(proc.calls) < 60 and time.monotonic() < deadline:
                time.sleep(0.05)
            snap = _stats(robot)
            assert snap["processed"] == 60 and snap["dropped_total"] == 0, snap
            assert sorted(s for r, s, _ in proc.calls if r == "r1") == list(range(30))
            assert sorted(s for r, s, _ in proc.calls if r == "r2") == list(range(30))
            api = snap["api"]
            assert api["refused"]["busy"] == kinds["503 busy"] == api["admission"]["busy"]["lookup"]
            assert api["admission"]["pending"]["lookup"] == 0
            assert json.loads(info[0].ok.payload.to_bytes())["errors"]["busy"] == kinds["503 busy"]
        assert rss_mb() - before < 200
    finally:
        d.request_stop()
        d.run()
        store.close()


def test_shutdown_answers_every_waiting_query():
    ep, store, proc, d = _daemon(0.2, max_pending_lookups=40)
    stopped = False
    try:
        with open_session(client_settings(ep)) as client:
            handlers = [client.get("semslam/v1/loop/lookup", payload=JPEG, timeout=30.0) for _ in range(60)]
            deadline = time.monotonic() + 10
            while proc.lookups == 0 and time.monotonic() < deadline:
                time.sleep(0.01)
            d.request_stop()
            d.run()
            stopped = True
            kinds = _classify([list(h) for h in handlers])
            assert set(kinds) <= {"ok", "503 busy", "503 unavailable"}, kinds
            assert kinds.get("503 unavailable", 0) > 0 and sum(kinds.values()) == 60, kinds
    finally:
        if not stopped:
            d.request_stop()
            d.run()
        store.close()


def test_stats_flood_is_answered_and_frames_keep_flowing():
    """Thousands of stats queries at once: each gets exactly one reply, snapshots are reused (the stats
    queryable's channel never fills, so the session's network thread never blocks), every frame is processed."""
    ep, store, proc, d = _daemon(0.0)
    n = 3000
    try:
        with open_session(client_settings(ep)) as flood, open_session(client_settings(ep)) as robot:
            pub = _publisher(robot, "r1")

            def frames() -> None:
                for seq in range(40):
                    pub.put(JPEG, attachment=fd.pack_attachment(seq, 100.0 + seq))
                    time.sleep(0.005)

            sender = threading.Thread(target=frames)
            sender.start()
            handlers = [flood.get(STATS_KEY, timeout=30.0) for _ in range(n)]
            sender.join(30)
            replies = [list(h) for h in handlers]
            assert all(len(rs) == 1 and rs[0].ok is not None for rs in replies)
            deadline = time.monotonic() + 20
            while len(proc.calls) < 40 and time.monotonic() < deadline:
                time.sleep(0.05)
            snap = _stats(robot)
            assert snap["processed"] == 40 and snap["dropped_total"] == 0, snap
            counts = snap["stats_queries"]
            print(f"\n{n} stats queries: {counts}")
            assert counts["answered"] >= n and counts["snapshots"] < counts["answered"], counts
    finally:
        d.request_stop()
        d.run()
        store.close()
