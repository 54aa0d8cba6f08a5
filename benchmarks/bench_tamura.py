"""Benchmark of the Tamura patch signatures (thesis 4.1.3): the fused numba kernels (semslam_core.tamura_kernels)
against the OpenCV implementation they replaced (semslam_core.tamura_opencv), in one run on the same frames.

    nice -n 5 .venv/bin/python benchmarks/bench_tamura.py [--frames 150] [--scope frame] [--seed 0]

Simulator frames at 640x480, JPEG q90 and decoded before timing (as ``bench_mapper``). Prints:

* the first call of each kernel (numba compiles it, a few seconds, or loads it from its cache, ~0.1 s);
* that the signatures are identical for every frame (old vs new, ``patch_signatures`` with the default
  configuration and the given scope), else exits 1;
* thread CPU ms per frame (p50 / p10), old and new alternating frame by frame: coarseness, direction counts,
  contrast, the whole ``patch_signatures`` (grey conversion and calibration included);
* throughput over all frames on 1 thread and on 2 threads (each thread half the frames), of ``patch_signatures``
  and of the three features alone, with the cores the 2 threads kept busy (process CPU / wall): the kernels hold
  no GIL, so 2 threads approach 2x on 2 free cores; the OpenCV version re-takes the GIL between its ~35 calls.

OpenCV runs on one thread (``cv2.setNumThreads(1)``), as in the daemon. Give the load average with the figures.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.bench_mapper import decode, jpeg_frames  # noqa: E402
from semslam_core import patch_signature as ps  # noqa: E402
from semslam_core import tamura_kernels as tk  # noqa: E402
from semslam_core import tamura_opencv as ref  # noqa: E402
from semslam_core.patch_grid import PatchGrid  # noqa: E402

cv2.setNumThreads(1)
GRID = PatchGrid()


def old_signatures(frame: np.ndarray, grid: PatchGrid, config: ps.SignatureConfig) -> np.ndarray:
    """``patch_signatures`` (Tamura channel) as it was: OpenCV coarseness, contrast and direction counts."""
    g = ps.grey_u8(frame)
    hist = ps.normalised_histograms(ref.direction_counts(g, grid, config.tamura_scope))
    raw = np.stack([ref.coarseness(g, grid, config.tamura_scope), ref.contrast(g, grid),
                    ps.directionality_from_histograms(hist, config.directionality)], axis=1)
    return np.ascontiguousarray(ps.calibrate(raw, config.calibration), dtype=np.float64)


def _cpu_ms(fn, *args) -> float:
    c = time.thread_time()
    fn(*args)
    return (time.thread_time() - c) * 1e3


def _throughput(fn, frames, threads: int) -> tuple[float, float]:
    """(frames per second of ``fn`` over all ``frames`` split over ``threads`` threads (wall), the process' CPU time
    over that wall time: how many cores the threads kept busy at once, at most ``threads``)."""
    parts = [frames[i::threads] for i in range(threads)]
    workers = [threading.Thread(target=lambda p=p: [fn(f) for f in p]) for p in parts]
    w, c = time.perf_counter(), time.process_time()
    for t in workers:
        t.start()
    for t in workers:
        t.join()
    wall = time.perf_counter() - w
    return len(frames) / wall, (time.process_time() - c) / wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--scope", choices=ps.TAMURA_SCOPES, default="frame")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    config = ps.SignatureConfig(tamura_scope=args.scope)
    print(f"bench_tamura: {args.frames} simulator frames 640x480 (seed {args.seed}), scope {args.scope}, "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    frames = [decode(b) for b in jpeg_frames(args.seed, args.frames, (640, 480))]
    greys = [ps.grey_u8(f) for f in frames]
    ph, pw = GRID.patch_shape(greys[0].shape)

    g = greys[0]
    for name, call in (("coarseness", lambda: tk.coarseness_sums(g, GRID.rows, GRID.cols, ph, pw, args.scope)),
                       ("direction",
                        lambda: tk.direction_counts(g, GRID.rows, GRID.cols, ph, pw, args.scope)),
                       ("contrast", lambda: tk.contrast_moments(g, GRID.rows, GRID.cols, ph, pw))):
        w, c = time.perf_counter(), time.process_time()
        call()
        print(f"first call of the {name} kernel (numba compile, or load from its cache): "
              f"{time.perf_counter() - w:.2f} s wall, {time.process_time() - c:.2f} s CPU")

    same = sum(np.array_equal(ps.patch_signatures(f, GRID, config), old_signatures(f, GRID, config)) for f in frames)
    print(f"signatures identical (old vs new, bit for bit) on {same} of {len(frames)} frames")

    stages = {
        "coarseness": (lambda g: ref.coarseness(g, GRID, args.scope), lambda g: ps.coarseness(g, GRID, args.scope)),
        "direction counts": (lambda g: ref.direction_counts(g, GRID, args.scope),
                             lambda g: tk.direction_counts(g, GRID.rows, GRID.cols, ph, pw, args.scope)),
        "contrast": (lambda g: ref.contrast(g, GRID), lambda g: ps.contrast(g, GRID)),
    }
    for _ in range(2):  # warm both (buffers, caches)
        for old, new in stages.values():
            old(greys[0]), new(greys[0])
    print(f"\nthread CPU ms per frame, old / new alternating frame by frame (p50, p10 in brackets; load "
          f"{os.getloadavg()[0]:.2f})")
    for name, (old, new) in stages.items():
        t_old, t_new = [], []
        for g in greys:
            t_old.append(_cpu_ms(old, g))
            t_new.append(_cpu_ms(new, g))
        print(f"  {name:24s} old {np.median(t_old):6.2f} ({np.percentile(t_old, 10):5.2f})   new "
              f"{np.median(t_new):6.2f} ({np.percentile(t_new, 10):5.2f})   {np.median(t_old) / np.median(t_new):.2f}x")
    t_old, t_new = [], []
    for f in frames:
        t_old.append(_cpu_ms(old_signatures, f, GRID, config))
        t_new.append(_cpu_ms(ps.patch_signatures, f, GRID, config))
    print(f"  {'patch_signatures':24s} old {np.median(t_old):6.2f} ({np.percentile(t_old, 10):5.2f})   new "
          f"{np.median(t_new):6.2f} ({np.percentile(t_new, 10):5.2f})   {np.median(t_old) / np.median(t_new):.2f}x")

    print(f"\npatch_signatures throughput, frames/s wall (load {os.getloadavg()[0]:.2f})")
    def kernels(i):
        return lambda g: [pair[i](g) for pair in stages.values()]

    runs = (("old patch_signatures", frames, lambda f: old_signatures(f, GRID, config)),
            ("new patch_signatures", frames, lambda f: ps.patch_signatures(f, GRID, config)),
            ("old three features", greys, kernels(0)), ("new three features", greys, kernels(1)))
    for label, data, fn in runs:
        one, _ = _throughput(fn, data, 1)
        two, busy = _throughput(fn, data, 2)
        print(f"  {label:28s} 1 thread {one:6.1f}, 2 threads {two:6.1f} = {two / one:.2f}x "
              f"(2 threads kept {busy:.2f} cores busy)")
    return 0 if same == len(frames) else 1


if __name__ == "__main__":
    raise SystemExit(main())
