"""Benchmark of the semslam_core thesis pipeline: ms per frame per stage and in total, category count after N frames.

    .venv/bin/python benchmarks/bench_core.py                 # 640x480 and 160x120, simulator frames
    .venv/bin/python benchmarks/bench_core.py --frames 300 --sizes 640x480
    .venv/bin/python benchmarks/bench_core.py --sequence ../shared/datasets/corridor/sequence.txt   # real frames

Frames come from the procedural indoor simulator (rendered before timing, not timed). One thread: OpenCV and the
BLAS libraries are limited to 1 thread before numpy is imported. Per stage it prints the median and the minimum CPU
time of the calling thread (``time.thread_time``: what one core spends; the minimum is the least disturbed frame on
a shared machine) and the median wall time. The load average is printed too: on a busy machine the CPU figures
grow with cache and core sharing.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from semslam_core import patch_signature as ps  # noqa: E402
from semslam_core.comparison import compare  # noqa: E402
from semslam_core.fuzzy_art import FuzzyART  # noqa: E402
from semslam_core.fuzzy_inference import SimilarityFIS  # noqa: E402
from semslam_core.location_resolver import LocationResolver  # noqa: E402
from semslam_core.patch_grid import PatchGrid, patch_view, to_bgr_uint8  # noqa: E402
from semslam_core.patch_memory import PatchMemory  # noqa: E402
from semslam_core.semantic_descriptor import describe  # noqa: E402

cv2.setNumThreads(1)


def sim_frames(n: int, size: tuple[int, int], seed: int) -> list[np.ndarray]:
    try:
        from simulator import iter_frames
    except ImportError:  # the simulator is part of this repo; fall back to generated textures without it
        rng = np.random.default_rng(seed)
        w, h = size
        return [rng.integers(0, 256, (h, w, 3)).astype(np.uint8) for _ in range(n)]
    return [img for _, img, _, _ in iter_frames(seed=seed, frames=n, size=size)]


class Timer:
    def __init__(self) -> None:
        self.cpu: dict[str, list[float]] = {}
        self.wall: dict[str, list[float]] = {}

    def run(self, name, fn, *args):
        c0, w0 = time.thread_time(), time.perf_counter()
        out = fn(*args)
        self.cpu.setdefault(name, []).append((time.thread_time() - c0) * 1e3)
        self.wall.setdefault(name, []).append((time.perf_counter() - w0) * 1e3)
        return out


def _scale(crs, con, dirn):
    return ps.scale_tamura(np.stack([crs, con, dirn], axis=1))


def _remember(memory, cats, sig, frame, grid, used):
    return memory.update(cats, sig, patch_view(to_bgr_uint8(frame), grid), 0, used=used)


def bench(frames: list[np.ndarray], grid: PatchGrid, warmup: int = 3) -> tuple[Timer, FuzzyART, int, int]:
    art = FuzzyART(3)
    memory = PatchMemory()
    resolver = LocationResolver(5.0, SimilarityFIS())
    t = Timer()
    places = 0
    # warm-up on copies of the first frames (buffers, caches), with a throw-away network
    warm_art = FuzzyART(3)
    for f in frames[:warmup]:
        warm_art.learn(ps.patch_signatures(f, grid))
    for frame in frames:
        c0, w0 = time.thread_time(), time.perf_counter()
        grey = t.run("grey", ps.grey_u8, frame)
        crs = t.run("  coarseness", ps.coarseness, grey, grid)
        con = t.run("  contrast", ps.contrast, grey, grid)
        dirn = t.run("  directionality", ps.directionality, grey, grid)
        sig = t.run("  scale", _scale, crs, con, dirn)
        cats = t.run("fuzzy ART learn", art.learn, sig)
        desc = t.run("clusters + descriptor", describe, cats.reshape(grid.rows, grid.cols))
        decision = t.run("compare + FIS + resolver", resolver.update, desc)
        used = {c.category for c in desc.clusters}
        t.run("patch memory", _remember, memory, cats, sig, frame, grid, used)
        t.cpu.setdefault("TOTAL core step", []).append((time.thread_time() - c0) * 1e3)
        t.wall.setdefault("TOTAL core step", []).append((time.perf_counter() - w0) * 1e3)
        places += decision.new_place
    # comparison + FIS alone (already inside the resolver figure)
    fis = SimilarityFIS()
    d = describe(cats.reshape(grid.rows, grid.cols))
    for _ in range(200):
        t.run("(compare alone)", compare, d, d)
        t.run("(FIS alone)", fis.evaluate, [20.0, 30.0, 40.0])
    return t, art, places, len(memory)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=200, help="frames per size (default 200)")
    ap.add_argument("--sizes", default="640x480,160x120", help="comma-separated WxH list")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sequence", help="a sequence.txt (one image path per line, relative to it) instead of the "
                    "simulator; frames at their own size, up to --frames of them")
    args = ap.parse_args(argv)
    grid = PatchGrid()
    print(f"semslam_core bench: {args.frames} simulator frames per size, grid {grid.cols}x{grid.rows}, "
          f"cv2 threads {cv2.getNumThreads()}, numpy {np.__version__}, OpenCV {cv2.__version__}, "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    if args.sequence:
        seq = Path(args.sequence)
        paths = [seq.parent / ln.strip() for ln in seq.read_text().splitlines() if ln.strip()][: args.frames]
        frames = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in paths]
        if any(f is None for f in frames):
            print(f"could not read {sum(f is None for f in frames)} of {len(frames)} images", file=sys.stderr)
            return 1
        runs = [(f"{seq.parent.name} ({frames[0].shape[1]}x{frames[0].shape[0]})", frames)]
    else:
        runs = []
        for spec in args.sizes.split(","):
            w, h = (int(v) for v in spec.lower().split("x"))
            runs.append((f"{w}x{h}", sim_frames(args.frames, (w, h), args.seed)))
    for label, frames in runs:
        t, art, places, kept = bench(frames, grid)
        print(f"\n{label}: ms per frame (median over {len(frames)} frames)")
        print(f"  {'stage':28s} {'cpu':>8s} {'cpu min':>8s} {'wall':>8s}")
        for name in t.cpu:
            cpu, wall = t.cpu[name], t.wall[name]
            print(f"  {name:28s} {statistics.median(cpu):8.3f} {min(cpu):8.3f} {statistics.median(wall):8.3f}")
        tot = t.cpu["TOTAL core step"]
        print(f"  total cpu ms: mean {statistics.fmean(tot):.3f}, p90 {np.percentile(tot, 90):.3f}")
        print(f"  categories after {len(frames)} frames: {art.n_categories}; places (new reference frames): "
              f"{places}; best-fit patches kept: {kept}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
