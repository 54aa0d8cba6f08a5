"""The thesis profile against the service profile on the same simulated tours: what each choice buys.

    .venv/bin/python benchmarks/bench_profiles.py [--seeds 0 1] [--frames 322] [--size 640x480]

Both profiles (``[core] profile = "service"`` / ``"thesis"``, everything else at its defaults, every frame kept as
a keyframe), and each with one choice of the other (``VARIANTS``, ``--variants`` picks columns), run through the
daemon's Mapper (patch signatures -> online Fuzzy ART -> descriptor -> location resolver -> revisit detection ->
in-memory SQLite map), frame by frame side by side, on the same rendered frames: the thesis' first corridor stream
had 322 frames at 640x480 (thesis 5.1) and gave 20 categories. Printed per column and seed:

* ART categories after the tour; and what the thesis' own ART would have made of the same signatures: Garrett's
  ``ART_Learn`` (the toolbox thesis 4.1.4 used) retrained on every signature to convergence (up to 100 epochs);
* clusters per frame (size >= 2) and the patches they cover (of 40);
* the similarity score: its minimum and the frames scoring below the resolver's threshold (thesis 7.1: none below
  5.0 on its stream; the service profile's category resolver scores another FIS, threshold 3.6);
* places vs the tour's area changes (a new place within 3 frames of a change / changes, spurious places per
  100 frames, places);
* revisits against the simulator's ground truth (recall@1, recall at 100% precision, AUC-PR of the best candidate
  per frame; claimed revisits right / claimed);
* patch memory (``[core] memory_candidates``): categories with a long-term record, patches per frame that
  reconstruct grey, and how many records are the member closest to the category's final mean (brute force over
  every member), also for other candidate counts fed the same frames; the pixel bytes the candidates and the
  records hold;
* median Mapper ms per frame, and the patch signatures alone (per-patch Tamura costs more: a mosaic of patches
  each reflected by 32 pixels is ~2.6x the pixels of the reflected frame).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from semslam_core.fuzzy_art import FuzzyART  # noqa: E402
from semslam_core.patch_grid import patch_view, to_bgr_uint8  # noqa: E402
from semslam_core.patch_memory import PatchMemory  # noqa: E402
from semslam_core.patch_signature import patch_signatures  # noqa: E402
from semslam_core.semantic_descriptor import SemanticDescriptor  # noqa: E402
from service.config import load_settings  # noqa: E402
from service.evaluation import revisit_metrics  # noqa: E402
from service.mapper import Mapper  # noqa: E402
from simulator import (  # noqa: E402
    area_changes,
    build_world,
    ground_truth_revisits,
    make_tour,
    parse_size,
    render,
    segmentation_scores,
)
from simulator.writer import NOISE_SIGMA, REVISIT_DISTANCE, REVISIT_HEADING_DEG, REVISIT_MIN_SEPARATION  # noqa: E402
from storage import open_map_store  # noqa: E402

#: column -> [core] settings: the two profiles, and each with one choice of the other, to see what a choice buys
VARIANTS: dict[str, dict] = {
    "service": {},
    "thesis": {"profile": "thesis"},
    "thesis, category resolver": {"profile": "thesis", "resolver_mode": "category"},
    "service, per-patch Tamura": {"tamura_scope": "patch"},
}
EXTRA_CANDIDATES = (1, 4, 20)
GARRETT_EPOCHS = 100


class ProfileRun:
    """One profile's Mapper over the tour, plus the per-frame records the figures need."""

    def __init__(self, core: dict):
        self.settings = load_settings(None, core=dict(core),
                                      storage={"frame_sample_every": 1, "keep_last_frames": None})
        self.store = open_map_store("sqlite://")
        self.mapper = Mapper(self.store, self.settings)
        grid = self.mapper.core.grid
        self.grid = grid
        self.memories = {k: PatchMemory(k) for k in EXTRA_CANDIDATES}
        self.new_places: list[int] = []
        self.similarity: list[float] = []
        self.clusters: list[int] = []
        self.covered: list[int] = []
        self.grey: list[int] = []
        self.ms: list[float] = []
        self.sig_ms: list[float] = []
        self.claims: dict[int, int] = {}
        self.best: list[tuple[int, int, float]] = []
        self.signatures: list[np.ndarray] = []
        self.grids: list[np.ndarray] = []
        self.index_of: dict[int, int] = {}

    def step(self, i: int, img: np.ndarray) -> None:
        t0 = time.perf_counter()
        out = self.mapper.process_frame("sim", img, i, float(i))
        self.ms.append((time.perf_counter() - t0) * 1e3)
        if out.frame_id is not None:
            self.index_of[out.frame_id] = i
        if out.new_place:
            self.new_places.append(i)
        self.similarity.append(out.similarity)
        if out.revisit is not None:
            self.claims[i] = self.index_of.get(out.revisit.frame_id, -1)
        top = max(out.candidates, key=lambda c: c.score, default=None)
        self.best.append((i, -1 if top is None else self.index_of.get(top.frame_id, -1),
                          -np.inf if top is None else top.score))
        rec = self.store.get_frame(out.frame_id, vectors=False, thumbnail=False)
        grid = np.asarray(rec.category_grid)
        desc = SemanticDescriptor.from_dict(rec.descriptor)
        self.clusters.append(len(desc.clusters))
        self.covered.append(sum(c.size for c in desc.clusters))
        self.grey.append(self.mapper.memory.grey_patches(grid))
        self.grids.append(grid.reshape(-1))
        t1 = time.perf_counter()
        signature = patch_signatures(img, self.grid, self.mapper.core.signature)  # as the mapper computed them
        self.sig_ms.append((time.perf_counter() - t1) * 1e3)
        self.signatures.append(signature)
        used = {c.category for c in desc.clusters}
        patches = patch_view(to_bgr_uint8(img), self.grid)
        for mem in self.memories.values():
            mem.update(grid, signature, patches, i, used=used)

    def close(self) -> None:
        self.mapper.close()
        self.store.close()


