"""Single-image lookups under appearance change, through the public Zenoh lookup, against simple baselines.

    .venv/bin/python benchmarks/bench_lookup.py                       # nordland every-4th + corridor, via Zenoh
    .venv/bin/python benchmarks/bench_lookup.py --sets corridor
    .venv/bin/python benchmarks/bench_lookup.py --transport inproc    # Mapper.lookup in this process (no Zenoh)

Protocol (issue 12): a map built by ``semslam run-sequence --db`` from one traversal (nordland: every 4th summer
frame, 894; corridor: the first traversal, 111), then a daemon (``semslam serve``) serving that map, and every
query frame of the other traversal (nordland: every 4th winter frame, each with its one summer match in the map;
corridor: all 111) looked up as its PNG / JPEG file bytes through ``semslam/v1/loop/lookup?k=1`` from a separate
Zenoh session. A lookup is right when its best place's keyframe is a true match (``revisits.csv``); recall@1,
recall at 100 % precision and AUC-PR over the lookups' scores and, from the same lookups, over their margins (the
score minus the best score elsewhere on the map: what a client accepts a lookup by; service/evaluation.py), and
the lookup round trip p50 / p99 ms at the client.

Baselines, scored the same way (each query against every map frame, cosine similarity, best one):
(1) whole-image HOG by scikit-image (``skimage.feature.hog``: frame resized to 64x48, 9 orientations, 8x8-pixel
cells, 2x2-cell blocks, L2-Hys), not our own code; (2) a 32x24 grey thumbnail, patch-normalised over 8x8 blocks
(SeqSLAM-style).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from service.evaluation import load_truth, revisit_metrics  # noqa: E402

DATASETS = REPO.parent / "shared" / "datasets"
LOOKUP_KEY = "semslam/v1/loop/lookup"


def protocol(name: str, every: int) -> tuple[list[Path], list[Path], list[int], list[int], dict[int, set[int]]]:
    """(map files, query files, map positions, query positions, truth: query position -> map positions)."""
    base = DATASETS / name
    names = [ln.strip() for ln in (base / "sequence.txt").read_text().splitlines() if ln.strip()]
    half = len(names) // 2
    map_pos = list(range(0, half, every))
    query_pos = list(range(half, len(names), every))
    in_map = set(map_pos)
    truth = {f: {m for m in ms if m in in_map} for f, ms in load_truth(base / "revisits.csv").items()}
    truth = {f: ms for f, ms in truth.items() if ms and f in set(query_pos)}
    return ([base / names[i] for i in map_pos], [base / names[i] for i in query_pos], map_pos, query_pos, truth)


# ------------------------------------------------------------------------------------------------ baselines
def hog_skimage(grey: np.ndarray) -> np.ndarray:
    from skimage.feature import hog

    g = cv2.resize(grey, (64, 48), interpolation=cv2.INTER_AREA)
    return hog(g, orientations=9, pixels_per_cell=(8, 8), cells_per_block=(2, 2), block_norm="L2-Hys")


def thumbnail_pn(grey: np.ndarray) -> np.ndarray:
    g = cv2.resize(grey, (32, 24), interpolation=cv2.INTER_AREA).astype(np.float32)
    b = g.reshape(3, 8, 4, 8).transpose(0, 2, 1, 3).reshape(3, 4, 64)
    b = (b - b.mean(axis=2, keepdims=True)) / (b.std(axis=2, keepdims=True) + 1e-6)
    return b.ravel()


def baseline(fn, map_files, query_files, map_pos, query_pos, truth):
    def mat(files):
        x = np.stack([fn(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)) for p in files]).astype(np.float32)
        return x / (np.linalg.norm(x, axis=1, keepdims=True) + 1e-9)

    t0 = time.perf_counter()
    m, q = mat(map_files), mat(query_files)
    s = q @ m.T
    j = np.argmax(s, axis=1)
    ms = (time.perf_counter() - t0) / len(query_files) * 1e3
    best = np.asarray(map_pos)[j]
    return revisit_metrics(np.asarray(query_pos), best, s[np.arange(len(j)), j], truth), ms


# ------------------------------------------------------------------------------------------------ semslam
def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def build_map(work: Path, map_files: list[Path], config: str | None) -> Path:
    listing = work / "map.txt"
    listing.write_text("".join(f"{p}\n" for p in map_files))
    db = work / "map.db"
    cmd = [sys.executable, "-m", "service.cli", "run-sequence", str(listing), "--db", str(db), "--out",
           str(work / "map.jsonl"), "--no-progress"]
    if config:
        cmd += ["--config", config]
    subprocess.run(cmd, check=True, cwd=REPO, env=_env())
    return db


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SEMSLAM_")}
    env["PYTHONPATH"] = str(REPO)
    return env


def source_positions(db: Path, map_files: list[Path], map_pos: list[int]) -> dict[int, int]:
    """Stored frame id -> dataset position, through the stored frames' source names."""
    from storage import open_map_store

    pos_of = {str(p): i for p, i in zip(map_files, map_pos, strict=True)}
    store = open_map_store(f"sqlite:///{db}", create=False)
    try:
        out = {}
        for place in store.list_places(limit=None):
            for rec in store.frames_of_place(place.id, limit=None):
                if rec.source in pos_of:
                    out[rec.id] = pos_of[rec.source]
        return out
    finally:
        store.close()


