"""Schema versions (Alembic, storage.migrate): head == ORM schema, a semslam 0.1.0 map (schema_version 1, no
alembic_version) and a map at an older revision upgrade in place keeping their data, a newer map is refused,
read-only opens never write, two processes upgrading one PostgreSQL map at once upgrade it once."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import sqlalchemy as sa
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy.pool import NullPool

from storage import (
    FrameRecord,
    PlaceWordsRecord,
    SchemaVersionError,
    StorageError,
    migrate,
    open_map_store,
    open_map_store_from,
)
from storage import schema as S  # noqa: N812
from storage.state_codec import split_state

REPO = Path(__file__).resolve().parents[2]
ART_STATE = {"rho": 0.8, "alpha": 0.001, "w": np.random.default_rng(1).random((300, 12)), "n": np.arange(300)}
GRID = np.arange(6, dtype=np.int64).reshape(2, 3)


def _engine(url: str) -> sa.Engine:
    return sa.create_engine(url, poolclass=NullPool)


def _autoincrement_ddl(url: str) -> dict[str, bool]:
    """SQLite: which tables that the ORM declares AUTOINCREMENT have it in the database (ids never reused)."""
    want = [t.name for t in S.Base.metadata.sorted_tables if t.dialect_options["sqlite"]["autoincrement"]]
    with _engine(url).connect() as c:
        sql = dict(c.exec_driver_sql("SELECT name, sql FROM sqlite_master WHERE type = 'table'").fetchall())
    return {name: "AUTOINCREMENT" in sql[name] for name in want}


def make_v1_map(url: str) -> dict[str, int]:
    """A map as semslam 0.1.0 made it: revision 0001's tables (its frozen metadata, create_all) and the
    schema_version row, no alembic_version; two places, three frames with vectors and thumbnails, a traversal
    edge, a session, ART state (row blocks) and a patch."""
    v1 = migrate.scripts().get_revision(migrate.V1_REVISION).module.V1
    t = v1.tables
    with _engine(url).begin() as c:
        v1.create_all(c)
        c.execute(t["schema_version"].insert().values(version=1, created_at=1.0, software="semslam 0.1.0"))
        c.execute(t["change_counter"].insert().values(id=1, value=3))
        c.execute(t["robot"].insert().values(id="r1", first_seen=1.0, last_seen=3.0))
        sid = c.execute(t["session"].insert().values(robot_id="r1", started=1.0)).inserted_primary_key[0]
        places = [c.execute(t["place"].insert().values(first_seen=s, last_seen=s, visit_count=1, created_by="r1",
                                                       label=label, rev=rev)).inserted_primary_key[0]
                  for s, label, rev in ((1.0, "dock", 1), (2.0, None, 3))]
        frames = []
        for i, pid in enumerate((places[0], places[0], places[1])):
            frames.append(c.execute(t["frame"].insert().values(
                robot_id="r1", session_id=sid, seq=i, stamp=1.0 + i, place_id=pid, kind="place" if i != 1 else
                "sampled", grid_rows=2, grid_cols=3, category_grid=GRID.astype("<i4").tobytes(),
                descriptor={"h": [i, 1.0]}, similarity=0.5, thumbnail=b"jpeg%d" % i, thumbnail_type="image/jpeg",
            )).inserted_primary_key[0])
            c.execute(t["frame_vector"].insert().values(frame_id=frames[-1], channel="orb", data=b"vec%d" % i))
        for pid, fid in ((places[0], frames[0]), (places[1], frames[2])):
            c.execute(t["place"].update().where(t["place"].c.id == pid).values(reference_frame_id=fid))
            c.execute(t["place_robot"].insert().values(place_id=pid, robot_id="r1"))
        eid = c.execute(t["edge"].insert().values(
            src=places[0], dst=places[1], lo=places[0], hi=places[1], kind="traversal", score=0.7, robot_id="r1",
            created_at=2.0, updated_at=2.5, count=2, removed=False, rev=3)).inserted_primary_key[0]
        skeleton, arrays = split_state(ART_STATE)
        c.execute(t["art_meta"].insert().values(owner="default", state=skeleton, saved_at=3.0))
        c.execute(t["art_row"].insert(), [{"owner": "default", "name": name, "row": i, "data": b}
                                          for name, a in arrays.items() for i, b in enumerate(a.blocks)])
        c.execute(t["patch_memory"].insert().values(
            owner="default", category=4, signature=np.array([0.1, 0.2]).tobytes(), pixels=b"\x89PNG",
            pixels_type="image/png", source_frame_id=frames[0], distance=0.3, updated_at=3.0))
        c.execute(t["robot"].update().values(last_place_id=places[1], last_frame_id=frames[2], last_seq=2,
                                             last_session_id=sid))
    return {"p1": places[0], "p2": places[1], "f1": frames[0], "f3": frames[2], "edge": eid, "session": sid}


def check_v1_data(store, ids: dict[str, int]) -> None:
    """Everything ``make_v1_map`` stored reads back, and the map takes new writes with fresh ids."""
    p1 = store.get_place(ids["p1"])
    assert (p1.label, p1.reference_frame_id, p1.robots, p1.rev) == ("dock", ids["f1"], ("r1",), 1)
    frames = store.frames_of_place(ids["p1"], newest_first=False, vectors=True, thumbnail=True)
    assert [(f.vectors, f.thumbnail, f.kind) for f in frames] == [({"orb": b"vec0"}, b"jpeg0", "place"),
                                                                  ({"orb": b"vec1"}, b"jpeg1", "sampled")]
    np.testing.assert_array_equal(frames[0].category_grid, GRID)
    assert frames[0].descriptor == {"h": [0, 1.0]}
    [edge] = store.list_edges()
    assert (edge.id, edge.kind, edge.count, edge.score) == (ids["edge"], "traversal", 2, 0.7)
    art = store.load_art_state()
    assert art["rho"] == 0.8
    np.testing.assert_array_equal(art["w"], ART_STATE["w"])
    np.testing.assert_array_equal(art["n"], ART_STATE["n"])
    assert store.load_patch_memory()[4].source_frame_id == ids["f1"]
    assert store.robot_state("r1").last_frame_id == ids["f3"]
    assert [r for _f, _p, r in store.iter_retrieval_vectors("orb")] == [b"vec0", b"vec1", b"vec2"]
    assert store.current_rev() == 3
    # 0002 place words: the old places have none yet (word_frames 0) and gain them with their next frames
    assert store.place_words(ids["p1"]) == PlaceWordsRecord(ids["p1"], 0, {}, {})
    assert store.place_words_of() == {} and store.search_places_by_words(["red"], min_score=0.2) == ([], 0)
    with store.write() as w:
        pid = w.add_place("r1", 4.0)
        fid = w.add_frame(FrameRecord(robot_id="r1", seq=3, stamp=4.0, place_id=pid, vectors={"orb": b"v"}))
        w.add_edge(ids["p2"], pid, "traversal")
        w.add_place_words(ids["p1"], {"red": 0.5})
    assert pid > ids["p2"] and fid > ids["f3"] and store.current_rev() == 4
    assert store.place_words(ids["p1"]).scores() == {"red": 0.5}
    store.set_word_state(ids["p2"], "blue", "pinned")
    assert store.search_places_by_words(["red"], min_score=0.2) == ([(ids["p1"], 0.5)], 1)


def _fingerprint(url: str) -> tuple | None:
    """SQLite: the database file's bytes and mtime (None on PostgreSQL)."""
    if not url.startswith("sqlite"):
        return None
    path = Path(sa.make_url(url).database)
    return hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_mtime_ns


