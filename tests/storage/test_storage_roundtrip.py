"""Round trips of every stored object, on both backends."""

from __future__ import annotations

import numpy as np
import pytest

from storage import FrameRecord, NotFoundError, SchemaVersionError, StorageError, open_map_store


def _frame(place_id, seq=0, robot="r1", **kw):
    rng = np.random.default_rng(seq)
    base = dict(robot_id=robot, seq=seq, stamp=100.0 + seq, place_id=place_id, kind="place",
                category_grid=rng.integers(-1, 500, size=(5, 8)),
                descriptor={"grid_shape": [5, 8], "clusters": [{"category": 3, "size": 4, "centroid": [1.25, 0.5]}],
                            "relations": [[-1]]},
                vectors={"tamura": rng.random(16).astype(np.float32).tobytes(), "orb": bytes(range(32))},
                thumbnail=b"\xff\xd8 fake jpeg \xff\xd9", thumbnail_type="image/jpeg", similarity=8.3066,
                source=f"frame_{seq:05d}.png")
    base.update(kw)
    return FrameRecord(**base)


def test_robot_session_place_frame_roundtrip(store):
    with store.write() as w:
        sid = w.begin_session("r1", 10.0)
        pid = w.add_place("r1", 100.0)
        rec = _frame(pid, session_id=sid)
        fid = w.add_frame(rec)
        w.set_reference_frame(pid, fid)
    got = store.get_frame(fid)
    assert got.id == fid and got.place_id == pid and got.session_id == sid
    np.testing.assert_array_equal(got.category_grid, rec.category_grid)
    assert got.descriptor == rec.descriptor
    assert got.vectors == rec.vectors
    assert got.thumbnail == rec.thumbnail and got.thumbnail_type == "image/jpeg"
    assert (got.seq, got.stamp, got.kind, got.similarity, got.source) == (0, 100.0, "place", 8.3066, "frame_00000.png")
    assert store.get_thumbnail(fid) == (rec.thumbnail, "image/jpeg")
    assert store.get_frame(fid, vectors=False, thumbnail=False).thumbnail is None
    p = store.get_place(pid)
    assert (p.first_seen, p.last_seen, p.visit_count, p.reference_frame_id, p.robots) == (100.0, 100.0, 1, fid, ("r1",))
    with store.write() as w:
        w.end_session(sid, 200.0)
    [s] = store.list_sessions("r1")
    assert (s.id, s.robot_id, s.started, s.ended) == (sid, "r1", 10.0, 200.0)
    r = store.robot_state("r1")
    assert (r.last_place_id, r.last_frame_id, r.last_seq, r.last_session_id) == (pid, fid, 0, sid)
    assert store.robot_state("nobody") is None


def test_touch_place_visits_and_robots(store):
    with store.write() as w:
        pid = w.add_place("r1", 5.0)
        w.touch_place(pid, 7.0, robot_id="r1")
        w.touch_place(pid, 9.0, robot_id="r2", visit=True)
    p = store.get_place(pid)
    assert (p.first_seen, p.last_seen, p.visit_count, p.robots) == (5.0, 9.0, 2, ("r1", "r2"))
    assert store.robot_state("r2").last_place_id == pid
    with store.write() as w:
        w.touch_place(pid, 3.0, robot_id="r2")  # an older stamp moves nothing back
    assert store.robot_state("r2").last_seen == 9.0 and store.get_place(pid).last_seen == 9.0
    assert store.robot_state("r1").first_seen == 5.0


