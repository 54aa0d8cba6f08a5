"""A lookup flood against a real daemon (real mapper, SQLite): do frames from a robot keep flowing?

    .venv/bin/python benchmarks/bench_query_flood.py                 # 800 lookups, 2 x 40 frames at 2 Hz
    .venv/bin/python benchmarks/bench_query_flood.py --hz 8 --flood 2000

The daemon runs in this process (``service.daemon.Daemon`` with its real ``Mapper``). A robot session publishes a
simulated tour at 2 Hz and times the daemon's events. Phase 1: frames alone (the yardstick). Phase 2: the same
rate while another session sends ``--flood`` loop-closure lookups at once (a 640x480 JPEG each). Prints, per
phase, the frames processed, the event latency (receive -> event, from the event) p50 / p99 / max and the largest
gap between two events at the robot; for the flood, how many lookups were answered with a result / 503 busy /
anything else, and the resident memory before / after. The ratio flood / alone of the p99 latency and the gap
is the figure: with non-blocking Zenoh handlers it stays near 1 (the mapper's lock is shared, so lookups that
are admitted do cost frame time).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh  # noqa: E402

from service import frame_decoding as fd  # noqa: E402
from service.config import load_settings  # noqa: E402
from service.daemon import Daemon  # noqa: E402
from service.zenoh_session import client_settings, events_key, frames_key, open_session  # noqa: E402
from simulator.writer import iter_frames  # noqa: E402
from tests.conftest import free_port  # noqa: E402


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) / 1024 for line in f if line.startswith("VmRSS:"))


def phase(pub, frames, events: list, start_seq: int, hz: float, flood_fn=None) -> dict:
    events.clear()
    t_flood = None
    result: dict = {}
    if flood_fn is not None:
        t_flood = threading.Thread(target=lambda: result.update(flood_fn()))
    period = 1.0 / hz
    t0 = time.monotonic()
    for i, jpeg in enumerate(frames):
        if i == 5 and t_flood is not None:
            t_flood.start()
        pub.put(jpeg, attachment=fd.pack_attachment(start_seq + i, time.time()))
        time.sleep(max(0.0, t0 + (i + 1) * period - time.monotonic()))
    if t_flood is not None:
        t_flood.join(120)
    seqs = range(start_seq, start_seq + len(frames))
    deadline = time.monotonic() + 60
    while sum(e[2] in seqs for e in events) < len(frames) and time.monotonic() < deadline:
        time.sleep(0.05)
    mine = [e for e in events if e[2] in seqs]
    lat = np.array([e[1] for e in mine]) if mine else np.zeros(1)
    arrivals = np.array([e[0] for e in mine])
    gap = float(np.diff(arrivals).max() * 1000) if len(arrivals) > 1 else float("nan")
    return {"processed": len(mine), "p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
            "max": float(lat.max()), "gap": gap, **result}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flood", type=int, default=800)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--hz", type=float, default=2.0, help="low enough for the mapper to keep up on a busy machine")
    args = ap.parse_args()
    warm = 20
    tour = [cv2.imencode(".jpg", img)[1].tobytes()
            for _, img, _, _ in iter_frames(3, frames=2 * args.frames + warm)]
    with tempfile.TemporaryDirectory() as tmp:
        ep = f"tcp/127.0.0.1:{free_port()}"
        settings = load_settings(storage={"database_url": f"sqlite:///{tmp}/map.db"}, zenoh={"listen": [ep]},
                                 http={"enabled": False}, daemon={"daemon_id": "bench", "stats_log_interval_s": 0},
                                 ingest={"queue_size": 100})
        d = Daemon(settings).start()
        try:
            with open_session(client_settings(ep)) as robot, open_session(client_settings(ep)) as client:
                events: list[tuple[float, float, int]] = []

                def on_event(sample) -> None:
                    e = json.loads(sample.payload.to_bytes())
                    events.append((time.monotonic(), e["latency_ms"]["receive_to_event"], e["seq"]))

                robot.declare_subscriber(events_key("r1"), on_event)
                pub = robot.declare_publisher(frames_key("r1"), encoding=zenoh.Encoding.IMAGE_JPEG,
                                              congestion_control=zenoh.CongestionControl.BLOCK)
                while not pub.matching_status.matching:
                    time.sleep(0.01)
                phase(pub, tour[-warm:], events, 10_000, args.hz)  # warm-up: first frames build the model
                alone = phase(pub, tour[: args.frames], events, 0, args.hz)

                def flood() -> dict:
                    t0 = time.monotonic()
                    hs = [client.get("semslam/v1/loop/lookup?k=3", payload=tour[0], timeout=60.0)
                          for _ in range(args.flood)]
                    kinds: dict[str, int] = {}
                    for h in hs:
                        for r in h:
                            k = "ok" if r.ok else json.loads(r.err.payload.to_bytes()).get("error", "?") \
                                if r.err.payload.to_bytes()[:1] == b"{" else r.err.payload.to_string()
                            kinds[k] = kinds.get(k, 0) + 1
                    return {"lookups": kinds, "all_replied_s": time.monotonic() - t0}

                rss0 = rss_mb()
                flooded = phase(pub, tour[args.frames: 2 * args.frames], events, args.frames, args.hz, flood)
                rss1 = rss_mb()
        finally:
            d.request_stop()
            d.run()
    print(f"{'phase':<8} {'processed':>9} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'max gap ms':>11}")
    for name, r in (("alone", alone), ("flood", flooded)):
        print(f"{name:<8} {r['processed']:>6}/{args.frames:<3}{r['p50']:>8.1f} {r['p99']:>8.1f} {r['max']:>8.1f} "
              f"{r['gap']:>11.1f}")
    print(f"flood of {args.flood} lookups: {flooded['lookups']}, all replied after {flooded['all_replied_s']:.2f} s")
    print(f"ratio flood/alone: p99 latency {flooded['p99'] / alone['p99']:.2f}, max gap "
          f"{flooded['gap'] / alone['gap']:.2f}; RSS {rss0:.0f} -> {rss1:.0f} MB")


if __name__ == "__main__":
    main()
