"""The map's visual vocabulary (table ``visual_word``, revision 0005): append-only words with database ids, in
commit order across writers; a map made before it keeps its vocabulary (ids = the old word positions)."""

from __future__ import annotations

import numpy as np
import sqlalchemy as sa
from alembic import command
from sqlalchemy.pool import NullPool

from storage import migrate, open_map_store
from storage.state_codec import split_state

from .test_storage_migrations import make_v1_map


def _words(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, 32), dtype=np.uint8)


def test_words_are_appended_with_ids_and_read_after_an_id(db_url):
    a, b = open_map_store(db_url), open_map_store(db_url)
    try:
        with a.write() as w:
            ids_a = w.add_words(_words(5, 1), owner="d1")
        with b.write() as w:
            ids_b = w.add_words(_words(3, 2), owner="d2")
        assert len(set(ids_a) | set(ids_b)) == 8 and ids_a.max() < ids_b.min()  # commit order
        ids, desc = b.words_after(-1)
        np.testing.assert_array_equal(ids, np.r_[ids_a, ids_b])
        np.testing.assert_array_equal(desc, np.r_[_words(5, 1), _words(3, 2)])
        ids, desc = a.words_after(int(ids_a[-1]))
        np.testing.assert_array_equal(ids, ids_b)
    finally:
        a.close()
        b.close()


def test_a_map_with_a_vocabulary_state_keeps_its_word_ids(db_url):
    make_v1_map(db_url)
    engine = sa.create_engine(db_url, poolclass=NullPool)
    with engine.begin() as c:  # at revision 0004, as the previous semslam left it: the vocabulary as ART state
        command.stamp(migrate.alembic_config(c), migrate.V1_REVISION)
        command.upgrade(migrate.alembic_config(c), "0004")
        skeleton, arrays = split_state({"kind": "orb-vocabulary", "new_word_distance": 40, "max_words": 20000,
                                        "words": _words(70, 3)})
        meta = sa.table("art_meta", sa.column("owner"), sa.column("state", sa.JSON), sa.column("saved_at"))
        rows = sa.table("art_row", sa.column("owner"), sa.column("name"), sa.column("row"), sa.column("data"))
        c.execute(meta.insert().values(owner="default:orb-vocabulary", state=skeleton, saved_at=1.0))
        c.execute(rows.insert(), [{"owner": "default:orb-vocabulary", "name": "/words", "row": i, "data": blk}
                                  for i, blk in enumerate(arrays["/words"].blocks)])
    engine.dispose()
    store = open_map_store(db_url)
    try:
        assert store.upgraded_from == "0004"
        ids, desc = store.words_after(-1)
        np.testing.assert_array_equal(ids, np.arange(70))
        np.testing.assert_array_equal(desc, _words(70, 3))
        assert store.load_art_state("default:orb-vocabulary") is None
        assert store.load_art_state() is not None  # the ART state itself is kept
        with store.write() as w:
            assert list(w.add_words(_words(2, 4))) == [70, 71]  # ids go on after the old positions
    finally:
        store.close()


def test_many_words_are_added_in_a_few_statements_with_ids_in_the_order_given(db_url):
    """A frame's few hundred new words: one executemany and one read-back (not an INSERT per word), each
    descriptor with its own id, a descriptor given twice with two ids in order."""
    store = open_map_store(db_url)
    words = _words(300, 5)
    words[7] = words[3]
    statements = []

    def count(*_args):
        statements.append(1)

    sa.event.listen(sa.engine.Engine, "before_cursor_execute", count)
    try:
        with store.write() as w:
            w.add_words(_words(2, 6))
            statements.clear()
            ids = w.add_words(words, owner="d1")
            n = len(statements)
    finally:
        sa.event.remove(sa.engine.Engine, "before_cursor_execute", count)
    try:
        assert n <= 10 and len(set(ids.tolist())) == 300 and ids[3] < ids[7]
        got_ids, got = store.words_after(-1)
        by_id = dict(zip(got_ids.tolist(), got, strict=True))
        for i, wid in enumerate(ids.tolist()):
            np.testing.assert_array_equal(by_id[wid], words[i])
    finally:
        store.close()
