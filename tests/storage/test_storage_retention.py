"""Retention: keep each place's reference frame and its last N frames; the map grows with places, not frames."""

from __future__ import annotations

import numpy as np

from storage import FrameRecord, open_map_store


def _add(w, pid, seq, kind="sampled"):
    return w.add_frame(FrameRecord("r1", seq, float(seq), pid, kind=kind, category_grid=np.zeros((5, 8), int),
                                   vectors={"v": bytes([seq % 256]) * 8}, thumbnail=b"jpg"))


def test_policy_at_commit(db_url):
    store = open_map_store(db_url, keep_last_frames=3)
    try:
        with store.write() as w:
            pid = w.add_place("r1", 0.0)
            ref = _add(w, pid, 0, "place")
            w.set_reference_frame(pid, ref)
            w.upsert_patch(1, np.zeros(6), b"png", distance=0.0, source_frame_id=ref)
        pruned = []
        kept = [ref]
        for seq in range(1, 11):
            with store.write() as w:
                fid = _add(w, pid, seq)
                w.upsert_patch(2, np.zeros(6), b"png", distance=0.0, source_frame_id=fid)
            pruned.extend(w.pruned)
            kept.append(fid)
        remaining = sorted(f.id for f in store.frames_of_place(pid))
        assert remaining == sorted([ref, *kept[-3:]])
        assert sorted(pruned) == sorted(set(kept) - set(remaining))
        assert sorted(r[0] for r in store.iter_retrieval_vectors("v")) == remaining  # vectors went with them
        mem = store.load_patch_memory()
        assert mem[1].source_frame_id == ref and mem[2].source_frame_id == kept[-1]
        # a second place is pruned on its own
        with store.write() as w:
            other = w.add_place("r1", 20.0)
            for seq in range(20, 26):
                _add(w, other, seq)
        assert len(store.frames_of_place(other)) == 3  # no reference frame set: just the last 3
        assert len(store.frames_of_place(pid)) == 4
    finally:
        store.close()


def test_prune_everything_later(store):
    with store.write() as w:
        places = [w.add_place("r1", float(i)) for i in range(5)]
        for pid in places:
            ref = _add(w, pid, pid * 100, "place")
            w.set_reference_frame(pid, ref)
            for k in range(1, 8):
                _add(w, pid, pid * 100 + k)
    assert store.stats()["frames"] == 40
    deleted = store.prune(keep_last=2)
    assert len(deleted) == 5 * 5
    assert store.stats()["frames"] == 15
    for pid in places:
        p = store.get_place(pid)
        frames = store.frames_of_place(pid)
        assert p.reference_frame_id in {f.id for f in frames} and len(frames) == 3
    assert store.prune(keep_last=0) and store.stats()["frames"] == 5  # only the reference frames remain


def test_growth_follows_places_not_frames(tmp_path):
    """Same places, 10x the frames per place: with retention the database does not grow 10x."""
    sizes = {}
    for fpp in (4, 40):
        path = tmp_path / f"m{fpp}.db"
        store = open_map_store(f"sqlite:///{path}", keep_last_frames=2)
        seq = 0
        for _ in range(10):
            with store.write() as w:
                pid = w.add_place("r1", float(seq))
                ref = _add(w, pid, seq, "place")
                w.set_reference_frame(pid, ref)
            seq += 1
            for _ in range(fpp - 1):
                with store.write() as w:
                    _add(w, pid, seq)
                seq += 1
        assert store.stats()["frames"] == 10 * 3
        store.close()
        sizes[fpp] = path.stat().st_size
    assert sizes[40] < 1.5 * sizes[4], sizes