def test_head_matches_orm_schema(db_url):
    assert len(migrate.scripts().get_heads()) == 1, "two revisions revise the same one: renumber the newer"
    open_map_store(db_url).close()  # a fresh map: every revision from 0001 to head
    with _engine(db_url).connect() as c:
        diff = compare_metadata(MigrationContext.configure(c, opts={"compare_type": True}), S.Base.metadata)
        assert diff == [], f"storage.schema and the migrations differ (add a revision): {diff}"
        assert c.scalar(sa.text("SELECT version_num FROM alembic_version")) == migrate.head()
    if db_url.startswith("sqlite"):
        assert all(_autoincrement_ddl(db_url).values()), _autoincrement_ddl(db_url)


def test_v1_map_is_stamped_and_upgraded_in_place(db_url):
    ids = make_v1_map(db_url)
    store = open_map_store(db_url)
    try:
        assert store.upgraded_from == "0001" and store.schema_revision() == migrate.head()
        assert store.schema_version() == 1
        check_v1_data(store, ids)
        # 0003 (frame pose): the old frames have none, a new frame keeps its pose
        assert store.get_frame(ids["f1"], vectors=False, thumbnail=False).pose is None
        with store.write() as w:
            fid = w.add_frame(FrameRecord(robot_id="r1", seq=9, stamp=9.0, place_id=ids["p1"],
                                          pose=(1.5, -2.0, 0.25, 3.0)))
        assert store.get_frame(fid, vectors=False, thumbnail=False).pose == (1.5, -2.0, 0.25, 3.0)
    finally:
        store.close()
    store = open_map_store(db_url, create=False)
    assert store.upgraded_from is None and store.get_place(ids["p1"]).label == "dock"
    store.close()


