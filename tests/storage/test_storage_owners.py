"""Per-owner state (issue 11, item 1): two writers of one owner never mix row blocks of two saves; a stored
state that does not match its skeleton is a clear error; owners are locked per live process on PostgreSQL and a
new owner can start from a copy of another's state."""

from __future__ import annotations

import numpy as np
import pytest

from storage import StoredStateError, open_map_store
from storage import schema as S  # noqa: N812


def _state(rows: int, fill: float) -> dict:
    return {"version": 1, "weights": np.full((rows, 32), fill), "counts": np.arange(rows, dtype=np.int64)}


def _same(a: dict, b: dict) -> bool:
    return a["weights"].shape == b["weights"].shape and np.array_equal(a["weights"], b["weights"]) and \
        np.array_equal(a["counts"], b["counts"])


def test_two_writers_of_one_owner_overwrite_whole_saves(db_url):
    """The cause of `cannot reshape array of size 575008 into shape (16996,32)`: each writer diffed against its
    own copy of the last save, so blocks beyond the other's length survived under its skeleton."""
    a, b = open_map_store(db_url), open_map_store(db_url)
    try:
        saves = [(a, _state(300, 1.0)), (b, _state(500, 2.0)), (a, _state(310, 3.0)), (b, _state(320, 2.0)),
                 (a, _state(600, 4.0)), (b, _state(100, 5.0))]
        for store, st in saves:
            with store.write() as w:
                w.save_art_state(st)
            for reader in (a, b):
                assert _same(reader.load_art_state(), st)
    finally:
        a.close()
        b.close()


def test_inconsistent_stored_state_is_a_clear_error(db_url):
    store = open_map_store(db_url)
    try:
        with store.write() as w:
            w.save_art_state(_state(200, 1.0), owner="d1")
        with store._Write() as s, s.begin():  # a row block lost (what an interleaved save could leave)
            s.query(S.ArtRow).filter(S.ArtRow.owner == "d1", S.ArtRow.name == "/weights", S.ArtRow.row == 1).delete()
        with pytest.raises(StoredStateError, match=r"owner 'd1'.*'/weights'.*\[200, 32\]"):
            store.load_art_state("d1")
        assert store.load_art_state("d2") is None  # other owners unaffected
    finally:
        store.close()


def test_copy_owner_state_once(db_url):
    store = open_map_store(db_url)
    try:
        with store.write() as w:
            w.save_art_state(_state(50, 1.0))
            w.save_art_state({"kind": "x", "words": np.zeros((40, 32), np.uint8)}, owner="default:voc")
            w.upsert_patch(3, np.ones(3), b"png", distance=0.5)
        assert store.copy_owner_state("default", "d1")
        got = store.load_art_state("d1")
        assert _same(got, _state(50, 1.0)) and got["adopted_from"] == "default"
        assert store.load_art_state("d1:voc")["words"].shape == (40, 32)
        assert list(store.load_patch_memory("d1")) == [3]
        with store.write() as w:  # the copy is d1's own from now on
            w.save_art_state(_state(60, 2.0), owner="d1")
        assert not store.copy_owner_state("default", "d1")  # never copied over an existing state
        assert _same(store.load_art_state("d1"), _state(60, 2.0))
        assert _same(store.load_art_state("default"), _state(50, 1.0))
        assert not store.copy_owner_state("nobody", "d2")
    finally:
        store.close()


@pytest.mark.postgres
def test_owner_lock_per_live_process_on_postgresql(pg_server):
    from .conftest import _fresh_schema_url

    url = _fresh_schema_url(pg_server)
    a, b = open_map_store(url), open_map_store(url)
    try:
        assert a.lock_owner("d1") and a.lock_owner("d1")  # re-entrant in one store
        assert not b.lock_owner("d1") and b.lock_owner("d2")
        a.unlock_owner("d1")
        assert b.lock_owner("d1")
    finally:
        a.close()
        b.close()
    c = open_map_store(url)
    try:
        assert c.lock_owner("d1")  # a closed store's owners are free
    finally:
        c.close()


def test_owner_lock_on_a_sqlite_file(tmp_path):
    url = f"sqlite:///{tmp_path / 'map.db'}"
    a, b = open_map_store(url), open_map_store(url)
    try:
        assert a.lock_owner("default") and not b.lock_owner("default") and b.lock_owner("d2")
        a.close()  # closing frees its owners
        assert b.lock_owner("default")
    finally:
        b.close()
