"""Storage benchmark: frames written per second, database bytes per place, time to load a big place graph.

    .venv/bin/python benchmarks/bench_storage.py                # SQLite + PostgreSQL (if 127.0.0.1:5432 answers)
    .venv/bin/python benchmarks/bench_storage.py --places 2000 --graph-places 20000 --backends sqlite

1. Writes ``--places`` frames through the real write path (``storage.loadgen.write_frame``: one transaction per
   frame with a descriptor, a 128-d retrieval vector, a ~3 KB JPEG thumbnail, the ART state save and a patch
   upsert), every frame a new place (reference frame + traversal edge): frames/s and ms per frame (p50 / p95),
   then the database size per place. A second, shorter run keeps 4 frames per place (3 of them "sampled").
2. Bulk-loads a ``--graph-places`` place graph (one traversal edge per place, a revisit edge per 10, one
   retrieval vector per place) and times what a daemon does at start: ``PlaceGraph(store)`` (networkx view) and
   streaming all retrieval vectors (``iter_retrieval_vectors``, to rebuild the revisit index).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from storage import PlaceGraph, open_map_store  # noqa: E402
from storage import schema as S  # noqa: E402, N812
from storage.loadgen import _patch_png, _thumbnail, describe_random, resume, write_frame  # noqa: E402

PG = os.environ.get("SEMSLAM_BENCH_PG", "postgres@127.0.0.1:5432")


def _pg_database() -> str | None:
    try:
        import psycopg

        name = f"semslam_bench_{os.getpid()}"
        with psycopg.connect(f"postgresql://{PG}/postgres", autocommit=True, connect_timeout=3) as c:
            c.execute(f'DROP DATABASE IF EXISTS "{name}"')
            c.execute(f'CREATE DATABASE "{name}"')
        return name
    except Exception as exc:
        print(f"PostgreSQL at {PG} not usable, skipped: {exc}")
        return None


def _pg_schema(db: str, schema: str) -> str:
    import psycopg

    with psycopg.connect(f"postgresql://{PG}/{db}", autocommit=True) as c:
        c.execute(f'CREATE SCHEMA "{schema}"')
    return f"postgresql+psycopg://{PG}/{db}?options=-csearch_path%3D{schema}"


def _drop_pg(name: str) -> None:
    import psycopg

    with psycopg.connect(f"postgresql://{PG}/postgres", autocommit=True) as c:
        c.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def _db_bytes(store, url: str) -> int:
    if store.dialect == "sqlite":
        path = Path(url.removeprefix("sqlite:///"))
        return sum(p.stat().st_size for p in path.parent.glob(path.name + "*"))
    from sqlalchemy import text

    with store._write_engine.connect() as c:
        return int(c.execute(text(
            "SELECT sum(pg_total_relation_size(c.oid)) FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace "
            "WHERE n.nspname = current_schema() AND c.relkind = 'r'")).scalar())


def bench_writes(url: str, n: int, frames_per_place: int, keep_last: int | None,
                 frames_per_transaction: int = 1) -> dict:
    store = open_map_store(url, keep_last_frames=keep_last, frames_per_transaction=frames_per_transaction)
    rng = np.random.default_rng(0)
    thumb, patch = _thumbnail(rng), _patch_png(rng)
    pool = [describe_random(rng, 12) for _ in range(64)]
    st = resume(store, f"bench{frames_per_place}_{frames_per_transaction}")
    times = []
    t0 = time.perf_counter()
    for _ in range(n):
        t = time.perf_counter()
        write_frame(store, st, rng, frames_per_place=frames_per_place, thumbnail=thumb, patch=patch, pool=pool)
        times.append(time.perf_counter() - t)
    store.flush()
    total = time.perf_counter() - t0
    stats = store.stats()
    store.close()
    store = open_map_store(url)
    size = _db_bytes(store, url)
    store.close()
    ms = sorted(1000 * x for x in times)
    return {"frames": n, "fps": n / total, "p50": statistics.median(ms), "p95": ms[int(0.95 * (len(ms) - 1))],
            "places": stats["places"], "kept_frames": stats["frames"], "bytes": size, "thumb": len(thumb)}


def _bulk_graph(url: str, n: int) -> None:
    """Fill an empty map with n places, ~1.1 n edges and one 512-byte vector per place, in bulk (not timed)."""
    store = open_map_store(url)
    rng = np.random.default_rng(1)
    vec = rng.random(128, dtype=np.float32).tobytes()
    chunk = 5000
    with store._write_engine.begin() as c:
        c.execute(S.Robot.__table__.insert(), [{"id": "r1", "first_seen": 0.0, "last_seen": float(n)}])
        for i0 in range(0, n, chunk):
            ids = range(i0 + 1, min(n, i0 + chunk) + 1)
            c.execute(S.Place.__table__.insert(), [{"id": i, "first_seen": float(i), "last_seen": float(i),
                                                    "visit_count": 1, "created_by": "r1", "rev": 1} for i in ids])
            c.execute(S.PlaceRobot.__table__.insert(), [{"place_id": i, "robot_id": "r1"} for i in ids])
            c.execute(S.Frame.__table__.insert(), [{"id": i, "robot_id": "r1", "seq": i, "stamp": float(i),
                                                    "place_id": i, "kind": "place"} for i in ids])
            c.execute(S.FrameVector.__table__.insert(), [{"frame_id": i, "channel": "desc128", "data": vec}
                                                         for i in ids])
            edges = [{"src": i - 1, "dst": i, "lo": i - 1, "hi": i, "kind": "traversal", "created_at": float(i),
                      "updated_at": float(i), "count": 1, "removed": False, "rev": 1, "robot_id": "r1"}
                     for i in ids if i > 1]
            edges += [{"src": i, "dst": j, "lo": j, "hi": i, "kind": "revisit", "score": 7.0, "created_at": float(i),
                       "updated_at": float(i), "count": 1, "removed": False, "rev": 1, "robot_id": "r1"}
                      for i in ids if i % 10 == 0 for j in [int(rng.integers(1, i - 1))]]
            c.execute(S.Edge.__table__.insert(), edges)
        c.execute(S.ChangeCounter.__table__.update().values(value=1))
    if store.dialect == "postgresql":  # the explicit ids above bypassed the identity sequences
        from sqlalchemy import text

        with store._write_engine.begin() as c:
            for t in ("place", "frame", "edge"):
                c.execute(text(f"SELECT setval(pg_get_serial_sequence('{t}', 'id'), (SELECT max(id) FROM {t}))"))
    store.close()


def bench_load(url: str, n: int) -> dict:
    _bulk_graph(url, n)
    store = open_map_store(url, create=False)
    t0 = time.perf_counter()
    g = PlaceGraph(store)
    t_graph = time.perf_counter() - t0
    t0 = time.perf_counter()
    n_vec = sum(1 for _ in store.iter_retrieval_vectors("desc128"))
    t_vec = time.perf_counter() - t0
    t0 = time.perf_counter()
    path = g.shortest_path(1, n)
    t_path = time.perf_counter() - t0
    out = {"places": len(g), "edges": g.number_of_edges, "graph_s": t_graph, "vectors": n_vec, "vectors_s": t_vec,
           "path_len": len(path) - 1, "path_ms": 1000 * t_path}
    store.close()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--places", type=int, default=10000, help="frames (= places) written in the write benchmark")
    ap.add_argument("--sampled", type=int, default=2000, help="frames written with 4 frames per place")
    ap.add_argument("--graph-places", type=int, default=100000, help="places in the graph-load benchmark")
    ap.add_argument("--backends", default="sqlite,postgresql")
    ap.add_argument("--only", choices=("writes", "load"), default=None, help="run one half only")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="semslam_bench_"))
    print(f"storage benchmark on {os.cpu_count()} cores, {time.strftime('%Y-%m-%d %H:%M:%S')}, load average "
          f"{os.getloadavg()[0]:.1f} at start")
    for backend in a.backends.split(","):
        pg_name = None
        if backend == "sqlite":
            urls = [f"sqlite:///{tmp / f'{k}.db'}" for k in ("w", "s", "g")]
        else:
            pg_name = _pg_database()
            if pg_name is None:
                continue
            urls = [_pg_schema(pg_name, k) for k in ("w", "s", "g")]
        try:
            if a.only != "load":
                _writes(backend, urls, a)
            if a.only != "writes":
                g = bench_load(urls[2], a.graph_places)
                print(f"[{backend}] start-up with {g['places']} places / {g['edges']} edges: PlaceGraph load "
                      f"{g['graph_s']:.2f} s; {g['vectors']} retrieval vectors streamed in {g['vectors_s']:.2f} s; "
                      f"shortest path 1 -> {a.graph_places} ({g['path_len']} hops) {g['path_ms']:.1f} ms")
        finally:
            if pg_name:
                _drop_pg(pg_name)
    print(f"load average {os.getloadavg()[0]:.1f} at the end")
    return 0


def _writes(backend: str, urls: list[str], a: argparse.Namespace) -> None:
    w = bench_writes(urls[0], a.places, frames_per_place=1, keep_last=None)
    print(f"[{backend}] write, every frame a new place: {w['frames']} frames in one transaction each: "
          f"{w['fps']:.0f} frames/s (p50 {w['p50']:.2f} ms, p95 {w['p95']:.2f} ms)")
    print(f"[{backend}] size after {w['places']} places ({w['kept_frames']} frames, {w['thumb']} B JPEG "
          f"thumbnails): {w['bytes'] / 1e6:.1f} MB = {w['bytes'] / w['places']:.0f} bytes per place")
    for fpt in (1, 5):
        s = bench_writes(urls[1], a.sampled, frames_per_place=4, keep_last=20, frames_per_transaction=fpt)
        print(f"[{backend}] write, 4 frames per place (retention 20), {fpt} frame(s) per transaction: "
              f"{s['frames']} frames: {s['fps']:.0f} frames/s (p50 {s['p50']:.2f} ms, p95 {s['p95']:.2f} ms)")


if __name__ == "__main__":
    sys.exit(main())