def closest_to_final_mean(grids, signatures, memory: PatchMemory) -> tuple[int, int]:
    """(records that are the member closest to the category's final mean, records)."""
    cats = np.concatenate(grids)
    sig = np.concatenate(signatures)
    hit = total = 0
    for rec in memory.records():
        members = sig[cats == rec.category]
        mean = members.mean(axis=0)
        d = np.sqrt(((members - mean) ** 2).sum(axis=1))
        total += 1
        hit += bool(np.sqrt(((rec.signature - mean) ** 2).sum()) <= d.min() + 1e-12)
    return hit, total


def records_bytes(memory: PatchMemory) -> int:
    return sum(r.pixels.nbytes for r in memory.records())


def garrett_categories(signatures, vigilance: float, alpha: float, beta: float) -> tuple[int, int]:
    """Categories and epochs of Garrett's ART_Learn on all signatures: epochs over the data in order until an
    epoch changes no weight (at most 100). (Its vigilance test is ``match > rho``; ours ``>=``: equal only on
    ties, which continuous signatures do not hit.)"""
    data = np.concatenate(signatures)
    art = FuzzyART(data.shape[1], vigilance, alpha, beta)
    for epoch in range(1, GARRETT_EPOCHS + 1):
        before = art.weights.copy()
        art.learn(data)
        if art.n_categories == len(before) and np.array_equal(art.weights, before):
            return art.n_categories, epoch
    return art.n_categories, GARRETT_EPOCHS


