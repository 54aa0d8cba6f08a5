"""Hostile requests against the real transports (HTTP on uvicorn, Zenoh on loopback) in this process: how long a
refusal takes and what it costs in memory.

    .venv/bin/python benchmarks/bench_hostile.py                 # bomb, 200 MB body without token
    .venv/bin/python benchmarks/bench_hostile.py --decode-bomb   # also let OpenCV decode the bomb (25 s, 5 GB)

Prints the median time of 20 refusals of a 690-byte JPEG whose header claims 30000 x 30000 pixels (HTTP POST
/api/v1/lookup and Zenoh semslam/v1/loop/lookup, 413), the time until a 200 MB label body without a token is
refused (401) and how much of it the client had sent by then, and the resident memory (VmRSS) before / after.
``--decode-bomb``: the yardstick, cv2.imdecode of the same bytes (what the lookup did before the header check).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import socket
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from api.http_transport import HttpServer  # noqa: E402
from api.query import MapQueries  # noqa: E402
from storage import open_map_store  # noqa: E402
from tests.api.conftest import Settings  # noqa: E402
from tests.api.hostile import RecordingMapper, bomb_jpeg, raw_http, rss_mb  # noqa: E402
from tests.api.test_api_zenoh import Pair  # noqa: E402


def stream_without_token(port: int, total: int) -> tuple[str, float, int]:
    """PUT a ``total``-byte label body as fast as the server takes it; (status, seconds to the answer, bytes sent)."""
    t0 = time.perf_counter()
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        s.sendall(f"PUT /api/v1/places/1/label HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                  f"Content-Length: {total}\r\n\r\n".encode())
        s.setblocking(False)
        sent, chunk, resp = 0, b"x" * 65536, b""
        while sent < total and not resp:
            try:
                sent += s.send(chunk)
            except BlockingIOError:
                time.sleep(0.0005)
            except (BrokenPipeError, ConnectionResetError):
                break
            with contextlib.suppress(BlockingIOError):
                resp = s.recv(4096)
        s.setblocking(True)
        resp = resp or s.recv(4096)
    return resp.split(b" ")[1].decode(), time.perf_counter() - t0, sent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--decode-bomb", action="store_true")
    args = ap.parse_args()
    store = open_map_store("sqlite://")
    with store.write() as w:
        w.add_place("r1", 1.0)
    q = MapQueries(store, RecordingMapper(), Settings(max_lookup_image_bytes=8 << 20,
                                                      max_lookup_image_pixels=4096 * 4096))
    srv = HttpServer(q, Settings(port=0)).start()
    pair = Pair(q, workers=2)
    bomb = bomb_jpeg()
    rss0 = rss_mb()
    try:
        http, zen = [], []
        for _ in range(20):
            t = time.perf_counter()
            status, _, body = raw_http(srv.port, "POST", "/api/v1/lookup", {"Content-Type": "image/jpeg"}, bomb)
            http.append(time.perf_counter() - t)
            t = time.perf_counter()
            err = pair.err("semslam/v1/loop/lookup", payload=bomb)
            zen.append(time.perf_counter() - t)
        assert status == 413 and err["status"] == 413, (status, err)
        print(f"bomb ({len(bomb)} B, header {json.loads(body)['message'].split(' is ')[1].split(';')[0]}): "
              f"HTTP 413 median {statistics.median(http) * 1000:.1f} ms, Zenoh 413 median "
              f"{statistics.median(zen) * 1000:.1f} ms; mapper calls {q.mapper.calls}")
        code, seconds, sent = stream_without_token(srv.port, 200_000_000)
        print(f"200 MB label body without a token: {code} after {seconds * 1000:.1f} ms, "
              f"{sent / 1e6:.1f} MB sent by the client by then")
        print(f"RSS {rss0:.0f} -> {rss_mb():.0f} MB")
    finally:
        pair.close()
        srv.stop()
        store.close()
    if args.decode_bomb:
        import cv2
        import numpy as np

        t = time.perf_counter()
        img = cv2.imdecode(np.frombuffer(bomb, np.uint8), cv2.IMREAD_COLOR)
        print(f"yardstick: cv2.imdecode of the bomb {time.perf_counter() - t:.1f} s, image "
              f"{None if img is None else img.shape}, RSS {rss_mb():.0f} MB")


if __name__ == "__main__":
    main()
