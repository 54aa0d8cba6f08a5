"""Mapper benchmark: ``Mapper.process_frame`` and ``Mapper.lookup`` on simulator frames, default settings.

Frames of a simulated tour (``simulator.iter_frames``) are rendered before timing; the mapper writes a fresh SQLite
map in a temporary folder (the daemon's default storage). OpenCV, BLAS and faiss run on one thread each.
Prints, per frame size: per-stage p50 / p90 ms per frame (describe = core pipeline, vectors = ORB + retrieval
vectors, revisit = index query + verification + filter, store = database + memories), frames/s of one
thread, and lookup latency p50 / p99 by JPEG image and by stored frame id.

    .venv/bin/python benchmarks/bench_mapper.py [--frames 300] [--sizes 640x480,320x240] [--lookups 100]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

STAGES = ("prepare", "describe", "vectors", "revisit", "store", "total")


def _pct(xs, q):
    return float(np.percentile(np.asarray(xs, np.float64), q)) if len(xs) else float("nan")


def run(size: tuple[int, int], frames: int, lookups: int, seed: int) -> dict:
    from service import mapper as mapper_mod
    from service.config import load_settings
    from simulator.writer import iter_frames
    from storage import open_map_store

    images = [img for _, img, _, _ in iter_frames(seed, frames, size)]
    settings = load_settings(None)
    with tempfile.TemporaryDirectory() as tmp:
        store = open_map_store(f"sqlite:///{tmp}/map.db", keep_last_frames=settings.storage.keep_last_frames,
                               frames_per_transaction=settings.storage.frames_per_transaction)
        mapper = mapper_mod.Mapper(store, settings)
        timings: dict[str, list[float]] = {s: [] for s in STAGES}
        revisits = 0
        t0 = time.perf_counter()
        for i, img in enumerate(images):
            out = mapper.process_frame("r1", img, i, float(i))
            revisits += out.revisit is not None
            for s in STAGES:
                timings[s].append(out.timings_ms.get(s, float("nan")))
        wall = time.perf_counter() - t0
        rng = np.random.default_rng(seed)
        picks = rng.integers(0, len(images), size=lookups)
        jpegs = [cv2.imencode(".jpg", images[int(i)], [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes() for i in picks]
        by_image = []
        for b in jpegs:
            t = time.perf_counter()
            img = cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR)
            mapper.lookup(image=img)
            by_image.append((time.perf_counter() - t) * 1e3)
        fids = [int(f) for f in mapper.detector.keys]
        by_id = []
        for i in rng.integers(0, len(fids), size=lookups):
            t = time.perf_counter()
            mapper.lookup(frame_id=fids[int(i)])
            by_id.append((time.perf_counter() - t) * 1e3)
        mapper.close()
        return {"timings": timings, "fps": len(images) / wall, "revisits": revisits, "keyframes": len(fids),
                "by_image": by_image, "by_id": by_id}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--sizes", default="640x480,320x240")
    ap.add_argument("--lookups", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    try:
        import faiss

        faiss.omp_set_num_threads(1)
    except ImportError:
        pass
    print(f"bench_mapper: {args.frames} simulator frames (seed {args.seed}), default settings, 1 thread; "
          f"load {os.getloadavg()[0]:.1f}")
    for text in args.sizes.split(","):
        w, h = (int(v) for v in text.lower().split("x"))
        r = run((w, h), args.frames, args.lookups, args.seed)
        stages = "  ".join(f"{s} {_pct(r['timings'][s], 50):.1f}/{_pct(r['timings'][s], 90):.1f}" for s in STAGES)
        print(f"{w}x{h}: ms p50/p90  {stages}")
        print(f"{w}x{h}: {r['fps']:.1f} frames/s (one thread, wall), {r['keyframes']} keyframes, "
              f"{r['revisits']} revisit frames")
        print(f"{w}x{h}: lookup by JPEG p50 {_pct(r['by_image'], 50):.1f} p99 {_pct(r['by_image'], 99):.1f} ms; "
              f"by frame id p50 {_pct(r['by_id'], 50):.1f} p99 {_pct(r['by_id'], 99):.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
