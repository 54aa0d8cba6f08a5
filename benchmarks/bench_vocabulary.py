"""The visual vocabulary's cost per frame: ``snapshot_nearest`` (outside the mapper lock) + ``quantize(prior=...)``
(under it), as ``Mapper`` runs them, on the ORB descriptors of the simulated tour, default settings (300
features, 40 bits, 20k words), against faiss' binary flat search (k=1, the former search and the kernel's
oracle; its index built untimed) of the same descriptors over the same words, in the same process, frames
alternating which runs first.

    .venv/bin/python benchmarks/bench_vocabulary.py [--frames 400] [--seed 0] [--size 640x480]

Printed: thread CPU ms per frame (mean / median) while the vocabulary grows and once it is full, for the
vocabulary and for the faiss flat search alone; whether every frame's nearest words equal faiss' (they must);
the ORB extraction (the tour's, ``FeatureExtractor.features``) per frame as the yardstick. faiss on one thread.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", default="640x480")
    args = ap.parse_args(argv)
    w, h = (int(x) for x in args.size.split("x"))

    import faiss

    from semslam_core.retrieval_descriptor import FeatureExtractor
    from semslam_core.revisit_detector import RevisitConfig
    from semslam_core.visual_vocabulary import VisualVocabulary
    from simulator.writer import iter_frames

    cfg = RevisitConfig()
    ext = FeatureExtractor(cfg.features)
    descs, orb = [], []
    for _, img, _, _ in iter_frames(args.seed, args.frames, (w, h)):
        t = time.thread_time()
        descs.append(ext.features(img).descriptors)
        orb.append(time.thread_time() - t)
    voc = VisualVocabulary(cfg.new_word_distance, cfg.max_words)
    voc.snapshot_nearest(descs[0][:1])  # the kernel loaded (compiled or from numba's cache) before timing
    t_voc, t_flat, full_at, same = [], [], None, True
    for i, d in enumerate(descs):
        if not len(d):
            continue
        n = len(voc)

        def run_voc(d=d):
            t = time.thread_time()
            prior = voc.snapshot_nearest(d)
            voc.quantize(d, prior=prior)
            t_voc.append(time.thread_time() - t)
            return prior

        def run_flat(d=d, n=n):  # the words before this frame's (append-only: the same rows after it)
            if not n:
                t_flat.append(float("nan"))
                return None
            index = faiss.IndexBinaryFlat(256)
            index.add(np.ascontiguousarray(voc.words[:n]))  # built untimed: the search alone is timed
            t = time.thread_time()
            dist, ids = index.search(d, 1)
            t_flat.append(time.thread_time() - t)
            return ids[:, 0], dist[:, 0]

        if i % 2:
            flat = run_flat()
            prior = run_voc()
        else:
            prior = run_voc()
            flat = run_flat()
        if flat is not None:
            same &= bool((prior[0] == flat[0]).all() and (prior[1] == flat[1]).all())
        if full_at is None and len(voc) >= voc.max_words:
            full_at = len(t_voc)
    tv, tf = np.array(t_voc) * 1e3, np.array(t_flat) * 1e3
    load = os.getloadavg()[0]
    print(f"bench_vocabulary: {len(tv)} frames {w}x{h} (seed {args.seed}), {cfg.features.n_features} ORB features, "
          f"new_word_distance {cfg.new_word_distance}, max_words {cfg.max_words}; load {load:.1f}")
    print(f"vocabulary full after {full_at} frames ({len(voc)} words); nearest words equal faiss flat's: {same}")
    for name, sl in (("growing", slice(0, full_at)), ("full", slice(full_at, None)), ("all", slice(None))):
        v, f = tv[sl], tf[sl]
        if not len(v):
            continue
        print(f"{name:8s} vocabulary (snapshot + quantize) mean {np.nanmean(v):.2f} median {np.nanmedian(v):.2f} ms"
              f" | faiss flat search alone mean {np.nanmean(f):.2f} median {np.nanmedian(f):.2f} ms"
              f" | ratio of means {np.nanmean(v) / np.nanmean(f):.2f}")
    print(f"ORB features per frame (yardstick, thread CPU) median {np.median(orb) * 1e3:.2f} ms")
    pairs_same = ratio_test(descs, faiss)
    return 0 if same and pairs_same else 1


def ratio_test(descs: list[np.ndarray], faiss) -> bool:
    """The verification's 2-NN + Lowe's ratio test (``verification.ratio_matches``: ``hamming.two_nearest``)
    against faiss' k=2 flat search (index built and searched, as the verification did before), on each frame
    against the frame 5 before it (a revisit candidate's size), alternating which runs first."""
    from semslam_core.verification import ratio_matches

    t_ours, t_faiss, same = [], [], True
    pairs = [(descs[i], descs[i - 5]) for i in range(5, len(descs)) if len(descs[i]) and len(descs[i - 5]) >= 2]
    ratio_matches(*pairs[0], 0.8)  # compiled / loaded from the cache before timing
    for i, (q, t) in enumerate(pairs):
        def ours(q=q, t=t):
            c = time.thread_time()
            got = ratio_matches(q, t, 0.8)
            t_ours.append(time.thread_time() - c)
            return got

        def flat(q=q, t=t):
            c = time.thread_time()
            index = faiss.IndexBinaryFlat(256)
            index.add(t)
            dist, ids = index.search(q, 2)
            ok = np.flatnonzero((ids[:, 1] >= 0) & (dist[:, 0] < 0.8 * dist[:, 1]))
            t_faiss.append(time.thread_time() - c)
            return ok, ids[ok, 0]

        if i % 2:
            a, b = ours(), flat()
        else:
            b = flat()
            a = ours()
        same &= bool(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]))
    o, f = np.array(t_ours) * 1e3, np.array(t_faiss) * 1e3
    print(f"ratio test (2-NN, {len(pairs)} frame pairs): two_nearest median {np.median(o):.3f} ms | faiss k=2 "
          f"median {np.median(f):.3f} ms | ratio {np.median(o) / np.median(f):.2f}; same pairs: {same}")
    return same


if __name__ == "__main__":
    raise SystemExit(main())
