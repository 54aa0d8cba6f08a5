"""Place segmentation by the location resolver, per resolver mode, against the simulator's area changes.

    .venv/bin/python benchmarks/bench_segmentation.py [--seeds 0 1 2] [--frames 400] [--size 320x240]

For each seed the simulated tour runs once through the thesis pipeline (patch signatures -> online Fuzzy ART ->
descriptor; ART learning does not depend on the resolver), and every resolver variant sees the same descriptors
and signatures. Printed per variant: area changes with a new place within 3 frames / changes, spurious places (no
change within 3 frames) per 100 frames, places; against the camera's area (``tour.area``, the issue-7 truth) and
against the area most of the view shows (``view_fractions``). With ../shared/datasets/corridor present (one corridor
traversed twice: few places is right), the places each variant makes there.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from semslam_core.pipeline import CoreConfig, SemanticPipeline  # noqa: E402
from simulator import (  # noqa: E402
    area_changes,
    build_world,
    iter_frames,
    make_tour,
    parse_size,
    segmentation_scores,
    view_fractions,
)

VARIANTS: dict[str, CoreConfig] = {
    "thesis (threshold 5.0)": CoreConfig(resolver_mode="thesis"),
    "thesis (threshold 5.2)": CoreConfig(resolver_mode="thesis", place_threshold=5.2),
    "thesis + hysteresis 3": CoreConfig(resolver_mode="thesis", hysteresis_frames=3),
    "category (default: k=3, 3.6)": CoreConfig(resolver_mode="category"),
    "category, no hysteresis": CoreConfig(resolver_mode="category", hysteresis_frames=1),
    "category, k=2": CoreConfig(resolver_mode="category", hysteresis_frames=2),
    "category, k=4": CoreConfig(resolver_mode="category", hysteresis_frames=4),
    "category, threshold 4.0": CoreConfig(resolver_mode="category", category_threshold=4.0),
    "category, threshold 3.2": CoreConfig(resolver_mode="category", category_threshold=3.2),
    "category + layout rules (1.0)": CoreConfig(resolver_mode="category", layout_weight=1.0),
}


def run_variants(frames, configs: dict[str, CoreConfig]) -> tuple[dict[str, list[int]], dict[str, float]]:
    """New-place frame indices and median ms per ``update`` per variant; one description pass shared by all."""
    pipe = SemanticPipeline(CoreConfig())
    resolvers = {name: cfg.make_resolver() for name, cfg in configs.items()}
    new: dict[str, list[int]] = {name: [] for name in configs}
    ms: dict[str, list[float]] = {name: [] for name in configs}
    for i, img in enumerate(frames):
        d = pipe.describe_frame(img)
        for name, r in resolvers.items():
            t0 = time.perf_counter()
            decision = r.update(d.descriptor, d.signatures)
            ms[name].append((time.perf_counter() - t0) * 1e3)
            if decision.new_place:
                new[name].append(i)
    return new, {name: float(np.median(v)) for name, v in ms.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--datasets", default=str(Path(__file__).resolve().parents[2] / "shared" / "datasets"))
    args = ap.parse_args()
    cv2.setNumThreads(1)
    size = parse_size(args.size)
    for seed in args.seeds:
        t0 = time.perf_counter()
        new, ms = run_variants((img for _i, img, _t, _w in iter_frames(seed, args.frames, size)), VARIANTS)
        world = build_world(seed)
        tour = make_tour(world, args.frames, seed)
        cam, view = area_changes(tour), area_changes(view_fractions(world, tour).argmax(axis=1))
        print(f"\nsimulator seed {seed}, {args.frames} frames at {args.size}: {len(cam)} area changes "
              f"({time.perf_counter() - t0:.0f} s)")
        print(f"{'variant':32s} {'camera area: det/chg  spur/100':>30s} {'view area: det/chg  spur/100':>30s} places"
              "  ms/update")
        for name, frames_new in new.items():
            a = segmentation_scores(frames_new, cam, len(tour))
            b = segmentation_scores(frames_new, view, len(tour))
            print(f"{name:32s} {a['detected']:>13d}/{a['changes']:<3d} {a['spurious_per_100']:>10.2f}"
                  f" {b['detected']:>17d}/{b['changes']:<3d} {b['spurious_per_100']:>8.2f} {a['places']:>7d}"
                  f" {ms[name]:>10.3f}")
    seq = Path(args.datasets) / "corridor" / "sequence.txt"
    if seq.exists():
        paths = [seq.parent / ln.strip() for ln in seq.read_text().splitlines() if ln.strip()]
        new, _ms = run_variants((cv2.imread(str(p), cv2.IMREAD_COLOR) for p in paths), VARIANTS)
        print(f"\ncorridor ({len(paths)} frames, one corridor traversed twice): places per variant")
        for name, frames_new in new.items():
            more = " ..." if len(frames_new) > 12 else ""
            print(f"{name:32s} {len(frames_new):>4d}   new places at {frames_new[:12]}{more}")
    else:
        print(f"\n(no corridor dataset at {seq.parent}: skipped)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
