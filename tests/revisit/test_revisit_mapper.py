"""service.mapper on generated frames: revisits join existing places, edges, restart, read-only lookup."""

from __future__ import annotations

import numpy as np

from service.config import load_settings
from service.mapper import Mapper
from storage import open_map_store

from .synth import two_traversals

N = 24


def _settings():
    # a high place threshold: the generated route splits into several places
    return load_settings(storage={"frame_sample_every": 1, "keep_last_frames": None},
                         core={"place_threshold": 6.5, "resolver_mode": "thesis"})


def _run(mapper, frames, robot="r1", start=0):
    return [mapper.process_frame(robot, f, seq=start + i, stamp=float(start + i), source=f"f{start + i}")
            for i, f in enumerate(frames)]


def test_second_traversal_revisits_existing_places_without_duplicates(tmp_path):
    frames, truth = two_traversals(N)
    store = open_map_store(f"sqlite:///{tmp_path / 'map.db'}")
    mapper = Mapper(store, _settings())
    out = _run(mapper, frames)
    first, second = out[:N], out[N:]
    assert all(o.revisit is None for o in first)
    places_first = {o.place_id for o in first}
    frame_of = {o.frame_id: i for i, o in enumerate(out) if o.frame_id is not None}
    revisits = [(i, o) for i, o in enumerate(second, start=N) if o.revisit is not None]
    assert len(revisits) >= N // 2
    for i, o in revisits:
        assert frame_of[o.revisit.frame_id] in truth[i]  # the matched stored frame is a true match
        assert o.place_id == o.revisit.place_id and o.place_id in places_first and not o.new_place
        assert o.kind == "revisit"
    n_places = store.stats()["places"]
    assert n_places == len({o.place_id for o in out})  # a revisit never made a place
    kinds = {e.kind for e in store.list_edges()}
    assert "revisit" in kinds and "traversal" in kinds
    revisit_edges = store.list_edges(kind="revisit")
    assert all(e.src != e.dst for e in revisit_edges)
    assert store.robot_state("r1").last_place_id == out[-1].place_id
    mapper.close()
    store.close()


def test_restart_resumes_the_same_map_and_lookup_is_read_only(tmp_path):
    frames, truth = two_traversals(N)
    url = f"sqlite:///{tmp_path / 'map.db'}"
    store = open_map_store(url)
    m1 = Mapper(store, _settings())
    _run(m1, frames[:N])
    n_cats = m1.pipeline.art.n_categories
    n_words = len(m1.detector.vocabulary)
    looked = m1.lookup(image=frames[N + 5], k=3)
    m1.close()
    store.close()

    store = open_map_store(url)
    m2 = Mapper(store, _settings())  # restores ART, vocabulary, index, the robot's current place
    assert m2.pipeline.art.n_categories == n_cats and len(m2.detector.vocabulary) == n_words
    assert len(m2.detector) == N
    assert len(m2.memory) > 0
    before = (store.stats(), store.current_rev())
    again = m2.lookup(image=frames[N + 5], k=3)
    assert [(c.frame_id, c.place_id) for c in again] == [(c.frame_id, c.place_id) for c in looked]
    by_id = m2.lookup(frame_id=again[0].frame_id, k=3)
    assert again[0].frame_id not in [c.frame_id for c in by_id]
    assert (store.stats(), store.current_rev()) == before  # lookup changed nothing
    assert m2.pipeline.art.n_categories == n_cats and len(m2.detector.vocabulary) == n_words
    out = _run(m2, frames[N:], start=N)  # the second traversal after the restart still finds the first
    assert sum(o.revisit is not None for o in out) >= N // 2
    m2.close()
    store.close()


