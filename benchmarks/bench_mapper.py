"""Mapper benchmark: ``Mapper.process_frame`` and ``Mapper.lookup`` on simulator frames, default settings, against
an ORB yardstick measured in the same process on the same frames.

Frames of a simulated tour (``simulator.iter_frames``) are rendered and JPEG-encoded (quality 90, as a robot
publishes them) before timing; the mapper writes a fresh SQLite map in a temporary folder (the daemon's default
storage). OpenCV, BLAS and faiss run on one thread each. Sections (each prints its goal, met or not):

* ``stages``: per 640x480 frame, p50 / p90 ms of each stage: decode (``cv2.imdecode`` of the JPEG), prepare
  (patch signatures, ORB, gradient grid, thumbnail, vocabulary snapshot search: outside the lock), describe (Fuzzy
  ART + semantic descriptor), vectors (visual words), revisit (index query + verification + filter), store
  (database + memories), total = decode + ``process_frame`` wall time. Yardstick: one OpenCV ORB extraction
  (500 features, defaults) on the same decoded frame, timed right after it (so machine load hits both alike).
  Goal: total <= 3x ORB. Also lookup by JPEG / by frame id p50 / p99 (goal: JPEG p99 <= 2x ORB), and a lookup's
  thread CPU time against ORB's (less sensitive to the shared machine's load than wall time).
* ``growth``: a ``--growth``-frame tour (default 2000): median total of the last 300 frames vs frames 100-399
  (goal <= 1.3x) and RSS growth per stored keyframe between frame 400 and the end (goal <= 5 KB). That raw figure
  includes the bounded keypoint cache (``revisit.cache_size`` keyframes) filling up inside the window; the bytes
  the cache holds at both marks (its numpy arrays' nbytes) and the figure with the cache's growth subtracted are
  printed too (a longer tour's growth once the cache is full; the goal stays on the raw figure).
* ``synthetic``: the same frames through two mappers, one on an empty map and one whose retrieval index also
  holds ``--synthetic`` (default 100k) synthetic keyframes (another robot; 300 Zipf-drawn visual words, a random
  unit gradient vector, 80 layout terms and a hog vector each, the hog mixed from two frames of another simulated
  tour plus noise), frames alternating between the two: the added median ms per
  frame (goal <= 2 ms); and the retrieval index query alone at that size, p50 / p99 (goal p99 <= 5 ms).
* ``threads`` (not in the default sections): what one process' two mapping threads give over one (the daemon's
  two workers with several robots), on one mapper: ``--frames`` frames of robot ``a`` alone, then two threads
  mapping robots ``b`` and ``c`` at once (the same frames), frames/s and the ratio; then the same with each
  frame's pixel work (``Mapper._prepare`` but the vocabulary search) done beforehand, untimed: the part of a
  frame that two threads cannot overlap (shared state under the mapper lock, Python under the GIL).

    .venv/bin/python benchmarks/bench_mapper.py [--frames 300] [--sizes 640x480] [--lookups 100]
        [--growth 2000] [--synthetic 100000] [--sections stages,growth,synthetic]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from array import array  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

STAGES = ("decode", "prepare", "describe", "vectors", "revisit", "store", "total")
SYNTHETIC_ROBOT = "synthetic"


def _pct(xs, q):
    return float(np.percentile(np.asarray(xs, np.float64), q)) if len(xs) else float("nan")


def _met(ok: bool) -> str:
    return "met" if ok else "NOT met"


def rss_kib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1024


def cache_bytes(detector) -> tuple[int, int]:
    """(entries, bytes) of the detector's bounded keypoint cache: the nbytes of the numpy arrays its entries hold
    (keypoints, ORB descriptors, visual words, the semantic descriptor's relations; not the Python objects)."""
    total = 0
    for feats, words, descriptor in detector._cache.values():
        total += feats.points.nbytes + feats.descriptors.nbytes + np.asarray(words).nbytes
        total += descriptor.relations.nbytes if descriptor is not None else 0
    return len(detector._cache), total


def jpeg_frames(seed: int, frames: int, size: tuple[int, int]) -> list[bytes]:
    from simulator.writer import iter_frames

    return [cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
            for _, img, _, _ in iter_frames(seed, frames, size)]


def decode(b: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR)


def open_mapper(tmp: str, name: str):
    from service import mapper as mapper_mod
    from service.config import load_settings
    from storage import open_map_store

    settings = load_settings(None)
    store = open_map_store(f"sqlite:///{tmp}/{name}.db", keep_last_frames=settings.storage.keep_last_frames,
                           frames_per_transaction=settings.storage.frames_per_transaction)
    return mapper_mod.Mapper(store, settings), store


class Yardstick:
    """One OpenCV ORB extraction, 500 features (OpenCV defaults otherwise), on a decoded frame; ``cpu`` collects
    the thread CPU time of each call."""

    def __init__(self) -> None:
        self.orb = cv2.ORB_create(nfeatures=500)
        self.cpu = array("d")  # (no float object per call: the growth section measures RSS)

    def __call__(self, img: np.ndarray) -> float:
        c, t = time.thread_time(), time.perf_counter()
        self.orb.detectAndCompute(img, None)
        self.cpu.append((time.thread_time() - c) * 1e3)
        return (time.perf_counter() - t) * 1e3


def mapped(mapper, jpegs: list[bytes], orb: Yardstick | None = None, on_frame=None) -> dict[str, np.ndarray]:
    """Every frame decoded + ``process_frame`` (and the yardstick on the same decoded frame, right after). The
    timings go into arrays allocated before the first frame, so the growth section's RSS is the mapper's own."""
    names = (*STAGES, "orb", "cpu")
    timings = {s: np.full(len(jpegs) if s != "orb" or orb is not None else 0, np.nan) for s in names}
    for i, b in enumerate(jpegs):
        c, t = time.thread_time(), time.perf_counter()
        img = decode(b)
        dec = (time.perf_counter() - t) * 1e3
        out = mapper.process_frame("r1", img, i, float(i))
        timings["cpu"][i] = (time.thread_time() - c) * 1e3  # this thread's CPU time: decode + process_frame
        for s in STAGES[1:-1]:
            timings[s][i] = out.timings_ms.get(s, float("nan"))
        timings["decode"][i] = dec
        timings["total"][i] = dec + out.timings_ms["total"]
        if orb is not None:
            timings["orb"][i] = orb(img)
        if on_frame is not None:
            on_frame(i, out)
    return timings


def stages(size: tuple[int, int], frames: int, lookups: int, seed: int) -> None:
    w, h = size
    jpegs = jpeg_frames(seed, frames, size)
    orb = Yardstick()
    with tempfile.TemporaryDirectory() as tmp:
        mapper, store = open_mapper(tmp, "map")
        revisits = []
        t0 = time.perf_counter()
        tm = mapped(mapper, jpegs, orb, lambda i, out: revisits.append(out.revisit is not None))
        wall = time.perf_counter() - t0
        rng = np.random.default_rng(seed)
        by_image, orb_lookup, cpu_image = [], [], []
        for i in rng.integers(0, len(jpegs), size=lookups):
            c, t = time.thread_time(), time.perf_counter()
            img = decode(jpegs[int(i)])
            mapper.lookup(image=img)
            by_image.append((time.perf_counter() - t) * 1e3)
            cpu_image.append((time.thread_time() - c) * 1e3)
            orb_lookup.append(orb(img))
        fids = [int(f) for f in mapper.detector.keys]
        by_id = []
        for i in rng.integers(0, len(fids), size=lookups):
            t = time.perf_counter()
            mapper.lookup(frame_id=fids[int(i)])
            by_id.append((time.perf_counter() - t) * 1e3)
        mapper.close()
        store.close()
    table = "  ".join(f"{s} {_pct(tm[s], 50):.1f}/{_pct(tm[s], 90):.1f}" for s in STAGES)
    print(f"{w}x{h}: ms p50/p90  {table}")
    print(f"{w}x{h}: {len(jpegs) / wall:.1f} frames/s (one thread, wall, ORB yardstick included), "
          f"{len(fids)} keyframes, {sum(revisits)} revisit frames")
    orb50 = _pct(tm["orb"], 50)
    ratio = _pct(tm["total"], 50) / orb50
    print(f"{w}x{h}: ORB yardstick (500 features, same frames) p50 {orb50:.2f} ms; mapper total p50 "
          f"{_pct(tm['total'], 50):.2f} ms = {ratio:.2f}x ORB (goal <= 3x: {_met(ratio <= 3)}); "
          f"mean {np.mean(tm['total']):.2f} ms = {np.mean(tm['total']) / np.mean(tm['orb']):.2f}x")
    orb_cpu = _pct(orb.cpu[: len(jpegs)], 50)
    cpu = _pct(tm["cpu"], 50) / orb_cpu
    print(f"{w}x{h}: thread CPU time p50 {_pct(tm['cpu'], 50):.2f} ms = {cpu:.2f}x ORB's {orb_cpu:.2f} ms (CPU time "
          f"is less sensitive to the machine's load than wall time; goal <= 3x: {_met(cpu <= 3)})")
    lk = _pct(by_image, 99) / _pct(orb_lookup, 50)
    print(f"{w}x{h}: lookup by JPEG (decode included) p50 {_pct(by_image, 50):.1f} p99 {_pct(by_image, 99):.1f} ms "
          f"= {lk:.2f}x ORB p50 {_pct(orb_lookup, 50):.2f} (goal p99 <= 2x: {_met(lk <= 2)}); by frame id p50 "
          f"{_pct(by_id, 50):.1f} p99 {_pct(by_id, 99):.1f} ms")
    orb_lk_cpu = _pct(orb.cpu[len(jpegs):], 50)
    print(f"{w}x{h}: lookup by JPEG thread CPU time p50 {_pct(cpu_image, 50):.1f} p99 {_pct(cpu_image, 99):.1f} ms "
          f"= {_pct(cpu_image, 99) / orb_lk_cpu:.2f}x ORB's {orb_lk_cpu:.2f} ms")


def growth(size: tuple[int, int], frames: int, seed: int) -> None:
    w, h = size
    t = time.perf_counter()
    jpegs = jpeg_frames(seed, frames, size)
    print(f"growth: {len(jpegs)} frames {w}x{h} rendered in {time.perf_counter() - t:.0f} s")
    marks: dict[int, tuple[float, int]] = {}
    cached: dict[int, tuple[int, int]] = {}  # frame -> the keypoint cache's (entries, bytes)
    with tempfile.TemporaryDirectory() as tmp:
        mapper, store = open_mapper(tmp, "growth")
        bound = mapper.detector.config.cache_size

        def mark(i, _out):
            if i in (399, len(jpegs) - 1):
                marks[i] = (rss_kib(), mapper.stats["keyframes"])
                cached[i] = cache_bytes(mapper.detector)

        tm = mapped(mapper, jpegs, Yardstick(), mark)
        words = len(mapper.detector.vocabulary)
        mapper.close()
        store.close()
    total = np.asarray(tm["total"])
    early, late = float(np.median(total[100:400])), float(np.median(total[-300:]))
    orb_early, orb_late = float(np.median(tm["orb"][100:400])), float(np.median(tm["orb"][-300:]))
    r = late / early
    cpu = np.asarray(tm["cpu"])
    c_early, c_late = float(np.median(cpu[100:400])), float(np.median(cpu[-300:]))
    print(f"growth: median total frames 100-399 {early:.2f} ms, last 300 {late:.2f} ms: {r:.2f}x (goal <= 1.3x: "
          f"{_met(r <= 1.3)}); thread CPU time {c_early:.2f} / {c_late:.2f} ms: {c_late / c_early:.2f}x; "
          f"ORB yardstick {orb_early:.2f} / {orb_late:.2f} ms; {words} visual words")
    (rss0, k0), (rss1, k1) = marks[399], marks[len(jpegs) - 1]
    per = (rss1 - rss0) / max(k1 - k0, 1)
    print(f"growth: RSS {rss0 / 1024:.0f} MiB at frame 400 ({k0} keyframes), {rss1 / 1024:.0f} MiB at the end ({k1}): "
          f"{per:.1f} KiB per stored keyframe (goal <= 5 KB: {_met(per * 1.024 <= 5)})")
    (n0, b0), (n1, b1) = cached[399], cached[len(jpegs) - 1]
    fill = (b1 - b0) / 1024 / max(k1 - k0, 1)
    print(f"growth: keypoint cache (bounded: revisit.cache_size {bound} keyframes; its arrays' nbytes) {n0} entries "
          f"{b0 / 1024:.0f} KiB at frame 400, {n1} entries {b1 / 1024:.0f} KiB at the end: {fill:.2f} KiB per stored "
          f"keyframe of the raw figure above, which includes the cache filling to its bound inside the window")
    print(f"growth: RSS per stored keyframe with the keypoint cache's growth between the marks subtracted "
          f"{per - fill:.1f} KiB (not the goal's figure: the growth once the cache is full)")


def synthetic_rows(n: int, vocabulary: int, dim: int, seed: int, hog_basis: np.ndarray | None = None):
    """``n`` synthetic keyframes' retrieval vectors: 300 Zipf-drawn words, a random unit gradient vector, 80 layout
    terms and (``hog_basis``: hog vectors of real frames) a hog vector mixed from two basis rows plus noise."""
    from semslam_core.retrieval_index import Query

    rng = np.random.default_rng(seed)
    zipf = 1.0 / np.arange(1, vocabulary + 1) ** 0.8
    zipf /= zipf.sum()
    words = rng.choice(vocabulary, (n, 300), p=zipf)
    layout = rng.integers(0, 2_000, (n, 80))
    grad = rng.random((n, dim), dtype=np.float32)
    grad /= np.linalg.norm(grad, axis=1, keepdims=True)
    hog = [None] * n
    if hog_basis is not None and len(hog_basis) >= 2:
        basis = np.asarray(hog_basis, np.float32)
        level = np.float32(basis.mean())
        for a in range(0, n, 8192):  # in blocks: bounded temporaries
            b = min(a + 8192, n)
            pick = rng.integers(0, len(basis), (b - a, 2))
            w = rng.random((b - a, 1), dtype=np.float32)
            h = w * basis[pick[:, 0]] + (1 - w) * basis[pick[:, 1]]
            h += level * rng.random(h.shape, dtype=np.float32)
            h /= np.linalg.norm(h, axis=1, keepdims=True)
            hog[a:b] = list(h)
    return [Query(words[i], grad[i], layout[i], hog[i]) for i in range(n)]


def hog_basis(seed: int, frames: int, size: tuple[int, int], config) -> np.ndarray:
    """Hog vectors (``retrieval_descriptor.hog_blocks``) of ``frames`` frames of another simulated tour (seed
    ``seed``): real structure for the synthetic keyframes' hog rows, none a copy of the measured frames."""
    from semslam_core.retrieval_descriptor import hog_blocks

    vs = [hog_blocks(decode(b), config) for b in jpeg_frames(seed, frames, size)]
    return np.stack([v for v in vs if v is not None])


def synthetic(size: tuple[int, int], frames: int, n: int, seed: int) -> None:
    w, h = size
    jpegs = jpeg_frames(seed, frames, size)
    with tempfile.TemporaryDirectory() as tmp:
        empty, s0 = open_mapper(tmp, "empty")
        big, s1 = open_mapper(tmp, "big")
        det = big.detector
        dim = det.index.gradient.dim
        t = time.perf_counter()
        basis = hog_basis(seed + 1, 100, size, det.config.features) if det.index.hog is not None else None
        rows = synthetic_rows(n, det.config.max_words, dim, seed, basis)
        # keys that are no stored frame: never a place, no geometric check (the loader finds nothing)
        det.restore([SYNTHETIC_ROBOT] * n, list(range(n)), list(range(-1, -n - 1, -1)), rows)
        print(f"synthetic: {n} keyframes added to the index in {time.perf_counter() - t:.0f} s")
        rng = np.random.default_rng(seed)
        q_ms, q_cpu = [], []
        for _ in range(200):  # the index query alone at this size (as Mapper.lookup runs it)
            q = rows[int(rng.integers(0, n))]
            c, t = time.thread_time(), time.perf_counter()
            det.index.query(q, det.index.allowed("r1", 0, det.config.recent_window), k=det.config.retrieve_k)
            q_ms.append((time.perf_counter() - t) * 1e3)
            q_cpu.append((time.thread_time() - c) * 1e3)
        del rows
        a, b, ca, cb = [], [], [], []
        for i, jpg in enumerate(jpegs):  # alternate so that machine load hits both alike
            for mapper, acc, cpu in ((empty, a, ca), (big, b, cb)):
                c, t = time.thread_time(), time.perf_counter()
                mapper.process_frame("r1", decode(jpg), i, float(i))
                acc.append((time.perf_counter() - t) * 1e3)
                cpu.append((time.thread_time() - c) * 1e3)
        for m, s in ((empty, s0), (big, s1)):
            m.close()
            s.close()
    skip = min(50, len(a) // 4)
    ma, mb = float(np.median(a[skip:])), float(np.median(b[skip:]))
    print(f"synthetic: {w}x{h} median ms per frame: empty map {ma:.2f}, +{n} keyframes {mb:.2f}: adds "
          f"{mb - ma:.2f} ms (goal <= 2 ms: {_met(mb - ma <= 2)}); thread CPU {np.median(ca[skip:]):.2f} / "
          f"{np.median(cb[skip:]):.2f} ms: adds {np.median(cb[skip:]) - np.median(ca[skip:]):.2f} ms")
    p99 = _pct(q_ms, 99)
    print(f"synthetic: retrieval index query at {n} keyframes p50 {_pct(q_ms, 50):.2f} p99 {p99:.2f} ms "
          f"(goal p99 <= 5 ms: {_met(p99 <= 5)}); thread CPU p50 {_pct(q_cpu, 50):.2f} p99 {_pct(q_cpu, 99):.2f} ms")


def threads(size: tuple[int, int], frames: int, seed: int) -> None:
    import dataclasses
    import threading

    images = [decode(b) for b in jpeg_frames(seed, frames + 20, size)]
    for mode in ("whole frame", "pixel work done beforehand"):
        with tempfile.TemporaryDirectory() as tmp:
            mapper, store = open_mapper(tmp, "threads")
            if mode != "whole frame":
                own = mapper._prepare
                done = {id(im): own(im, thumbnail=True, words=True) for im in images}

                def prepared(image, thumbnail, words=False, signatures=True, done=done, mapper=mapper):
                    p = done[id(image)]  # the vocabulary search stays: it depends on the words so far
                    voc = mapper.detector.vocabulary
                    return dataclasses.replace(p, nearest=voc.snapshot_nearest(p.features.descriptors)
                                               if len(p.features) else None)

                mapper._prepare = prepared
            for i in range(20):  # warm: vocabulary, index, caches
                mapper.process_frame("warm", images[i], i, float(i))

            def run(robot: str, mapper=mapper) -> None:
                for i, im in enumerate(images[20:]):
                    mapper.process_frame(robot, im, i, float(i))

            t = time.perf_counter()
            run("a")
            one = frames / (time.perf_counter() - t)
            pair = [threading.Thread(target=run, args=(r,)) for r in ("b", "c")]
            t = time.perf_counter()
            for th in pair:
                th.start()
            for th in pair:
                th.join()
            two = 2 * frames / (time.perf_counter() - t)
            mapper.close()
            store.close()
        print(f"threads ({mode}): 1 thread {one:.1f} frames/s ({1e3 / one:.1f} ms per frame), 2 threads {two:.1f} "
              f"frames/s: {two / one:.2f}x; load {os.getloadavg()[0]:.1f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300, help="frames of the stages / synthetic sections")
    ap.add_argument("--sizes", default="640x480", help="frame sizes of the stages section, e.g. 640x480,320x240")
    ap.add_argument("--lookups", type=int, default=100)
    ap.add_argument("--growth", type=int, default=2000, help="frames of the growth tour (640x480)")
    ap.add_argument("--synthetic", type=int, default=100_000, help="synthetic keyframes of the synthetic section")
    ap.add_argument("--sections", default="stages,growth,synthetic", help="also: threads")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    try:
        import faiss

        faiss.omp_set_num_threads(1)
    except ImportError:
        pass
    sections = set(args.sections.split(","))
    print(f"bench_mapper: simulator frames (seed {args.seed}) as JPEG q90, default settings, 1 thread; "
          f"load {os.getloadavg()[0]:.1f}")
    if "stages" in sections:
        for text in args.sizes.split(","):
            w, h = (int(v) for v in text.lower().split("x"))
            stages((w, h), args.frames, args.lookups, args.seed)
    if "growth" in sections:
        growth((640, 480), args.growth, args.seed)
    if "synthetic" in sections:
        synthetic((640, 480), args.frames, args.synthetic, args.seed)
    if "threads" in sections:
        threads((640, 480), args.frames, args.seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
