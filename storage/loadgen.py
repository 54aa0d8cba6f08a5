"""A synthetic map writer: drives a ``MapStore`` the way the mapper does, as fast as it can.

Used by the crash / concurrency tests and ``benchmarks/bench_storage.py``; also handy by hand:

    python -m storage.loadgen sqlite:///tmp/x.db --robot r1 --seconds 5

Per frame, one transaction: every ``frames_per_place``-th frame starts a new place (reference frame, traversal
edge from the previous place, one more Fuzzy ART category); the other frames are kept as ``sampled`` frames of
the current place. Every frame stores a real semantic descriptor of a random category grid
(``semslam_core.semantic_descriptor.describe``), a 128-d float32 retrieval vector, a JPEG thumbnail, and saves the
ART state and one patch of long-term memory. A restarted writer continues from the stored state: its robot's
last place and sequence number, and the ART state (which must have one category per place of the robot, up
to ``MAX_CATEGORIES``).
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from .records import FrameRecord, StorageError
from .store import MapStore, open_map_store

DIM = 6  # Tamura signature length (thesis 4.1.3)
MAX_CATEGORIES = 300  # a new place adds a Fuzzy ART category until there are this many


def _thumbnail(rng: np.random.Generator) -> bytes:
    import cv2

    base = rng.integers(0, 255, (12, 16, 3), dtype=np.uint8)
    img = cv2.resize(base, (160, 120), interpolation=cv2.INTER_CUBIC)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 70])
    assert ok
    return buf.tobytes()


def _patch_png(rng: np.random.Generator) -> bytes:
    import cv2

    patch = cv2.resize(rng.integers(0, 255, (6, 5), dtype=np.uint8), (80, 96), interpolation=cv2.INTER_LINEAR)
    ok, buf = cv2.imencode(".png", patch)
    assert ok
    return buf.tobytes()


def describe_random(rng: np.random.Generator, n_categories: int) -> tuple[np.ndarray, dict]:
    """A random 5x8 category grid and its real semantic descriptor (thesis 4.1.6)."""
    from semslam_core.semantic_descriptor import describe

    grid = rng.integers(0, n_categories, size=(5, 8))
    return grid, describe(grid).to_dict()


@dataclass
class LoadState:
    robot: str
    owner: str
    seq: int = 0
    place_id: int | None = None
    session_id: int | None = None
    weights: list = field(default_factory=list)
    counts: list = field(default_factory=list)
    places: list[int] = field(default_factory=list)
    edges: list[int] = field(default_factory=list)
    frames: int = 0
    seen_other: int = 0


def resume(store: MapStore, robot: str, owner: str | None = None) -> LoadState:
    """Continue where the robot's last committed frame left off."""
    st = LoadState(robot=robot, owner=owner or robot)
    r = store.robot_state(robot)
    if r is not None:
        st.seq = (r.last_seq or 0) + 1
        st.place_id = r.last_place_id
    art = store.load_art_state(st.owner)
    if art is not None:
        st.weights, st.counts = list(art["weights"]), list(art["counts"])
    with store.write() as w:
        st.session_id = w.begin_session(robot, time.time())
    return st