def test_newer_revision_is_refused(db_url):
    open_map_store(db_url).close()
    with _engine(db_url).begin() as c:
        c.execute(sa.text("UPDATE alembic_version SET version_num = '0999'"))
    for read_only in (False, True):
        with pytest.raises(SchemaVersionError, match=r"revision 0999, which this software .* does not know "
                                                     r"\(it knows 0001"):
            open_map_store(db_url, read_only=read_only)


def test_read_only_refuses_writes_and_leaves_the_map_as_it_is(db_url):
    store = open_map_store(db_url)
    with store.write() as w:
        a, b = w.add_place("r1", 1.0), w.add_place("r1", 2.0)
        eid = w.add_edge(a, b, "traversal")
    store.close()
    before = _fingerprint(db_url)
    ro = open_map_store_from(SimpleNamespace(database_url=db_url, busy_timeout_s=5.0), read_only=True)
    try:
        assert ro.read_only and ro.get_place(a).robots == ("r1",) and ro.graph().shortest_path(a, b) == [a, b]
        for attempt in (lambda: ro.write().__enter__(), lambda: ro.set_label(a, "x"), lambda: ro.set_note(a, "n"),
                        lambda: ro.add_operator_edge(a, b), lambda: ro.remove_edge(eid), lambda: ro.prune(0)):
            with pytest.raises(StorageError, match="read-only"):
                attempt()
        # the database refuses too (SQLite: mode=ro file; PostgreSQL: read-only session)
        with pytest.raises(sa.exc.DBAPIError, match="read-only|readonly"), ro._read_engine.begin() as c:
            c.execute(sa.text("UPDATE place SET label = 'x'"))
        assert ro.stats()["places"] == 2
    finally:
        ro.close()
    assert _fingerprint(db_url) == before
    assert open_map_store(db_url).get_place(a).label is None


def test_read_only_never_creates_nor_stamps(db_url, tmp_path):
    missing = f"sqlite:///{tmp_path / 'none.db'}" if db_url.startswith("sqlite") else db_url
    with pytest.raises(StorageError, match="no semslam map"):
        open_map_store(missing, read_only=True)
    if db_url.startswith("sqlite"):
        assert not (tmp_path / "none.db").exists()
    else:
        with _engine(db_url).connect() as c:
            assert sa.inspect(c).get_table_names() == []
    if migrate.head() == migrate.V1_REVISION:  # a 0.1.0 map is at head: readable as it is, left unstamped
        make_v1_map(db_url)
        before = _fingerprint(db_url)
        with open_map_store(db_url, read_only=True) as ro:
            assert ro.schema_revision() == "0001" and ro.stats()["places"] == 2
        assert _fingerprint(db_url) == before
        with _engine(db_url).connect() as c:
            assert not sa.inspect(c).has_table("alembic_version")