def test_edges_roundtrip_dedupe_and_remove(store):
    with store.write() as w:
        a, b, c = (w.add_place("r1", t) for t in (1.0, 2.0, 3.0))
        e1 = w.add_edge(a, b, "traversal", score=6.0, robot_id="r1", stamp=2.0)
        e2 = w.add_edge(b, a, "traversal", score=5.5, robot_id="r1", stamp=4.0)  # same unordered pair and kind
        e3 = w.add_edge(c, a, "revisit", score=7.1, robot_id="r1", stamp=3.0)
    assert e1 == e2 != e3
    e = store.get_edge(e1)
    assert (e.src, e.dst, e.kind, e.score, e.count, e.created_at, e.updated_at, e.robot_id) == \
        (a, b, "traversal", 5.5, 2, 2.0, 4.0, "r1")
    op = store.add_operator_edge(b, c, note="same corridor")
    assert store.get_edge(op).kind == "operator" and store.get_edge(op).note == "same corridor"
    assert {x.id for x in store.list_edges(place_id=a)} == {e1, e3}
    assert [x.id for x in store.list_edges(kind="revisit")] == [e3]
    store.remove_edge(op)
    assert op not in {x.id for x in store.list_edges()}
    assert store.get_edge(op).removed
    with pytest.raises(ValueError, match="kind"), store.write() as w:
        w.add_edge(a, b, "teleport")
    with pytest.raises(ValueError, match="different"), store.write() as w:
        w.add_edge(a, a, "traversal")
    with pytest.raises(NotFoundError):
        store.remove_edge(10**9)


def test_operator_label_note(store):
    with store.write() as w:
        pid = w.add_place("r1", 1.0)
    store.set_label(pid, "kitchen")
    store.set_note(pid, "coffee machine on the left")
    p = store.get_place(pid)
    assert (p.label, p.note) == ("kitchen", "coffee machine on the left")
    assert [x.id for x in store.list_places(label="kitchen")] == [pid]
    store.set_label(pid, None)
    assert store.get_place(pid).label is None
    with pytest.raises(NotFoundError):
        store.set_label(10**9, "x")


def test_list_places_filters(store):
    with store.write() as w:
        ids = [w.add_place("r1" if i % 2 == 0 else "r2", float(i)) for i in range(10)]
    assert [p.id for p in store.list_places()] == ids
    assert [p.id for p in store.list_places(robot="r2")] == ids[1::2]
    assert [p.id for p in store.list_places(since=3.0, until=5.0)] == ids[3:6]
    assert [p.id for p in store.list_places(limit=3, offset=2)] == ids[2:5]
    assert [p.id for p in store.list_places(newest_first=True, limit=2)] == [ids[9], ids[8]]
    assert store.count_places(robot="r1") == 5


def test_failed_block_commits_nothing(store):
    with store.write() as w:
        pid = w.add_place("r1", 1.0)
    with pytest.raises(NotFoundError), store.write() as w:
        w.add_place("r1", 2.0)
        w.add_frame(_frame(10**9))  # unknown place: the whole block rolls back
    assert [p.id for p in store.list_places()] == [pid]
    assert store.stats()["frames"] == 0


def test_bad_input_is_a_clear_error(store):
    with store.write() as w:
        pid = w.add_place("r1", 1.0)
    for bad, match in [(dict(kind="blurry"), "kind"), (dict(category_grid=np.zeros(40)), "2-D"),
                       (dict(vectors={"tamura": [1, 2]}), "bytes")]:
        with pytest.raises(ValueError, match=match), store.write() as w:
            w.add_frame(_frame(pid, **bad))
    with store.write() as w:
        other = w.add_place("r1", 2.0)
        fid = w.add_frame(_frame(other))
    with pytest.raises(ValueError, match="belongs to place"), store.write() as w:
        w.set_reference_frame(pid, fid)
    with pytest.raises(StorageError, match="re-entrant"), store.write():
        store.set_label(pid, "x")


def test_retrieval_vectors_stream(store):
    with store.write() as w:
        pid = w.add_place("r1", 1.0)
        fids = [w.add_frame(_frame(pid, seq=i, kind="sampled")) for i in range(7)]
        w.add_frame(_frame(pid, seq=99, vectors={"orb": b"x"}))
    rows = list(store.iter_retrieval_vectors("tamura", batch=3))
    assert [r[0] for r in rows] == fids and all(r[1] == pid for r in rows)
    assert rows[2][2] == _frame(pid, seq=2).vectors["tamura"]
    assert len(list(store.iter_retrieval_vectors("orb"))) == 8
    assert store.retrieval_channels() == ["orb", "tamura"]