def report(seed: int, frames: int, size: str, runs: dict[str, ProfileRun], tour, world) -> None:
    changes = area_changes(tour)
    gt = ground_truth_revisits(tour, REVISIT_DISTANCE, REVISIT_HEADING_DEG, REVISIT_MIN_SEPARATION)
    truth: dict[int, set[int]] = {}
    for f, m in gt.tolist():
        truth.setdefault(f, set()).add(m)
    print(f"\nsimulator seed {seed}, {frames} frames at {size}: {len(changes)} area changes, "
          f"{len(truth)} frames with a true revisit")
    rows: dict[str, list[str]] = {}
    for name, r in runs.items():
        core = r.mapper.core
        n_art = r.mapper.pipeline.art.n_categories
        g_cat, g_ep = garrett_categories(r.signatures, core.vigilance, core.alpha, core.beta)
        seg = segmentation_scores(r.new_places, changes, len(tour))
        m = revisit_metrics(np.array([x[0] for x in r.best]), np.array([x[1] for x in r.best]),
                            np.array([x[2] for x in r.best], float), truth)
        right = sum(1 for i, j in r.claims.items() if j in truth.get(i, ()))
        hit, total = closest_to_final_mean(r.grids, r.signatures, r.mapper.memory)
        extra = []
        for k, mem in r.memories.items():
            h, t = closest_to_final_mean(r.grids, r.signatures, mem)
            extra.append(f"k={k}: {h}/{t}")
        sim = np.array(r.similarity[1:])
        thr = core.place_threshold if core.resolver_mode == "thesis" else core.category_threshold
        rows[name] = [
            f"{n_art}", f"{g_cat} ({g_ep} epochs)",
            f"{np.mean(r.clusters):.1f}", f"{np.mean(r.covered):.1f}",
            f"{sim.min():.2f}", f"{int((sim < thr).sum())} (< {thr:g}, {core.resolver_mode})",
            f"{seg['detected']}/{seg['changes']}", f"{seg['spurious_per_100']:.2f}", f"{seg['places']}",
            f"{m.recall_at_1:.3f}", f"{m.recall_at_100p:.3f}", f"{m.auc_pr:.3f}", f"{right}/{len(r.claims)}",
            f"{len(r.mapper.memory)}", f"{np.mean(r.grey):.1f}", f"{hit}/{total}", ", ".join(extra),
            f"{r.mapper.memory.candidate_bytes() / 1e6:.1f} / {records_bytes(r.mapper.memory) / 1e6:.1f}",
            f"{np.median(r.ms):.1f}", f"{np.median(r.sig_ms):.1f}",
        ]
    labels = ["ART categories (online)", "ART_Learn retrained on all (thesis)", "clusters per frame",
              "patches in clusters (of 40)", "min similarity (after frame 0)", "frames below the resolver threshold",
              "area changes with a new place", "spurious places per 100 frames", "places",
              "revisit recall@1", "revisit recall@100%P", "revisit AUC-PR", "claimed revisits right/claimed",
              "categories with a long-term record", "grey patches per reconstructed frame",
              "records closest to the final mean", "  same frames, memory_candidates",
              "patch pixels held: candidates / records MB", "Mapper ms per frame (median)",
              "patch signatures alone (median ms)"]
    names = list(rows)
    print(f"| {'figure':38s} | " + " | ".join(f"{n:>26s}" for n in names) + " |")
    print("|" + "-" * 40 + "|" + "|".join("-" * 28 for _ in names) + "|")
    for i, label in enumerate(labels):
        print(f"| {label:38s} | " + " | ".join(f"{rows[n][i]:>26s}" for n in names) + " |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--frames", type=int, default=322)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS), metavar="NAME",
                    help=f"columns to run (default all: {', '.join(VARIANTS)})")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    size = parse_size(args.size)
    for seed in args.seeds:
        t0 = time.perf_counter()
        world = build_world(seed)
        tour = make_tour(world, args.frames, seed)
        runs = {name: ProfileRun(core) for name, core in VARIANTS.items() if name in args.variants}
        try:
            for i in range(len(tour)):
                img = render(world, tour.x[i], tour.y[i], tour.heading[i], size, noise_sigma=NOISE_SIGMA,
                             rng=np.random.default_rng([seed, i]))
                for r in runs.values():
                    r.step(i, img)
            report(seed, args.frames, args.size, runs, tour, world)
        finally:
            for r in runs.values():
                r.close()
        print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
