"""Map query API latency: places list / detail / subgraph over HTTP and Zenoh on a map of N places, and
loop-closure lookup over Zenoh through the real mapper.

    .venv/bin/python benchmarks/bench_api.py                      # 10k places, lookups on a simulated tour
    .venv/bin/python benchmarks/bench_api.py --places 100000      # the 100k-place goal (map build takes minutes)

The map for the list / detail figures is written with the real storage API (one reference frame with a JPEG
thumbnail per place, a traversal chain, a revisit edge every 50 places). The lookup figures need
``service.mapper.Mapper``: a simulated tour is run through it (real frames, real retrieval index), then held-out
frames are looked up by image (JPEG over Zenoh) and by stored frame id. Prints p50 / p99 in ms.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from api.http_transport import HttpServer  # noqa: E402
from api.query import MapQueries  # noqa: E402
from api.zenoh_transport import ZenohQueryServer  # noqa: E402
from storage import FrameRecord, open_map_store  # noqa: E402


class _Http:
    api_token = "bench"
    host = "127.0.0.1"
    port = 0
    max_lookup_image_bytes = 8 * 1024 * 1024
    max_lookup_image_pixels = 4096 * 4096


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pct(samples: list[float]) -> str:
    a = np.asarray(samples) * 1000.0
    return f"p50 {np.percentile(a, 50):7.2f} ms  p99 {np.percentile(a, 99):7.2f} ms  (n={len(a)})"


def build_map(url: str, n_places: int, batch: int = 2000) -> float:
    """N places, one frame each, traversal chain + revisit every 50 places; returns the build time (s)."""
    import cv2

    rng = np.random.default_rng(0)
    thumb = cv2.imencode(".jpg", cv2.resize(rng.integers(0, 255, (12, 16, 3), dtype=np.uint8), (160, 120)))[1]
    thumb = thumb.tobytes()
    store = open_map_store(url)
    t0 = time.perf_counter()
    prev = None
    made = 0
    t = 1_700_000_000.0
    robots = ("r1", "r2", "r3")
    ids: list[int] = []
    while made < n_places:
        with store.write() as w:
            for _ in range(min(batch, n_places - made)):
                robot = robots[made % 3]
                pid = w.add_place(robot, t)
                fid = w.add_frame(FrameRecord(robot_id=robot, seq=made, stamp=t, place_id=pid, kind="place",
                                              category_grid=rng.integers(0, 40, (5, 8)), thumbnail=thumb))
                w.set_reference_frame(pid, fid)
                if prev is not None:
                    w.add_edge(prev, pid, "traversal", robot_id=robot, stamp=t)
                if made % 50 == 49 and len(ids) > 100:
                    w.add_edge(pid, ids[int(rng.integers(0, len(ids) - 50))], "revisit", score=7.0, stamp=t)
                ids.append(pid)
                prev = pid
                made += 1
                t += 1.0
    store.close()
    return time.perf_counter() - t0


def _zenoh_pair():
    import zenoh

    endpoint = f"tcp/127.0.0.1:{_free_port()}"

    def conf(listen, connect):
        return zenoh.Config.from_json5(json.dumps({
            "mode": "peer", "listen": {"endpoints": listen}, "connect": {"endpoints": connect},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}))

    server = zenoh.open(conf([endpoint], []))
    client = zenoh.open(conf([], [endpoint]))
    return server, client


def _zget(client, selector: str, payload: bytes | None = None) -> bytes:
    replies = list(client.get(selector, payload=payload, timeout=10.0))
    if len(replies) != 1 or replies[0].ok is None:
        msg = replies[0].err.payload.to_string() if replies and replies[0].err else "no reply"
        raise RuntimeError(f"{selector}: {msg}")
    return replies[0].ok.payload.to_bytes()


def bench_reads(url: str, n_places: int, queries: int) -> None:
    import httpx

    store = open_map_store(url, create=False)
    q = MapQueries(store, None, _Http())
    t0 = time.perf_counter()
    store.graph()
    print(f"graph view load: {time.perf_counter() - t0:.2f} s for {len(store.graph())} places")
    rng = random.Random(1)
    http = HttpServer(q, _Http()).start()
    client = httpx.Client(base_url=http.url, timeout=30.0)
    z_server, z_client = _zenoh_pair()
    zq = ZenohQueryServer(z_server, q, workers=4).start()
    try:
        _zget(z_client, "semslam/v1/map/info")
        client.get("/api/v1/places")

        def run(name: str, fn) -> None:
            samples = []
            for _ in range(queries):
                t = time.perf_counter()
                fn()
                samples.append(time.perf_counter() - t)
            print(f"{name:<52} {_pct(samples)}")

        def http_ok(path, **params):
            r = client.get(path, params=params)
            r.raise_for_status()
            return r

        run("HTTP  GET /api/v1/places (limit 100)", lambda: http_ok("/api/v1/places"))
        run("HTTP  GET /api/v1/places (limit 100, random offset)",
            lambda: http_ok("/api/v1/places", offset=rng.randrange(n_places)))
        run("HTTP  GET /api/v1/places?robot=r2 (limit 100)", lambda: http_ok("/api/v1/places", robot="r2"))
        run("HTTP  GET /api/v1/places/<id>", lambda: http_ok(f"/api/v1/places/{rng.randrange(1, n_places)}"))
        run("HTTP  GET /api/v1/graph?around=<id>&hops=2",
            lambda: http_ok("/api/v1/graph", around=rng.randrange(1, n_places), hops=2))
        run("Zenoh semslam/v1/map/places (limit 100)", lambda: _zget(z_client, "semslam/v1/map/places"))
        run("Zenoh semslam/v1/map/places/<id>",
            lambda: _zget(z_client, f"semslam/v1/map/places/{rng.randrange(1, n_places)}"))
        run("Zenoh semslam/v1/map/path (random pair)",
            lambda: _zget(z_client, f"semslam/v1/map/path?source={rng.randrange(1, n_places)};"
                                    f"target={rng.randrange(1, n_places)}"))
        t = time.perf_counter()
        r = http_ok("/api/v1/graph", layout="true")
        print(f"HTTP  GET /api/v1/graph?layout=true (whole map, first) {time.perf_counter() - t:8.2f} s, "
              f"{len(r.content) / 1e6:.1f} MB")
    finally:
        zq.close()
        z_client.close()
        z_server.close()
        http.stop()
        store.close()


def bench_lookup(frames: int, lookups: int) -> None:
    try:
        from service.config import load_settings
        from service.mapper import Mapper
    except ImportError as exc:
        print(f"lookup: skipped, the mapper is not available ({exc})")
        return
    import cv2

    from simulator.writer import iter_frames

    tmp = tempfile.mkdtemp(prefix="bench-api-lookup-")
    url = f"sqlite:///{tmp}/map.db"
    settings = load_settings(storage={"database_url": url})
    store = open_map_store(url)
    mapper = Mapper(store, settings)
    held_out: list[np.ndarray] = []
    t0 = time.perf_counter()
    for i, img, _tour, _world in iter_frames(0, frames=frames):
        if i % 10 == 5 and len(held_out) < lookups:
            held_out.append(img)  # not mapped: looked up later
            continue
        mapper.process_frame("r1", img, i, 1_700_000_000.0 + i)
    stats = store.stats()
    print(f"lookup map: {frames} simulated frames through the mapper in {time.perf_counter() - t0:.1f} s -> "
          f"{stats['places']} places, {stats['frames']} stored frames")
    q = MapQueries(store, mapper, _Http())
    z_server, z_client = _zenoh_pair()
    zq = ZenohQueryServer(z_server, q, workers=4).start()
    try:
        _zget(z_client, "semslam/v1/map/info")
        jpegs = [cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes() for im in held_out]
        samples, inner = [], []
        for k in range(max(lookups, 50)):
            t = time.perf_counter()
            body = json.loads(_zget(z_client, "semslam/v1/loop/lookup?k=5", payload=jpegs[k % len(jpegs)]))
            samples.append(time.perf_counter() - t)
            inner.append(body["elapsed_ms"] / 1000.0)
        print(f"{'Zenoh semslam/v1/loop/lookup (640x480 JPEG, k=5)':<52} {_pct(samples)}")
        print(f"{'   of which in MapQueries.lookup (decode + mapper)':<52} {_pct(inner)}")
        fids = [f.id for p in store.list_places() for f in store.frames_of_place(p.id, limit=1)]
        samples = []
        for k in range(max(lookups, 50)):
            t = time.perf_counter()
            _zget(z_client, f"semslam/v1/loop/lookup?frame_id={fids[k % len(fids)]};k=5")
            samples.append(time.perf_counter() - t)
        print(f"{'Zenoh semslam/v1/loop/lookup?frame_id=<id>':<52} {_pct(samples)}")
    finally:
        zq.close()
        z_client.close()
        z_server.close()
        mapper.close()
        store.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--places", type=int, default=10_000)
    ap.add_argument("--queries", type=int, default=300, help="requests per measured query")
    ap.add_argument("--lookup-frames", type=int, default=300, help="simulated frames mapped before lookups")
    ap.add_argument("--lookups", type=int, default=30, help="held-out frames to look up (0: skip the lookups)")
    ap.add_argument("--db", default=None, help="reuse / keep this SQLite file (default: a temporary one)")
    args = ap.parse_args()
    path = Path(args.db) if args.db else Path(tempfile.mkdtemp(prefix="bench-api-")) / "map.db"
    url = f"sqlite:///{path}"
    print(f"semslam api benchmark: {args.places} places, {os.cpu_count()} cpus")
    if not path.exists():
        print(f"map build: {build_map(url, args.places):.1f} s")
    bench_reads(url, args.places, args.queries)
    if args.lookups > 0:
        bench_lookup(args.lookup_frames, args.lookups)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
