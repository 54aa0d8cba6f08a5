"""service.stats: counters, percentiles (numpy as the oracle), rates; the rate-limited rejection log."""

from __future__ import annotations

import logging
import time

import numpy as np

from service.ingest import RateLimitedLog
from service.stats import LatencyWindow, Stats


def test_latency_window_percentiles_match_numpy_over_the_last_samples():
    w = LatencyWindow(size=100)
    values = np.random.default_rng(0).exponential(20.0, 250)
    for v in values:
        w.add(float(v))
    last = values[-100:]
    s = w.summary()
    assert s["count"] == 250
    assert s["p50"] == round(float(np.percentile(last, 50)), 3)
    assert s["p99"] == round(float(np.percentile(last, 99)), 3)
    assert s["max"] == round(float(last.max()), 3)
    assert LatencyWindow().summary()["p50"] is None


def _equation(snap):
    assert snap["received"] == snap["processed"] + snap["rejected_total"] + snap["dropped_total"] + snap["queued"]
    for b in (*snap["robots"].values(), snap["unknown_robots"]):
        assert b["received"] == b["processed"] + b["rejected"] + b["dropped"] + b["queued"]


def test_accounting_buckets_and_admission():
    s = Stats("d1", places_at_start=5)
    b = s.bucket_of("r1")
    assert b is s.unknown  # no slot before a valid frame
    s.on_received(b)
    s.on_received(s.bucket_of("junk"))
    s.on_rejected("corrupt_image", s.unknown)
    r1 = s.admit("r1", b, max_robots=1)
    assert r1 is s.robots["r1"] and s.bucket_of("r1") is r1
    assert s.admit("r2", s.unknown, max_robots=1) is None  # slots full
    for _ in range(4):
        s.on_received(r1)
    s.on_dropped(r1, "queue_full", 2)
    s.on_processed(r1, 0, 10.0, 12.0, True, False)
    s.on_processed(r1, 5, 11.0, 13.0, False, True)
    snap = s.snapshot()
    _equation(snap)
    assert snap["received"] == 6 and snap["processed"] == 2 and snap["dropped"] == {"queue_full": 2}
    assert snap["queued"] == 1 and snap["robots"]["r1"]["queued"] == 1 and snap["unknown_robots"]["received"] == 1
    assert snap["places"] == 6 and snap["revisits"] == 1 and list(snap["robots"]) == ["r1"]


def test_missing_counts_only_numbers_never_received():
    s = Stats()
    r = s.admit("r1", s.unknown, 8) or s.robots["r1"]
    for seq in (0, 1, 2, 5, 6):  # 3, 4 never arrived
        s.on_sequence(r, seq)
    assert s.snapshot()["missing"] == 2
    s.on_sequence(r, None)  # a frame received whose number is unknown (dropped in the receive buffer)
    s.on_sequence(r, 9)  # 7, 8 skipped, one of them was that frame
    assert s.snapshot()["missing"] == 3
    s.on_sequence(r, 3)  # a jump back: publisher restart, counting from here
    s.on_sequence(r, 2**63 - 1)  # a jump beyond MAX_SEQ_JUMP: restart too, no huge count
    s.on_sequence(r, 2**63)
    snap = s.snapshot()
    assert snap["missing"] == 3 and snap["seq_restarts"] == 2 and snap["robots"]["r1"]["missing"] == 3


def test_idle_robots_are_freed_but_not_with_frames_queued():
    s = Stats()
    s.on_received(s.unknown)
    a = s.admit("a", s.unknown, 8)
    s.on_processed(a, 0, 1.0, 1.0, False, False)
    s.on_received(s.unknown)
    b = s.admit("b", s.unknown, 8)  # b has a frame in flight
    now = time.monotonic() + 601
    assert s.expire_idle(600, now=now) == ["a"]
    assert list(s.robots) == ["b"] and s.snapshot()["robots_expired"] == 1
    s.on_processed(b, 0, 1.0, 1.0, False, False)
    assert s.expire_idle(600, now=now) == ["b"]
    s.on_received(s.unknown)
    assert a is not s.admit("a", s.unknown, 8)  # a new slot when it comes back


def test_rate_limited_log(caplog):
    log = RateLimitedLog(60.0, logging.getLogger("t"))
    with caplog.at_level(logging.WARNING, logger="t"):
        for i in range(50):
            log.warning("corrupt_image", f"frame {i}")
        log.warning("empty_payload", "frame x")
    assert [r.getMessage() for r in caplog.records] == ["frame 0", "frame x"]
    log.interval_s = 0.0
    with caplog.at_level(logging.WARNING, logger="t"):
        log.warning("corrupt_image", "frame 50")
    assert caplog.records[-1].getMessage() == "frame 50 (+49 more like it since the last report)"


def test_places_is_the_maps_count_beside_this_daemons_own():
    """Several daemons on one map (issue 11): the mapper's view gives the map's counts; own / catch_up beside."""
    s = Stats("d2", places_at_start=3)
    assert s.snapshot()["places"] == 3 and "map" not in s.snapshot()
    view = {"map": {"places": 40, "frames": 222, "edges": 50, "rev": 300},
            "own": {"owner": "d2", "places": 5, "keyframes": 111},
            "catch_up": {"keyframes_added": 111, "lag_ms": {"count": 111, "p50": 60.0, "p99": 208.0}}}
    s.map_view = lambda: view
    snap = s.snapshot()
    assert snap["places"] == 40 and snap["map"]["frames"] == 222 and snap["own"]["owner"] == "d2"
    assert snap["catch_up"]["lag_ms"]["p99"] == 208.0
    s.map_view = lambda: 1 / 0  # a failing view never fails a stats answer
    assert s.snapshot()["places"] == 3
