"""service.stats: counters, percentiles (numpy as the oracle), rates; the rate-limited rejection log."""

from __future__ import annotations

import logging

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


def test_accounting_and_sequence_gaps():
    s = Stats("d1", places_at_start=5)
    for seq in (0, 1, 2, 5, 6, 3):  # 3, 4 missing; then a jump back (robot restart) is not counted
        s.on_received("r1")
        s.on_sequence("r1", seq)
    s.on_received(None)
    s.on_rejected("bad_robot_id")
    s.on_dropped("r1", "queue_full", 2)
    s.on_processed("r1", 0, 10.0, 12.0, True, False)
    s.on_processed("r1", 5, 11.0, 13.0, False, True)
    snap = s.snapshot()
    assert snap["received"] == 7 and snap["processed"] == 2 and snap["dropped"] == {"queue_full": 2}
    assert snap["rejected"] == {"bad_robot_id": 1} and snap["missing"] == 2
    assert snap["places"] == 6 and snap["revisits"] == 1
    r1 = snap["robots"]["r1"]
    assert r1["received"] == 6 and r1["missing"] == 2 and r1["last_seq"] == 5 and r1["rate_in_hz"] > 0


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