def test_two_robots_share_the_map_and_bad_frames_are_rejected(tmp_path):
    frames, truth = two_traversals(N)
    store = open_map_store("sqlite://")
    mapper = Mapper(store, _settings())
    _run(mapper, frames[:N], robot="a")
    out_b = _run(mapper, frames[N:], robot="b")  # robot b drives robot a's route: revisits of a's places
    assert sum(o.revisit is not None for o in out_b) >= N // 2
    assert {r.robot_id for r in store.list_robots()} == {"a", "b"}
    before = store.stats()
    for bad in (np.zeros((0, 5), np.uint8), np.zeros((10, 10), np.float32), "not an image"):
        try:
            mapper.process_frame("a", bad, seq=999, stamp=0.0)
        except ValueError:
            pass
        else:  # pragma: no cover
            raise AssertionError("bad frame accepted")
    assert store.stats() == before
    mapper.close()


def test_lookup_from_other_threads_while_mapping():
    import threading

    frames, _ = two_traversals(16)
    store = open_map_store("sqlite://")
    mapper = Mapper(store, _settings())
    _run(mapper, frames[:4])
    errors: list[BaseException] = []
    stop = threading.Event()

    def reader():
        try:
            for _ in range(200):  # bounded
                if stop.is_set():
                    break
                for c in mapper.lookup(image=frames[20], k=3):
                    assert c.frame_id is not None
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=reader) for _ in range(2)]
    for t in threads:
        t.start()
    _run(mapper, frames[4:], start=4)
    stop.set()
    for t in threads:
        t.join(timeout=60)
    assert not errors
    assert store.stats()["frames"] == len(frames)
    mapper.close()


