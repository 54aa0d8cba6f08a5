"""Live catch-up (issue 11, items 2-3): a daemon's Mapper follows what another daemon writes to the shared map:
its keyframes become revisit candidates and its words part of one vocabulary, so the second daemon recognises
the first one's places; stats / map info report the map's counts beside the daemon's own."""

from __future__ import annotations

import time

import numpy as np
import pytest

from service.config import load_settings
from service.mapper import Mapper
from storage import open_map_store
from tests.revisit.synth import two_traversals
from tests.storage.conftest import _fresh_schema_url, pg_server  # noqa: F401  (the PostgreSQL fixture)

N = 24


def _settings():
    return load_settings(storage={"frame_sample_every": 1, "keep_last_frames": None},
                         core={"place_threshold": 6.5, "resolver_mode": "thesis"})


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def url(request, tmp_path):
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'map.db'}"
    return _fresh_schema_url(request.getfixturevalue("pg_server"))


def _wait(cond, timeout_s: float = 20.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return cond()


def test_second_daemon_recognises_the_first_ones_places(url):
    frames, truth = two_traversals(N)
    sa, sb = open_map_store(url), open_map_store(url)
    a = Mapper(sa, _settings(), owner="d1")
    b = Mapper(sb, _settings(), owner="d2")
    follower = b.follow(poll_s=0.05)
    try:
        first = [a.process_frame("rA", f, seq=i, stamp=float(i)) for i, f in enumerate(frames[:N])]
        kept = {o.frame_id for o in first if o.frame_id is not None}
        assert _wait(lambda: kept <= set(b.detector.keys)), "daemon 2 never indexed daemon 1's keyframes"
        # one vocabulary: daemon 2 holds daemon 1's words under the same map-wide ids. Words are read before
        # keyframes in a catch-up (map_follow.step), so the last frame's words may come one catch-up after it
        assert _wait(lambda: set(a.detector.vocabulary.ids.tolist()) <= set(b.detector.vocabulary.ids.tolist())), \
            "daemon 2 never learned daemon 1's visual words"
        second = [b.process_frame("rB", f, seq=i, stamp=float(N + i)) for i, f in enumerate(frames[N:])]
        frame_of = {o.frame_id: i for i, o in enumerate(first)}
        places_a = {o.place_id for o in first}
        hits = [(i, o) for i, o in enumerate(second, start=N) if o.revisit is not None]
        assert len(hits) >= N // 2, f"{len(hits)} of {N} frames of robot B recognised as daemon 1's places"
        for i, o in hits:
            assert o.revisit.place_id in places_a and frame_of[o.revisit.frame_id] in truth[i]
        # stored word ids are map-wide: both daemons' keyframes use ids of the one table
        ids, _ = sb.words_after(-1)
        assert len(np.unique(ids)) == len(ids) == len(b.detector.vocabulary)
        assert follower.stats()["keyframes_added"] == len(kept) and follower.stats()["lag_ms"]["count"] == len(kept)
        # the layout channel: daemon 1's ART categories are not daemon 2's
        assert kept <= b._foreign
        info = b.map_info()
        assert info["own"]["owner"] == "d2" and info["own"]["revisits"] == len(hits)
        assert _wait(lambda: b.map_info()["map"].get("frames") == sb.count_frames())
        assert b.map_info()["map"]["places"] == sb.count_places() > info["own"]["places"]
    finally:
        a.close()
        b.close()
        sa.close()
        sb.close()
    # reopened: one map with both traversals, daemon 2's restored index treats daemon 1's rows as foreign
    store = open_map_store(url)
    try:
        m = Mapper(store, _settings(), owner="d2")
        assert store.count_frames() == 2 * N and kept <= m._foreign and len(m.detector) == 2 * N
        m.close()
    finally:
        store.close()


def test_keyframes_another_process_deleted_are_forgotten(tmp_path):
    """Another daemon's retention (or `prune`) deleted keyframes this daemon indexed: found when a candidate is
    loaded for verification, they are never candidates again."""
    frames, _ = two_traversals(N)
    url = f"sqlite:///{tmp_path / 'map.db'}"
    store = open_map_store(url)
    m = Mapper(store, _settings(), owner="d1")
    try:
        out = [m.process_frame("rA", f, seq=i, stamp=float(i)) for i, f in enumerate(frames[:N])]
        other = open_map_store(url)
        try:
            deleted = set(other.prune(0))  # keeps each place's reference frame only
        finally:
            other.close()
        assert deleted and deleted <= {o.frame_id for o in out}
        victim = sorted(deleted)[0]
        assert m._load_keyframe(victim) is None and victim in m._gone
        m.process_frame("rA", frames[N], seq=N, stamp=float(N))
        assert m.detector.index._removed[m.detector.row_of(victim)] and victim not in m._place_of
    finally:
        m.close()
        store.close()


def test_a_localizing_daemon_follows_the_mapping_one(tmp_path):
    """A read-only (localize mode) Mapper beside a mapping daemon: every keyframe the other writes, whatever its
    owner name, becomes a candidate of its lookups."""
    frames, _ = two_traversals(N)
    url = f"sqlite:///{tmp_path / 'map.db'}"
    sw = open_map_store(url)
    writer = Mapper(sw, _settings())  # owner default
    sr = open_map_store(url, read_only=True)
    reader = Mapper(sr, _settings())  # owner default too: it writes nothing, so nothing is its own
    reader.follow(poll_s=0.05)
    try:
        out = [writer.process_frame("rA", f, seq=i, stamp=float(i)) for i, f in enumerate(frames[:N])]
        kept = {o.frame_id for o in out if o.frame_id is not None}
        assert _wait(lambda: kept <= set(reader.detector.keys))
        got = reader.lookup(image=frames[N + 5], k=3)
        assert got and got[0].frame_id in kept
    finally:
        writer.close()
        reader.close()
        sw.close()
        sr.close()


def test_keyframes_written_between_restore_and_follow_are_caught_up(tmp_path):
    frames, _ = two_traversals(N)
    url = f"sqlite:///{tmp_path / 'map.db'}"
    sa, sb = open_map_store(url), open_map_store(url)
    a = Mapper(sa, _settings(), owner="d1")
    b = Mapper(sb, _settings(), owner="d2")  # restored now, follows only later
    try:
        out = [a.process_frame("rA", f, seq=i, stamp=float(i)) for i, f in enumerate(frames[:6])]
        b.follow(poll_s=0.05)  # nobody writes any more: the first step still reads what came since the restore
        assert _wait(lambda: {o.frame_id for o in out} <= set(b.detector.keys))
    finally:
        a.close()
        b.close()
        sa.close()
        sb.close()
