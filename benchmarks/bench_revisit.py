"""Revisit detection on real data: semslam (through the Mapper, as the daemon runs it) against two simple
baselines, and lookup timings against 1k / 10k / 100k stored places.

    .venv/bin/python benchmarks/bench_revisit.py                 # corridor + nordland subsample + timings
    .venv/bin/python benchmarks/bench_revisit.py --nordland-frames 0   # nordland in full (7152 frames; slow)
    .venv/bin/python benchmarks/bench_revisit.py --config benchmarks/cross_season.toml   # other settings

Protocol (../shared/datasets/README.md): each frame's best earlier frame outside the recent window (20 frames,
both datasets), scored against revisits.csv (service/evaluation.py). Baselines score every earlier frame by
cosine similarity: (1) 32x24 grey thumbnails, patch-normalised over 4x4 blocks (SeqSLAM-style), (2) HOG: 8x8
pixel cells on the frame resized to 64x48, 9 unsigned orientation bins, 2x2-cell blocks L2-Hys normalised
(numpy; cv2.HOGDescriptor is gone in OpenCV 5). semslam runs with benchmarks/revisit.toml (one configuration
for both sets). Nordland subsample: the first N frames of each traversal (summer 0..N-1, winter 0..N-1), all
frames in between kept, truth restricted to those frames.

Lookup timing: a RetrievalIndex filled with synthetic keyframes (300 visual words of a 20k vocabulary drawn
Zipf-like, a 288-d gradient vector, 80 layout terms); one query = all channels, the fusion and the
recent-window mask, as ``Mapper.lookup`` runs it minus feature extraction and the geometric check.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from service.evaluation import load_truth, revisit_metrics  # noqa: E402

DATASETS = REPO.parent / "shared" / "datasets"
WINDOW = 20


def load(name: str, per_traversal: int | None):
    base = DATASETS / name
    names = [ln.strip() for ln in (base / "sequence.txt").read_text().splitlines() if ln.strip()]
    truth = load_truth(base / "revisits.csv")
    half = len(names) // 2
    if per_traversal and per_traversal < half:
        keep = list(range(per_traversal)) + list(range(half, half + per_traversal))
        pos = {j: i for i, j in enumerate(keep)}
        truth = {pos[f]: {pos[m] for m in ms if m in pos} for f, ms in truth.items() if f in pos}
        truth = {f: ms for f, ms in truth.items() if ms}
        names = [names[j] for j in keep]
    images = [cv2.imread(str(base / n), cv2.IMREAD_COLOR) for n in names]
    return names, images, truth


def thumbnail(img: np.ndarray) -> np.ndarray:
    g = cv2.resize(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), (32, 24), interpolation=cv2.INTER_AREA).astype(np.float32)
    b = g.reshape(6, 4, 8, 4).transpose(0, 2, 1, 3).reshape(6, 8, 16)
    b = (b - b.mean(axis=2, keepdims=True)) / (b.std(axis=2, keepdims=True) + 1e-6)
    v = b.ravel()
    return v / (np.linalg.norm(v) + 1e-9)


def hog(img: np.ndarray) -> np.ndarray:
    g = cv2.resize(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), (64, 48), interpolation=cv2.INTER_AREA).astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=1)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=1)
    mag, ang = cv2.cartToPolar(gx, gy)
    b = np.minimum((np.mod(ang, np.pi) / np.pi * 9).astype(np.int64), 8)
    cy, cx = 6, 8
    cell = (np.arange(48) // 8)[:, None] * cx + (np.arange(64) // 8)[None, :]
    h = np.bincount((cell * 9 + b).ravel(), weights=mag.ravel(), minlength=cy * cx * 9).reshape(cy, cx, 9)
    blocks = np.concatenate([h[:-1, :-1], h[1:, :-1], h[:-1, 1:], h[1:, 1:]], axis=2)  # 2x2 cells, stride 1
    blocks /= np.linalg.norm(blocks, axis=2, keepdims=True) + 1e-6
    blocks = np.minimum(blocks, 0.2)
    blocks /= np.linalg.norm(blocks, axis=2, keepdims=True) + 1e-6
    v = blocks.ravel()
    return v / (np.linalg.norm(v) + 1e-9)


def baseline(images, truth, fn):
    x = np.stack([fn(im) for im in images]).astype(np.float32)
    s = x @ x.T
    n = len(images)
    best = np.full(n, -1)
    score = np.full(n, -np.inf)
    for i in range(WINDOW + 1, n):  # rows of a precomputed matrix: the evaluation, not the method
        j = int(np.argmax(s[i, : i - WINDOW]))
        best[i], score[i] = j, s[i, j]
    return revisit_metrics(np.arange(n), best, score, truth)


def semslam(names, images, truth, config=None):
    from service.config import load_settings
    from service.mapper import Mapper
    from storage import open_map_store

    settings = load_settings(config or REPO / "benchmarks" / "revisit.toml")
    store = open_map_store("sqlite://", keep_last_frames=settings.storage.keep_last_frames)
    mapper = Mapper(store, settings)
    n = len(images)
    best = np.full(n, -1)
    score = np.full(n, -np.inf)
    index_of: dict[int, int] = {}
    t0 = time.perf_counter()
    per_frame = []
    for i, (name, im) in enumerate(zip(names, images, strict=True)):
        t = time.perf_counter()
        out = mapper.process_frame("robot0", im, seq=i, stamp=float(i), source=name)
        per_frame.append(time.perf_counter() - t)
        if out.frame_id is not None:
            index_of[out.frame_id] = i
        if out.candidates:
            c = max(out.candidates, key=lambda c: c.score)
            best[i], score[i] = index_of.get(c.frame_id, -1), c.score
    elapsed = time.perf_counter() - t0
    revisits = mapper.stats["revisits"]
    mapper.close()
    store.close()
    pf = np.asarray(per_frame) * 1e3
    q = max(1, len(pf) // 4)
    return revisit_metrics(np.arange(n), best, score, truth), elapsed, revisits, (np.median(pf[:q]),
                                                                                   np.median(pf[-q:]))


def lookup_timings(sizes=(1_000, 10_000, 100_000), queries=200, seed=0):
    from semslam_core.retrieval_index import Query, RetrievalIndex

    rng = np.random.default_rng(seed)
    zipf = 1.0 / np.arange(1, 20_001) ** 0.8
    zipf /= zipf.sum()
    rows = []
    for n in sizes:
        idx = RetrievalIndex(288)
        words = [rng.choice(20_000, 300, p=zipf) for _ in range(n)]
        layout = [rng.integers(0, 2_000, 80) for _ in range(n)]
        grad = rng.random((n, 288), dtype=np.float32)
        grad /= np.linalg.norm(grad, axis=1, keepdims=True)
        t0 = time.perf_counter()
        idx.bulk_add(["robot0"] * n, list(range(n)), [Query(w, g, la) for w, g, la in zip(words, grad, layout,
                                                                                           strict=True)])
        build = time.perf_counter() - t0
        t_add = []
        for i in range(200):  # incremental adds at this size: per-frame cost as the map grows
            q = Query(rng.choice(20_000, 300, p=zipf), grad[i], rng.integers(0, 2_000, 80))
            t = time.perf_counter()
            idx.add("robot0", n + i, q)
            t_add.append(time.perf_counter() - t)
        times = []
        for _ in range(queries):
            j = int(rng.integers(0, n))
            q = Query(words[j][:250], grad[j], layout[j])
            t = time.perf_counter()
            allowed = idx.allowed("robot0", n + 200, WINDOW)
            idx.query(q, allowed, k=20)
            times.append(time.perf_counter() - t)
        t = np.asarray(times) * 1e3
        rows.append((n, np.percentile(t, 50), np.percentile(t, 99), np.mean(t_add) * 1e3, build))
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nordland-frames", type=int, default=600,
                    help="frames per traversal taken from nordland (0: all 3576 + 3576)")
    ap.add_argument("--skip-datasets", action="store_true")
    ap.add_argument("--skip-timing", action="store_true")
    ap.add_argument("--config", default=None, help="TOML settings for semslam (default: benchmarks/revisit.toml)")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    if not args.skip_datasets:
        if not (DATASETS / "corridor" / "sequence.txt").is_file():
            print(f"datasets not found at {DATASETS}: skipping the accuracy table")
        else:
            table = []
            for name, per in (("corridor", None), ("nordland", args.nordland_frames or None)):
                names, images, truth = load(name, per)
                label = name if per is None else f"{name} ({per}+{per})"
                m, elapsed, revs, (early, late) = semslam(names, images, truth, args.config)
                table.append((label, "semslam", m, f"{elapsed / len(images) * 1e3:.0f} ms/frame "
                              f"(first quarter {early:.0f}, last {late:.0f}); {revs} revisits declared"))
                table.append((label, "thumbnail 32x24 pn", baseline(images, truth, thumbnail), ""))
                table.append((label, "HOG 64x48", baseline(images, truth, hog), ""))
            print(f"\nrevisits (best earlier frame outside a {WINDOW}-frame window)")
            print(f"{'dataset':<22}{'method':<20}{'R@1':>7}{'R@100%P':>9}{'AUC-PR':>8}  notes")
            for label, method, m, note in table:
                print(f"{label:<22}{method:<20}{m.recall_at_1:>7.3f}{m.recall_at_100p:>9.3f}{m.auc_pr:>8.3f}  {note}")
    if not args.skip_timing:
        print("\nlookup against N stored places (synthetic descriptors; 200 queries)")
        print(f"{'N':>8}{'p50 ms':>9}{'p99 ms':>9}{'add ms':>9}{'build s':>9}")
        for n, p50, p99, add, build in lookup_timings():
            print(f"{n:>8}{p50:>9.2f}{p99:>9.2f}{add:>9.3f}{build:>9.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