def test_two_robots_in_parallel_threads_keep_the_map_consistent(tmp_path):
    """Two robots' frames through process_frame from two threads at once (verification and database writes
    overlap): every frame stored once, each robot's frames in its own order, the index holding exactly the
    stored frames, and the stored ART state / vocabulary equal to the mapper's (writes in decision order)."""
    import threading

    frames, _ = two_traversals(N)
    store = open_map_store(f"sqlite:///{tmp_path / 'map.db'}")
    mapper = Mapper(store, _settings())
    outs: dict[str, list] = {"a": [], "b": []}
    errors: list[BaseException] = []

    lead = threading.Condition()  # b stays LEAD frames behind a, so a's frames are there to revisit (the two
    LEAD = 5                      # threads still overlap: b's frame i runs while a's frame i + LEAD is mapped)

    def drive(robot: str, part: list) -> None:
        try:
            for i, f in enumerate(part):
                if robot == "b":
                    with lead:
                        lead.wait_for(lambda i=i: len(outs["a"]) >= min(N, i + LEAD) or errors, timeout=120)
                outs[robot].append(mapper.process_frame(robot, f, seq=i, stamp=float(i)))
                if robot == "a":
                    with lead:
                        lead.notify_all()
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)
            with lead:
                lead.notify_all()

    threads = [threading.Thread(target=drive, args=("a", frames[:N])),
               threading.Thread(target=drive, args=("b", frames[N:]))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert not errors and all(not t.is_alive() for t in threads)
    assert [o.seq for o in outs["a"]] == list(range(N)) and [o.seq for o in outs["b"]] == list(range(N))
    fids = sorted(o.frame_id for o in outs["a"] + outs["b"])
    assert len(set(fids)) == 2 * N and store.stats()["frames"] == 2 * N
    assert sorted(mapper.detector.keys) == fids
    assert sum(o.revisit is not None for o in outs["b"]) >= 1  # b drives a's route meanwhile
    art = store.load_art_state()
    np.testing.assert_array_equal(np.asarray(art["weights"]), np.asarray(mapper.pipeline.art.to_state()["weights"]))
    ids, words = store.words_after(-1)  # the map's vocabulary table: every word, with the ids the mapper uses
    voc = mapper.detector.vocabulary
    np.testing.assert_array_equal(words, voc.words)
    np.testing.assert_array_equal(ids, voc.ids)
    for robot in ("a", "b"):
        assert store.robot_state(robot).last_place_id == outs[robot][-1].place_id
    mapper.close()


def test_lock_free_preparation_matches_the_pipeline():
    """Mapper._prepare + _describe (signatures and ORB outside the lock) give what describe_frame and
    RevisitDetector.describe give on the same state (the pipeline as oracle)."""
    frames, _ = two_traversals(6)
    mapper = Mapper(open_map_store("sqlite://"), _settings())
    _run(mapper, frames[:4])
    img = frames[5]
    prep = mapper._prepare(img, thumbnail=True)
    mine = mapper._describe(prep.signatures, learn=False)
    ref = mapper.pipeline.describe_frame(img, learn=False)
    np.testing.assert_array_equal(mine.category_grid, ref.category_grid)
    assert mine.descriptor.to_dict() == ref.descriptor.to_dict()
    v = mapper.detector.vectors(prep.features, prep.gradient, mine.category_grid, learn=False)
    w = mapper.detector.describe(img, ref.category_grid, learn=False)
    np.testing.assert_array_equal(v.words, w.words)
    np.testing.assert_allclose(v.gradient, w.gradient)
    np.testing.assert_array_equal(v.layout, w.layout)
    assert prep.thumbnail is not None and prep.thumbnail[:2] == b"\xff\xd8"
    mapper.close()


def test_lookup_skips_the_semantic_description_it_does_not_weigh(monkeypatch):
    """With the default lookup weights (ART layout 0, FIS similarity 0) a lookup by image computes no patch
    signatures, and ranks exactly as the full path (signatures -> ART categories -> layout terms) does."""

    frames, _ = two_traversals(N)
    mapper = Mapper(open_map_store("sqlite://"), _settings())
    assert mapper.rcfg.lookup_weights.layout == 0 and mapper.rcfg.semantic_weight == 0
    _run(mapper, frames[:N])
    img = frames[N + 5]
    prep = mapper._prepare(img, thumbnail=False)
    desc = mapper._describe(prep.signatures, learn=False)
    full = mapper.detector.vectors(prep.features, prep.gradient, desc.category_grid, desc.descriptor, learn=False,
                                   nearest=prep.nearest, hog=prep.hog)
    full.words = mapper.detector.vocabulary.global_ids(full.words)  # as the mapper does: map-wide word ids
    assert full.layout is not None and len(full.layout)
    ref = mapper.detector.rank(full, k=3, verify_top=3)
    calls = []
    from service import frame_preparation

    real = frame_preparation.patch_signatures
    monkeypatch.setattr(frame_preparation, "patch_signatures", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    got = mapper.lookup(image=img, k=3)
    assert calls == []
    assert [(c.frame_id, c.score) for c in got] == [(c.key, c.score) for c in ref.candidates]
    assert len(got) == 3
    mapper.process_frame("r1", img, seq=N, stamp=float(N))  # mapping still describes the frame
    assert calls == [1]
    mapper.close()


def test_verification_candidates_missing_from_the_cache_are_read_from_the_database(tmp_path):
    # a cache of 16 keyframes: the second traversal's candidates (24+ frames back) come from the database, through
    # the lean read of their keypoint / word vectors; the revisits are the same as with everything cached
    frames, truth = two_traversals(N)
    outs = {}
    for cache in (16, 512):
        store = open_map_store(f"sqlite:///{tmp_path / f'map{cache}.db'}")
        settings = _settings()
        settings.revisit.cache_size = cache
        mapper = Mapper(store, settings)
        outs[cache] = [(o.revisit.frame_id if o.revisit else None, o.place_id) for o in _run(mapper, frames)]
        if cache == 16:
            stored = [fid for fid in mapper._place_of if fid not in mapper.detector._cache]
            assert stored, "every keyframe is still cached: the test does not reach the database"
            fid = stored[0]
            feats, words, desc = mapper._load_keyframe(fid)
            full = mapper.codec.stored(store.get_frame(fid, vectors=True, thumbnail=False))
            np.testing.assert_array_equal(feats.points, full.features.points)
            np.testing.assert_array_equal(feats.descriptors, full.features.descriptors)
            np.testing.assert_array_equal(words, full.words)
            assert desc is None  # the FIS similarity does not weigh in: the descriptor is not read
            assert mapper._load_keyframe(10**9) is None and 10**9 in mapper._gone  # gone: forgotten next frame
        mapper.close()
        store.close()
    assert outs[16] == outs[512]
    assert sum(r is not None for r, _ in outs[16]) >= N // 2