def test_frame_channels_read_the_named_vectors(store):
    """The compiled read of a verification candidate's vectors: the channels asked for that the frame has, as the
    full read returns them; nothing for a frame that is gone; the statement cached per number of channels."""
    with store.write() as w:
        pid = w.add_place("r1", 1.0)
        fids = [w.add_frame(_frame(pid, seq=i, vectors={"orb": bytes([i]) * 40, "words": bytes([7, i]),
                                                         "meta": b"m" * i})) for i in range(3)]
    for fid in fids:
        full = store.get_frame(fid).vectors
        assert store.frame_channels(fid, ("meta", "orb", "words")) == full
        assert store.frame_channels(fid, ("words", "gradient", "orb")) == {k: full[k] for k in ("words", "orb")}
        assert store.frame_channels(fid, ("orb",)) == {"orb": full["orb"]}
    assert store.frame_channels(max(fids) + 100, ("meta", "orb", "words")) == {}
    assert store.frame_channels(fids[0], ()) == {}


def test_frame_channels_on_an_in_memory_map():
    s = open_map_store("sqlite://")
    try:
        with s.write() as w:
            fid = w.add_frame(_frame(w.add_place("r1", 1.0)))
            with pytest.raises(StorageError):  # one shared connection: not inside the write block
                s.frame_channels(fid, ("orb",))
        assert s.frame_channels(fid, ("orb", "tamura")) == s.get_frame(fid).vectors
    finally:
        s.close()


def test_art_state_roundtrip_exact_and_incremental(store):
    rng = np.random.default_rng(1)
    state = {"version": 1, "dim": 6, "vigilance": 0.885, "alpha": 1e-6, "beta": 1.0,
             "weights": rng.random((300, 12)).tolist(), "counts": rng.integers(1, 99, 300).tolist(),
             "extra": {"names": ["tamura"], "ranges": np.linspace(0, 1, 9), "tiny": [1.5, 2.5]}}
    with store.write() as w:
        w.save_art_state(state)
    got = store.load_art_state()
    np.testing.assert_array_equal(got["extra"].pop("ranges"), state["extra"].pop("ranges"))
    assert got == state  # lists of floats back bit for bit
    # change two categories and append one: the saved state follows exactly
    state["weights"][5][3] = 0.25
    state["weights"][250][0] = 0.125
    state["weights"].append([0.5] * 12)
    state["counts"].append(1)
    with store.write() as w:
        w.save_art_state(state)
    assert store.load_art_state()["weights"] == state["weights"]
    state["weights"] = state["weights"][:10]
    state["counts"] = state["counts"][:10]
    with store.write() as w:
        w.save_art_state(state)
    assert store.load_art_state()["weights"] == state["weights"]
    assert store.load_art_state("other owner") is None


def test_fuzzy_art_restored_categorises_identically(store, db_url):
    fa = pytest.importorskip("semslam_core.fuzzy_art")
    rng = np.random.default_rng(7)
    art = fa.FuzzyART(dim=6, vigilance=0.885)
    art.learn(rng.random((400, 6)))
    probe = rng.random((200, 6))
    expected = art.categorize(probe)
    with store.write() as w:
        w.save_art_state(art.to_state())
    store.close()
    reopened = open_map_store(db_url, create=False)
    restored = fa.FuzzyART.from_state(reopened.load_art_state())
    reopened.close()
    assert restored.n_categories == art.n_categories
    np.testing.assert_array_equal(restored.weights, art.weights)
    np.testing.assert_array_equal(restored.categorize(probe), expected)
    more = rng.random((50, 6))
    np.testing.assert_array_equal(restored.learn(more), art.learn(more))  # same ids for new categories too


def test_patch_memory_roundtrip(store):
    with store.write() as w:
        pid = w.add_place("r1", 1.0)
        fid = w.add_frame(_frame(pid))
        w.upsert_patch(4, np.array([0.1, 0.2, 0.3]), b"\x89PNG a", distance=0.5, source_frame_id=fid, source="f0")
        w.upsert_patch(9, np.array([0.9, 0.8, 0.7]), b"\x89PNG b", distance=0.2)
    with store.write() as w:
        w.upsert_patch(4, np.array([0.15, 0.2, 0.3]), b"\x89PNG c", distance=0.1, source_frame_id=fid)
    mem = store.load_patch_memory()
    assert sorted(mem) == [4, 9]
    np.testing.assert_array_equal(mem[4].signature, [0.15, 0.2, 0.3])
    assert (mem[4].pixels, mem[4].distance, mem[4].source_frame_id, mem[4].pixels_type) == \
        (b"\x89PNG c", 0.1, fid, "image/png")
    assert store.load_patch_memory("someone else") == {}