def lookups_zenoh(db: Path, work: Path, query_files: list[Path], config: str | None):
    import zenoh

    port = free_port()
    toml = work / "serve.toml"
    toml.write_text(_merge_toml(Path(config).read_text() if config else "", db, port))
    log = open(work / "daemon.log", "wb")  # noqa: SIM115 - closed below
    proc = subprocess.Popen([sys.executable, "-m", "service.cli", "serve", "-c", str(toml)], cwd=REPO, env=_env(),
                            stdout=log, stderr=subprocess.STDOUT)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # the daemon answers stats once it is up (the index restored)
            if proc.poll() is not None:
                raise RuntimeError(f"daemon exited: {(work / 'daemon.log').read_text()[-2000:]}")
            if any(r.ok for r in session.get("semslam/v1/stats", timeout=1.0)):
                break
            time.sleep(0.2)
        out, times = [], []
        for p in query_files:
            data = p.read_bytes()
            t = time.perf_counter()
            replies = list(session.get(f"{LOOKUP_KEY}?k=1", payload=data, timeout=30.0))
            times.append(time.perf_counter() - t)
            body = None
            for r in replies:
                if r.ok:
                    body = json.loads(r.ok.payload.to_bytes())
                else:
                    raise RuntimeError(f"lookup failed: {r.err.payload.to_string()}")
            out.append(body["candidates"][0] if body and body["candidates"] else None)
        return out, np.asarray(times) * 1e3
    finally:
        session.close()
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


def _merge_toml(extra: str, db: Path, port: int) -> str:
    import tomllib

    data = tomllib.loads(extra)
    data.setdefault("storage", {})["database_url"] = f"sqlite:///{db}"
    data.setdefault("zenoh", {})["listen"] = [f"tcp/127.0.0.1:{port}"]
    data.setdefault("http", {})["enabled"] = False
    data.setdefault("daemon", {})["stats_log_interval_s"] = 0

    def val(v):
        return json.dumps(v)

    return "".join(f"[{sec}]\n" + "".join(f"{k} = {val(v)}\n" for k, v in body.items()) for sec, body in data.items())


def lookups_inproc(db: Path, query_files: list[Path], config: str | None):
    from api.query import MapQueries
    from service.config import load_settings
    from service.mapper import Mapper
    from storage import open_map_store

    settings = load_settings(config)
    store = open_map_store(f"sqlite:///{db}", create=False)
    mapper = Mapper(store, settings)
    queries = MapQueries(store, mapper, settings)
    from api.models import LookupQuery

    out, times = [], []
    try:
        for p in query_files:
            data = p.read_bytes()
            t = time.perf_counter()
            res = queries.lookup(LookupQuery(k=1), image=data)
            times.append(time.perf_counter() - t)
            out.append(res.candidates[0].model_dump() if res.candidates else None)
    finally:
        store.close()
    return out, np.asarray(times) * 1e3


def semslam(name, every, transport, config, keep: Path | None):
    map_files, query_files, map_pos, query_pos, truth = protocol(name, every)
    with tempfile.TemporaryDirectory(prefix=f"bench-lookup-{name}-") as tmp:
        work = keep / name if keep else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        db = build_map(work, map_files, config)
        build_s = time.perf_counter() - t0
        pos = source_positions(db, map_files, map_pos)
        if transport == "zenoh":
            got, ms = lookups_zenoh(db, work, query_files, config)
        else:
            got, ms = lookups_inproc(db, query_files, config)
    best = np.array([pos.get(c["frame_id"], -1) if c else -1 for c in got])
    score = np.array([c["score"] if c else -np.inf for c in got], float)
    margin = np.array([c["margin"] if c and c.get("margin") is not None else -np.inf for c in got], float)
    m = revisit_metrics(np.asarray(query_pos), best, score, truth)
    mm = revisit_metrics(np.asarray(query_pos), best, margin, truth)
    return m, mm, ms, build_s, len(map_files), len(query_files)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", default="nordland,corridor", help="comma-separated: nordland, corridor")
    ap.add_argument("--nordland-every", type=int, default=4, help="nordland: every n-th frame of each traversal")
    ap.add_argument("--transport", choices=("zenoh", "inproc"), default="zenoh")
    ap.add_argument("--config", default=None, help="TOML settings for run-sequence and the daemon")
    ap.add_argument("--keep", default=None, help="keep the maps and logs under this folder")
    ap.add_argument("--skip-baselines", action="store_true")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    if not (DATASETS / "corridor" / "sequence.txt").is_file():
        print(f"datasets not found at {DATASETS}")
        return 0
    rows = []
    for name in [s.strip() for s in args.sets.split(",") if s.strip()]:
        every = args.nordland_every if name == "nordland" else 1
        m, mm, ms, build_s, n_map, n_q = semslam(name, every, args.transport, args.config,
                                                 Path(args.keep) if args.keep else None)
        label = f"{name} ({n_map} map / {n_q} queries)"
        rows.append((label, f"semslam ({args.transport})", m,
                     f"by score; lookup p50 {np.percentile(ms, 50):.1f} ms, p99 {np.percentile(ms, 99):.1f} ms; "
                     f"map built in {build_s:.0f} s"))
        rows.append((label, f"semslam ({args.transport})", mm, "by margin (the same lookups)"))
        if not args.skip_baselines:
            proto = protocol(name, every)
            for method, fn in (("HOG (scikit-image)", hog_skimage), ("thumbnail 32x24 pn", thumbnail_pn)):
                bm, bms = baseline(fn, *proto)
                rows.append((label, method, bm, f"{bms:.2f} ms per query (descriptors + brute force)"))
        print(f"{label}: {rows[-4 if not args.skip_baselines else -2][2].summary()}", file=sys.stderr, flush=True)
    print(f"\nsingle-image lookups (k=1), {args.transport}")
    print(f"{'set':<38}{'method':<22}{'R@1':>7}{'R@100%P':>9}{'AUC-PR':>8}  notes")
    for label, method, m, note in rows:
        print(f"{label:<38}{method:<22}{m.recall_at_1:>7.3f}{m.recall_at_100p:>9.3f}{m.auc_pr:>8.3f}  {note}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
