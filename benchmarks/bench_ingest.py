"""Ingest benchmark: `semslam serve` in a subprocess, robots publishing 640x480 JPEG over loopback Zenoh.

For 1 and 4 robots:
  * throughput: every robot keeps --window frames in flight (it publishes the next frame when the event of an
    earlier one arrives), so the daemon is never idle and drops nothing; sustained frames/s = frames processed
    per second by the daemon (from semslam/v1/stats) over --seconds;
  * latency: every robot publishes at a fixed rate (--load x the measured throughput, shared between robots);
    frame-to-event latency = arrival of the frame's event on semslam/v1/robots/<id>/events minus the capture
    stamp in the frame's attachment (same clock: one machine), p50 / p99.

After the mapper phases (the 4-robot map in place), ``--lookups`` loop-closure lookups by JPEG over Zenoh
(``semslam/v1/loop/lookup``, one at a time, the daemon otherwise idle): p50 / p99 against an ORB yardstick (OpenCV
ORB, 500 features, one thread, on the same decoded frames, measured in this process). Goal: p99 <= 2x ORB.

Frames: a simulated indoor tour (simulator.generate_tour), JPEG-encoded once up front so that publishing costs
little CPU. Processors (--processors, each in its own daemon process):
  * mapper: `semslam serve` as shipped, the real service.mapper.Mapper on a fresh SQLite map (temporary folder);
  * core:   the same daemon (service.daemon.Daemon) with the thesis pipeline only (SemanticPipeline.step: no
            revisit detection, no database), to show what the ingest path + core pipeline sustain;
  * decode: the same daemon with a processor that does nothing after decoding: the ingest path's own capacity
            (Zenoh receive, checks, queues, JPEG decode, event publishing).

    .venv/bin/python benchmarks/bench_ingest.py [--seconds 15] [--workers 2] [--load 0.7] [--processors ...]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import zenoh  # noqa: E402

from service.frame_decoding import pack_attachment  # noqa: E402
from service.zenoh_session import STATS_KEY, client_settings, events_key, frames_key, open_session  # noqa: E402


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_frames(tmp: Path, n: int = 40) -> list[bytes]:
    try:
        from simulator import generate_tour

        run = generate_tour(tmp / "tour", seed=3, frames=max(n, 20), size=(640, 480), fmt="png")
        paths = sorted((run.out_dir / "frames").glob("*.png"))[:n]
        images = [cv2.imread(str(p)) for p in paths]
    except Exception as exc:  # simulator unavailable: procedural textures
        print(f"(simulator unavailable: {exc}; using noise textures)")
        rng = np.random.default_rng(0)
        images = [rng.integers(0, 255, (480, 640, 3), dtype=np.uint8) for _ in range(n)]
    return [cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes() for im in images]


def stats(session) -> dict | None:
    for r in session.get(STATS_KEY, timeout=2.0):
        if r.ok:
            return json.loads(r.ok.payload.to_bytes())
    return None


class _Outcome:
    def __init__(self, robot_id, seq, stamp, new_place=False, similarity=0.0, place_id=0):
        self.robot_id, self.seq, self.stamp = robot_id, seq, stamp
        self.new_place, self.similarity, self.place_id = new_place, similarity, place_id
        self.frame_id = self.revisit = None
        self.candidates, self.timings_ms = [], {}


class DecodeOnly:
    def process_frame(self, robot_id, image, seq, stamp, source=None):
        return _Outcome(robot_id, seq, stamp)


class CoreOnly:
    """The thesis pipeline without revisit detection or storage (one lock, as the Mapper has)."""

    def __init__(self):
        from semslam_core.pipeline import CoreConfig, SemanticPipeline

        self.pipe = SemanticPipeline(CoreConfig())
        self.lock = threading.Lock()

    def process_frame(self, robot_id, image, seq, stamp, source=None):
        with self.lock:
            d = self.pipe.step(image).decision
        return _Outcome(robot_id, seq, stamp, d.new_place, d.similarity)


class _NullStore:
    def count_places(self):
        return 0

    def close(self):
        pass


def serve_with(kind: str, config: str) -> int:
    """The daemon process of the core / decode rows: service.daemon.Daemon with another processor."""
    import signal

    from service.config import load_settings
    from service.daemon import Daemon

    d = Daemon(load_settings(config), processor=CoreOnly() if kind == "core" else DecodeOnly(), store=_NullStore())
    signal.signal(signal.SIGTERM, lambda *_: d.request_stop())
    d.start()
    return d.run()


def start_daemon(tmp: Path, port: int, workers: int, kind: str = "mapper") -> subprocess.Popen:
    cfg = tmp / f"bench-{port}.toml"
    cfg.write_text(
        f'[storage]\ndatabase_url = "sqlite:///{tmp / f"bench-{port}.db"}"\n'
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n[http]\nenabled = false\n'
        f'[ingest]\nworkers = {workers}\nqueue_size = 4\n[daemon]\nstats_log_interval_s = 0\n'
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    cmd = [sys.executable, "-m", "service.cli", "serve", "-c", str(cfg)] if kind == "mapper" else [
        sys.executable, str(Path(__file__).resolve()), "--serve-with", kind, str(cfg)]
    return subprocess.Popen(cmd, cwd=tmp, env=env, stdout=open(tmp / f"bench-{port}.log", "wb"),  # noqa: SIM115
                            stderr=subprocess.STDOUT)


def lookups(session, frames: list[bytes], n: int) -> tuple[list[float], list[float]]:
    """Lookup latencies (ms, request to reply) by JPEG, and ORB yardstick times on the same frames."""
    from api.zenoh_transport import LOOKUP_KEY

    cv2.setNumThreads(1)
    orb = cv2.ORB_create(nfeatures=500)
    lat, ref = [], []
    for i in range(n):
        jpg = frames[(7 * i) % len(frames)]
        t = time.perf_counter()
        replies = [r for r in session.get(LOOKUP_KEY, payload=jpg, timeout=10.0) if r.ok]
        lat.append((time.perf_counter() - t) * 1e3)
        if not replies:
            raise RuntimeError("lookup: no reply")
        img = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
        t = time.perf_counter()
        orb.detectAndCompute(img, None)
        ref.append((time.perf_counter() - t) * 1e3)
    return lat, ref


def publish(session, robot: str, frames: list[bytes], rate: float | None, stop: threading.Event, sent: list[int],
            window: threading.Semaphore):
    pub = session.declare_publisher(frames_key(robot), encoding=zenoh.Encoding.IMAGE_JPEG,
                                    congestion_control=zenoh.CongestionControl.BLOCK)
    seq = 0
    t_next = time.monotonic()
    while not stop.is_set():
        if rate:
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            t_next += 1.0 / rate
        else:
            window.acquire(timeout=2.0)  # closed loop; the timeout covers a frame that got no event
        pub.put(frames[seq % len(frames)], attachment=pack_attachment(seq, time.time()))
        seq += 1
    sent.append(seq)
    pub.undeclare()


def phase(session, robots: list[str], frames, seconds: float, rate_per_robot: float | None, window: int = 3):
    latencies: list[float] = []
    lock = threading.Lock()
    windows = {r: threading.Semaphore(window) for r in robots}

    def on_event(sample):
        t = time.time()
        ev = json.loads(sample.payload.to_bytes())
        windows[ev["robot_id"]].release()
        with lock:
            latencies.append((t - ev["stamp"]) * 1e3)

    subs = [session.declare_subscriber(events_key(r), on_event) for r in robots]
    time.sleep(0.5)
    before = stats(session)
    stop = threading.Event()
    sent: list[int] = []
    threads = [threading.Thread(target=publish, args=(session, r, frames, rate_per_robot, stop, sent, windows[r]))
               for r in robots]
    t0 = time.monotonic()
    for t in threads:
        t.start()
    warm = 2.0
    time.sleep(warm)
    with lock:
        latencies.clear()
    mid = stats(session)
    t_mid = time.monotonic()
    time.sleep(seconds)
    after = stats(session)
    t_after = time.monotonic()
    with lock:
        lat = np.array(latencies)
    stop.set()
    for t in threads:
        t.join()
    time.sleep(1.0)  # drain
    for s in subs:
        s.undeclare()
    fps = (after["processed"] - mid["processed"]) / (t_after - t_mid)
    offered = (after["received"] - mid["received"]) / (t_after - t_mid)
    dropped = after["dropped_total"] - before["dropped_total"]
    return {
        "fps": fps, "offered": offered, "dropped": dropped, "events": len(lat),
        "p50": float(np.percentile(lat, 50)) if len(lat) else float("nan"),
        "p99": float(np.percentile(lat, 99)) if len(lat) else float("nan"),
        "processing_p50": after["latency_ms"]["processing"]["p50"],
        "elapsed": time.monotonic() - t0,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=15.0, help="measured seconds per phase (default 15)")
    ap.add_argument("--workers", type=int, default=2, help="daemon processing workers (default 2)")
    ap.add_argument("--load", type=float, default=0.7, help="latency phase rate as a fraction of throughput")
    ap.add_argument("--window", type=int, default=3, help="frames in flight per robot, throughput phase")
    ap.add_argument("--processors", nargs="+", default=["mapper", "core", "decode"],
                    choices=("mapper", "core", "decode"), help="daemon processors to measure (default: all three)")
    ap.add_argument("--lookups", type=int, default=100, help="lookups by JPEG after the mapper phases (0: none)")
    ap.add_argument("--serve-with", nargs=2, metavar=("KIND", "CONFIG"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve_with:
        return serve_with(*args.serve_with)
    with tempfile.TemporaryDirectory(prefix="semslam-bench-") as td:
        tmp = Path(td)
        frames = make_frames(tmp)
        print(f"{len(frames)} frames 640x480 JPEG q90, mean {np.mean([len(f) for f in frames]) / 1024:.0f} KiB; "
              f"{os.cpu_count()} CPUs; daemon workers {args.workers}")
        rows = []
        looked = None
        for kind, n_robots in [(k, n) for k in args.processors for n in (1, 4)]:
            port = free_port()
            daemon = start_daemon(tmp, port, args.workers, kind)
            try:
                with open_session(client_settings(f"tcp/127.0.0.1:{port}")) as session:
                    deadline = time.monotonic() + 90
                    while stats(session) is None:
                        if daemon.poll() is not None or time.monotonic() > deadline:
                            print((tmp / f"bench-{port}.log").read_text()[-3000:])
                            return 1
                        time.sleep(0.2)
                    robots = [f"bench{i}" for i in range(n_robots)]
                    flood = phase(session, robots, frames, args.seconds, None, args.window)
                    rate = max(flood["fps"] * args.load / n_robots, 0.5)
                    paced = phase(session, robots, frames, args.seconds, rate)
                    rows.append((kind, n_robots, flood, paced, rate))
                    if kind == "mapper" and n_robots == 4 and args.lookups > 0:
                        looked = lookups(session, frames, args.lookups)
            finally:
                daemon.terminate()
                daemon.wait(30)
        print()
        print("| processor | robots | sustained frames/s | closed-loop latency p50 ms | paced at frames/s | "
              "frame->event p50 ms | p99 ms | processing p50 ms |")
        print("|---|---|---|---|---|---|---|---|")
        for kind, n, flood, paced, rate in rows:
            print(f"| {kind} | {n} | {flood['fps']:.1f} | {flood['p50']:.1f} | {rate * n:.1f} | {paced['p50']:.1f} | "
                  f"{paced['p99']:.1f} | {paced['processing_p50']} |")
        for kind in args.processors:
            best = max(r[2]["fps"] for r in rows if r[0] == kind)
            print(f"{kind}: goal >= 60 frames/s in total {'met' if best >= 60 else 'NOT met'} (best {best:.1f})")
        if looked is not None:
            lat, ref = looked
            p99, orb = float(np.percentile(lat, 99)), float(np.median(ref))
            met = "met" if p99 <= 2 * orb else "NOT met"
            print(f"lookup by 640x480 JPEG over Zenoh ({len(lat)}, after the 4-robot map): p50 "
                  f"{np.percentile(lat, 50):.1f} p99 {p99:.1f} ms; ORB yardstick (500 features, same frames, this "
                  f"process) p50 {orb:.2f} ms: p99 = {p99 / orb:.2f}x (goal <= 2x: {met})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