def test_reopen_and_schema_version(db_url):
    s = open_map_store(db_url)
    with s.write() as w:
        pid = w.add_place("r1", 1.0)
    s.close()
    s = open_map_store(db_url, create=False)
    assert s.get_place(pid).id == pid and s.schema_version() == 1
    with s._write_engine.begin() as conn:
        from sqlalchemy import text

        conn.execute(text("UPDATE schema_version SET version = 99"))
    s.close()
    with pytest.raises(SchemaVersionError, match="schema version 99"):
        open_map_store(db_url)


def test_missing_map_and_bad_url(tmp_path):
    with pytest.raises(StorageError, match="no semslam map"):
        open_map_store(f"sqlite:///{tmp_path / 'none.db'}", create=False)
    with pytest.raises(StorageError, match="unsupported"):
        open_map_store("mysql://x@localhost/db")
    with pytest.raises(StorageError, match="URL"):
        open_map_store("not a url")


def test_foreign_tables_without_version_are_refused(tmp_path):
    import sqlite3

    path = tmp_path / "other.db"
    with sqlite3.connect(path) as c:
        c.execute("CREATE TABLE place (x INTEGER)")
    with pytest.raises(SchemaVersionError, match="no schema_version"):
        open_map_store(f"sqlite:///{path}")


def test_memory_sqlite_works(tmp_path):
    s = open_map_store("sqlite://")
    with s.write() as w:
        pid = w.add_place("r1", 1.0)
    assert s.get_place(pid).robots == ("r1",)
    s.close()


def test_batched_transactions(db_url):
    store = open_map_store(db_url, frames_per_transaction=3, max_batch_delay_s=30.0)
    other = open_map_store(db_url)
    try:
        with store.write() as w1:
            a = w1.add_place("r1", 1.0)
        with pytest.raises(ValueError), store.write() as w:
            w.add_place("r1", 2.0)
            w.add_edge(a, a, "traversal")  # this block rolls back alone
        with store.write() as w2:
            b = w2.add_place("r1", 3.0)
            w2.add_edge(a, b, "traversal")
        assert not w1.committed and not w2.committed
        assert other.count_places() == 0  # not visible before the batch commits
        with store.write() as w3:
            c = w3.add_place("r1", 4.0)
        assert w1.committed and w3.committed
        assert [p.id for p in other.list_places()] == [a, b, c]
        assert [(e.src, e.dst) for e in other.list_edges()] == [(a, b)]
        with store.write() as w:
            d = w.add_place("r1", 5.0)
        store.flush()
        assert other.get_place(d).id == d
        with store.write() as w:
            e = w.add_place("r1", 6.0)
    finally:
        store.close()  # commits the pending block
    assert other.get_place(e).first_seen == 6.0
    other.close()


def test_batch_timer_commits_an_idle_batch(tmp_path):
    url = f"sqlite:///{tmp_path / 'm.db'}"
    store = open_map_store(url, frames_per_transaction=100, max_batch_delay_s=0.2)
    with store.write() as w:
        pid = w.add_place("r1", 1.0)
    import time

    t_end = time.monotonic() + 10
    while not w.committed and time.monotonic() < t_end:
        time.sleep(0.02)
    assert w.committed
    with open_map_store(url) as other:
        assert other.get_place(pid).id == pid
    store.close()


def test_open_from_settings_section(tmp_path):
    from service.config import StorageSettings

    section = StorageSettings(database_url=f"sqlite:///{tmp_path / 's.db'}", keep_last_frames=5,
                              frames_per_transaction=2, max_batch_delay_s=0.5, busy_timeout_s=2.0)
    from storage import open_map_store_from

    with open_map_store_from(section) as store:
        assert (store.keep_last_frames, store.frames_per_transaction, store.max_batch_delay_s) == (5, 2, 0.5)