@pytest.fixture
def extra_revision(tmp_path, monkeypatch) -> str:
    """A test-only revision on top of head that rebuilds the ``frame`` table with one more column (on SQLite a
    batch table copy: DROP TABLE frame would cascade to frame_vector if foreign keys were on)."""
    folder = tmp_path / "versions"
    folder.mkdir()
    (folder / "9001_test_frame_rebuild.py").write_text(f'''
import sqlalchemy as sa
from alembic import op

revision = "9001"
down_revision = {migrate.head()!r}


def upgrade():
    sqlite = op.get_bind().dialect.name == "sqlite"
    with op.batch_alter_table("frame", recreate="always" if sqlite else "auto",
                              table_kwargs={{"sqlite_autoincrement": True}}) as b:
        b.add_column(sa.Column("test_extra", sa.Integer, nullable=True))
''')
    monkeypatch.setattr(migrate, "VERSION_LOCATIONS", [*migrate.VERSION_LOCATIONS, folder])
    migrate.scripts.cache_clear()
    yield "9001"
    migrate.scripts.cache_clear()


def test_older_revision_upgrades_in_place_and_read_only_refuses_it(db_url, extra_revision):
    ids = make_v1_map(db_url)
    with _engine(db_url).begin() as c:
        command.stamp(migrate.alembic_config(c), migrate.V1_REVISION)
    before = _fingerprint(db_url)
    with pytest.raises(SchemaVersionError, match=r"revision 0001, this software needs revision 9001; a read-only "
                                                 r"open never upgrades: run `semslam migrate"):
        open_map_store(db_url, read_only=True)
    assert _fingerprint(db_url) == before
    store = open_map_store(db_url)
    try:
        assert store.upgraded_from == "0001" and store.schema_revision() == "9001"
        check_v1_data(store, ids)  # frame was rebuilt: its vectors, patch and place links are all still there
    finally:
        store.close()
    with _engine(db_url).connect() as c:
        assert "test_extra" in {col["name"] for col in sa.inspect(c).get_columns("frame")}
    if db_url.startswith("sqlite"):
        assert _autoincrement_ddl(db_url)["frame"]


_OPEN = """
import json, sys
from storage import open_map_store
s = open_map_store(sys.argv[1])
print(json.dumps({"upgraded_from": s.upgraded_from, "revision": s.schema_revision(), "places": s.count_places()}))
s.close()
"""


@pytest.mark.parametrize("db_url", [pytest.param("postgresql", marks=pytest.mark.postgres)], indirect=True)
def test_two_processes_upgrade_an_old_postgresql_map_once(db_url):
    import psycopg

    make_v1_map(db_url)
    plain = db_url.replace("+psycopg", "").split("?")[0]
    with psycopg.connect(plain, autocommit=True) as holder:
        holder.execute("SELECT pg_advisory_lock(%s)", (migrate.ADVISORY_LOCK_KEY,))
        procs = [subprocess.Popen([sys.executable, "-c", _OPEN, db_url], cwd=REPO, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True) for _ in range(2)]
        try:
            deadline = time.monotonic() + 120
            waiting = 0
            while waiting < 2 and time.monotonic() < deadline and all(p.poll() is None for p in procs):
                time.sleep(0.1)
                waiting = holder.execute(
                    "SELECT count(*) FROM pg_locks WHERE locktype = 'advisory' AND objid = %s AND NOT granted",
                    (migrate.ADVISORY_LOCK_KEY,)).fetchone()[0]
            assert waiting == 2, "both processes should wait for the upgrade lock"
        finally:
            holder.execute("SELECT pg_advisory_unlock(%s)", (migrate.ADVISORY_LOCK_KEY,))
        outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err for _out, err in outs]
    results = [json.loads(out) for out, _err in outs]
    assert sorted(str(r["upgraded_from"]) for r in results) == ["0001", "None"]
    assert all(r["revision"] == migrate.head() and r["places"] == 2 for r in results)
    with _engine(db_url).connect() as c:
        assert c.execute(sa.text("SELECT version_num FROM alembic_version")).scalars().all() == [migrate.head()]


def test_semslam_migrate_command(tmp_path, extra_revision, capsys):
    from service.cli import main

    url = f"sqlite:///{tmp_path / 'map.db'}"
    make_v1_map(url)
    assert main(["migrate", url, "--check"]) == 1
    assert "needs revision 9001" in capsys.readouterr().err
    assert main(["migrate", url]) == 0
    assert "upgraded from schema revision 0001 to 9001" in capsys.readouterr().out
    assert main(["migrate", url, "--check"]) == 0
    assert "schema revision 9001, up to date" in capsys.readouterr().out
    assert main(["migrate", f"sqlite:///{tmp_path / 'none.db'}"]) == 2