def write_frame(store: MapStore, st: LoadState, rng: np.random.Generator, *, frames_per_place: int = 4,
                thumbnail: bytes | None = None, patch: bytes | None = None, cross_robot: bool = False,
                pool: list[tuple[np.ndarray, dict]] | None = None) -> int:
    """One processed frame = one transaction. Returns the frame id. ``pool``: (category grid, descriptor) pairs
    to cycle through instead of describing a new random grid per frame (keeps the core out of timings)."""
    if pool:
        grid, descriptor = pool[st.seq % len(pool)]
    else:
        grid, descriptor = describe_random(rng, max(1, len(st.weights)) + 3)
    stamp = time.time()
    new_place = st.place_id is None or st.seq % frames_per_place == 0
    other = None
    if cross_robot and new_place and st.seq % (5 * frames_per_place) == 0:
        g = store.graph()
        g.refresh()
        others = [n for n, d in g.to_networkx().nodes(data=True) if st.robot not in d["robots"]]
        if others:
            other = random.choice(others)
            st.seen_other += 1
    with store.write() as w:
        if new_place:
            prev = st.place_id
            pid = w.add_place(st.robot, stamp)
            fid = w.add_frame(FrameRecord(st.robot, st.seq, stamp, pid, session_id=st.session_id, kind="place",
                                          category_grid=grid, descriptor=descriptor, similarity=8.3066,
                                          vectors={"desc128": rng.random(128, dtype=np.float32).tobytes()},
                                          thumbnail=thumbnail or _thumbnail(rng)))
            w.set_reference_frame(pid, fid)
            edges = []
            if prev is not None:
                edges.append(w.add_edge(prev, pid, "traversal", score=4.0, robot_id=st.robot, stamp=stamp))
            if other is not None:
                edges.append(w.add_edge(pid, other, "revisit", score=7.0, robot_id=st.robot, stamp=stamp))
            if len(st.weights) < MAX_CATEGORIES:
                weights, counts = st.weights + [rng.random(2 * DIM).tolist()], st.counts + [1]
            else:
                weights, counts = st.weights, st.counts
        else:
            pid = st.place_id
            w.touch_place(pid, stamp, robot_id=st.robot)
            fid = w.add_frame(FrameRecord(st.robot, st.seq, stamp, pid, session_id=st.session_id, kind="sampled",
                                          category_grid=grid, descriptor=descriptor, similarity=6.5,
                                          vectors={"desc128": rng.random(128, dtype=np.float32).tobytes()},
                                          thumbnail=thumbnail or _thumbnail(rng)))
            edges = []
            weights, counts = list(st.weights), list(st.counts)
            if counts:
                k = int(rng.integers(len(counts)))
                counts[k] += 1
                weights[k] = [min(a, b) for a, b in zip(weights[k], rng.random(2 * DIM).tolist(), strict=True)]
        w.save_art_state({"version": 1, "dim": DIM, "vigilance": 0.885, "alpha": 1e-6, "beta": 1.0,
                          "weights": weights, "counts": counts}, owner=st.owner)
        cat = int(rng.integers(len(counts))) if counts else 0
        w.upsert_patch(cat, rng.random(DIM), patch or _patch_png(rng), distance=float(rng.random()),
                       source_frame_id=fid, owner=st.owner)
    # committed: only now does the in-memory state move on
    st.weights, st.counts = weights, counts
    if new_place:
        st.places.append(pid)
        st.edges.extend(edges)
    st.place_id = pid
    st.seq += 1
    st.frames += 1
    return fid


def run(url: str, robot: str, seconds: float, *, frames_per_place: int = 4, keep_last: int | None = None,
        cross_robot: bool = False, ready_file: str | None = None, seed: int = 0) -> LoadState:
    store = open_map_store(url, keep_last_frames=keep_last)
    rng = np.random.default_rng(seed)
    thumb, patch = _thumbnail(rng), _patch_png(rng)
    pool = [describe_random(rng, 12) for _ in range(64)]
    st = resume(store, robot)
    t_end = time.monotonic() + seconds
    first = True
    while time.monotonic() < t_end:
        write_frame(store, st, rng, frames_per_place=frames_per_place, thumbnail=thumb, patch=patch,
                    cross_robot=cross_robot, pool=pool)
        if first and ready_file:
            with open(ready_file, "w") as f:
                f.write("ready\n")
            first = False
    with store.write() as w:
        w.end_session(st.session_id)
    store.close()
    return st


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m storage.loadgen", description=__doc__.split("\n\n")[0])
    p.add_argument("url")
    p.add_argument("--robot", default="r1")
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--frames-per-place", type=int, default=4)
    p.add_argument("--keep-last", type=int, default=None)
    p.add_argument("--cross-robot", action="store_true", help="add revisit edges to other robots' places")
    p.add_argument("--ready-file", help="write this file after the first committed frame")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    try:
        st = run(a.url, a.robot, a.seconds, frames_per_place=a.frames_per_place, keep_last=a.keep_last,
                 cross_robot=a.cross_robot, ready_file=a.ready_file, seed=a.seed)
    except StorageError as exc:
        print(f"loadgen: {exc}", file=sys.stderr)
        return 2
    json.dump({"robot": st.robot, "frames": st.frames, "places": st.places, "edges": st.edges,
               "seen_other": st.seen_other}, sys.stdout)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
