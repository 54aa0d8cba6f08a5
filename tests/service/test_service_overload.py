"""Overload: a robot publishes faster than the daemon can process for 20 s. Memory stays bounded, drops are counted,
and the stats queryable keeps answering every query; SIGTERM under load still exits 0 (no hang).

Latency figures are printed, not asserted (the machine is shared; speed targets live in benchmarks/bench_ingest.py):
the bounds below only catch a stalled session (a query unanswered for seconds) or a hung shutdown."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("service.mapper", reason="service.mapper (the revisit layer) not built yet")

from service.zenoh_session import client_settings, open_session  # noqa: E402
from tests.conftest import REPO  # noqa: E402
from tests.service._daemon import DaemonProcess  # noqa: E402
from tests.service._sequence import write_sequence  # noqa: E402

pytestmark = pytest.mark.timeout(240)
DURATION_S = 20.0


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def test_overload_bounded_memory_counted_drops_fast_stats(tmp_path):
    listing = write_sequence(tmp_path / "frames", "aaaabbbbcccc")
    d = DaemonProcess(tmp_path, f"sqlite:///{tmp_path / 'overload.db'}").start()
    robot = None
    try:
        with open_session(client_settings(d.endpoint)) as s:
            d.wait_ready(s)
            env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
            robot = subprocess.Popen(
                [sys.executable, "-m", "service.cli", "replay", str(listing), "--robot", "flood", "--fps", "0",
                 "--loop", "--connect", d.endpoint, "--no-progress"],
                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            # wait until the flood reaches the daemon
            deadline = time.monotonic() + 30
            while (d.stats(s) or {}).get("received", 0) < 20 and time.monotonic() < deadline:
                time.sleep(0.1)
            latencies, rss = [], []
            t_end = time.monotonic() + DURATION_S
            next_rss = 0.0
            while time.monotonic() < t_end:
                t0 = time.perf_counter()
                snap = d.stats(s, timeout=2.0)
                latencies.append((time.perf_counter() - t0) * 1e3 if snap is not None else float("inf"))
                if time.monotonic() >= next_rss:
                    rss.append(_rss_mb(d.proc.pid))
                    next_rss = time.monotonic() + 1.0
                time.sleep(0.05)
            final = d.stats(s)
            code, seconds = d.stop()
    finally:
        if robot is not None:
            robot.terminate()
            robot.wait(10)
        d.kill()
    lat = np.array(latencies)
    print(f"\nstats query latency over {len(lat)} queries: p50 {np.percentile(lat, 50):.2f} ms, "
          f"p90 {np.percentile(lat, 90):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms, max {lat.max():.2f} ms; "
          f">50 ms: {(lat > 50).sum()}")
    print(f"daemon RSS MB (1/s): {[round(x) for x in rss]}")
    print(f"received {final['received']} processed {final['processed']} dropped {final['dropped']} "
          f"rejected {final['rejected']}; SIGTERM -> exit {code} in {seconds:.2f} s")
    assert np.isfinite(lat).all(), "a stats query went unanswered"
    assert lat.max() < 2500.0, "a stats query waited for seconds: the session stalled under the flood"
    assert final["dropped"].get("queue_full", 0) > 0
    assert final["received"] > final["processed"] > 0
    assert final["rejected_total"] == 0
    assert max(rss) - rss[len(rss) // 4] < 200.0, rss  # no growth with the backlog: queues are bounded
    assert code == 0, f"exit {code}"
    assert seconds < 30, f"shutdown took {seconds:.1f} s (hung?)"
