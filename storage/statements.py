"""The per-frame write statements of ``storage.writer``, compiled once per store and run as driver SQL.

A daemon writes every frame with the same dozen statements. Built and executed through SQLAlchemy Core each
time, they cost more than the database does: the statement construction (operator overloading, coercions),
its cache key, the compiled-cache lookup and per-row parameter processing were ~6 ms of the ~12 ms per-frame
write (cProfile, 200 frames of bench_mapper's tour, SQLite). Here each statement is a Core construct, compiled
once for the store's dialect (so the SQL is SQLAlchemy's, identical on SQLite and PostgreSQL, bind casts
included), and run with ``Connection.exec_driver_sql`` (the DBAPI's execute / executemany) on the write block's
connection: the same transaction and the same statements, without the per-call work.

Parameters are given by bind name; values must be what the DBAPI takes as is (int, float, str, bytes, None:
none of these columns has a bind processor other than JSON, which callers pass serialised with ``json.dumps``,
what SQLAlchemy's JSON type does).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from sqlalchemy import Float, Integer, LargeBinary, String, Text, bindparam, case, cast, func, select, update
from sqlalchemy.engine import CursorResult

from . import schema as S  # noqa: N812

if TYPE_CHECKING:
    from .writer import Writer

#: PostgreSQL NOTIFY channel of committed write transactions (payload: the rev); storage.follow listens
NOTIFY_CHANNEL = "semslam_map"


class Compiled:
    """One statement compiled for a dialect: its SQL, and how to turn named values into the DBAPI's parameters."""

    __slots__ = ("defaults", "order", "sql")

    def __init__(self, stmt: Any, dialect: Any) -> None:
        c = stmt.compile(dialect=dialect)
        self.sql = str(c)
        self.order = tuple(c.positiontup) if c.positional else None
        self.defaults = {k: v for k, v in c.params.items() if v is not None}  # literals of the statement (LIMIT 1)

    def params(self, values: dict[str, Any]) -> Any:
        if self.defaults:
            values = {**self.defaults, **values}
        return tuple(values[k] for k in self.order) if self.order is not None else values


def run(w: Writer, key: str, values: dict[str, Any] | list[dict[str, Any]]) -> CursorResult:
    """Execute statement ``key`` (``BUILDERS``) on the block's connection: one row of values, or many
    (executemany)."""
    store = w._store
    c = store._stmt_cache.get(key)
    if c is None:
        c = store._stmt_cache[key] = Compiled(BUILDERS[key](store.dialect), w._s.get_bind().dialect)
    conn = w._conn()
    if isinstance(values, list):
        return conn.exec_driver_sql(c.sql, [c.params(v) for v in values])
    return conn.exec_driver_sql(c.sql, c.params(values))


def _insert(dialect: str):
    if dialect == "postgresql":
        from sqlalchemy.dialects.postgresql import insert
    else:
        from sqlalchemy.dialects.sqlite import insert
    return insert


def _change_counter(dialect):
    t = S.ChangeCounter.__table__
    stmt = update(t).where(t.c.id == 1).values(value=t.c.value + 1)
    if dialect == "postgresql":  # NOTIFY with the new rev (delivered at commit) in the same round trip
        return stmt.returning(t.c.value, func.pg_notify(NOTIFY_CHANNEL, cast(t.c.value, Text)))
    return stmt.returning(t.c.value)


def _frame_stored(other_session: bool):
    def build(_d):
        F, Sess = S.Frame.__table__, S.Session.__table__
        q = (select(F.c.id).join(Sess, Sess.c.id == F.c.session_id)
             .where(F.c.robot_id == bindparam("robot_id"), F.c.seq == bindparam("seq"),
                    F.c.stamp == bindparam("stamp"), Sess.c.ended.is_(None)))
        if other_session:
            q = q.where(F.c.session_id != bindparam("session_id"))
        return q.limit(1)
    return build


def _touch_place(_d):
    """A place's last seen = max, first seen = min (NULL stamps: unchanged), visits and described frames added."""
    P = S.Place.__table__
    lo, hi = bindparam("p_first", type_=Float), bindparam("p_last", type_=Float)
    return (update(P).where(P.c.id == bindparam("p_id"))
            .values(last_seen=case((P.c.last_seen < hi, hi), else_=P.c.last_seen),
                    first_seen=case((P.c.first_seen > lo, lo), else_=P.c.first_seen),
                    visit_count=P.c.visit_count + bindparam("p_visits", type_=Integer),
                    word_frames=P.c.word_frames + bindparam("p_word_frames", type_=Integer), rev=bindparam("p_rev")))


def _place_exists(_d):
    P = S.Place.__table__
    return select(P.c.id).where(P.c.id == bindparam("p_id"))


def _add_place(_d):
    P = S.Place.__table__
    return P.insert().values(
        first_seen=bindparam("first_seen"), last_seen=bindparam("last_seen"), visit_count=1,
        created_by=bindparam("created_by"), label=bindparam("label"), rev=bindparam("rev"),
        word_frames=0).returning(P.c.id)


def _set_reference(_d):
    P, F = S.Place.__table__, S.Frame.__table__
    of_place = (select(F.c.id).where(F.c.id == bindparam("f_id", type_=S._Id), F.c.place_id == P.c.id)
                .exists())
    return (update(P).where(P.c.id == bindparam("p_id"), of_place)
            .values(reference_frame_id=bindparam("f_id", type_=S._Id), rev=bindparam("p_rev")))


def _insert_frame(_d):
    F = S.Frame.__table__
    cols = ("robot_id", "session_id", "seq", "stamp", "place_id", "kind", "source", "grid_rows", "grid_cols",
            "category_grid", "descriptor", "similarity", "thumbnail", "thumbnail_type", "pose_x", "pose_y",
            "pose_z", "pose_yaw")
    return F.insert().values({c: bindparam(c) for c in cols}).returning(F.c.id)


def _insert_vector(_d):
    return S.FrameVector.__table__.insert().values(frame_id=bindparam("frame_id"), channel=bindparam("channel"),
                                                   data=bindparam("data"))


def _robot_update(_d):
    R = S.Robot.__table__
    seen = bindparam("r_last_seen", type_=Float)
    # the "last" pointers: NULL keeps the stored one (a block that only touched a place moves no frame pointer)
    return (update(R).where(R.c.id == bindparam("r_id", type_=String))
            .values(last_seen=case((R.c.last_seen < seen, seen), else_=R.c.last_seen),
                    **{c: func.coalesce(bindparam(f"r_{c}", type_=S._Id), R.c[c])
                       for c in ("last_place_id", "last_frame_id", "last_seq", "last_session_id")}))


def _art_generation(_d):
    A = S.ArtMeta.__table__
    return (update(A).where(A.c.owner == bindparam("a_owner"))
            .values(generation=A.c.generation + 1).returning(A.c.generation))


def _art_generation_state(_d):
    A = S.ArtMeta.__table__
    return (update(A).where(A.c.owner == bindparam("a_owner"))
            .values(generation=A.c.generation + 1, state=bindparam("a_state", type_=A.c.state.type),
                    saved_at=bindparam("a_saved_at", type_=Float)).returning(A.c.generation))


def _art_skeleton(_d):
    A = S.ArtMeta.__table__
    return (update(A).where(A.c.owner == bindparam("a_owner"))
            .values(state=bindparam("a_state", type_=A.c.state.type), saved_at=bindparam("a_saved_at", type_=Float)))


def _insert_words(_d):
    return S.VisualWord.__table__.insert().values(
        {c: bindparam(c) for c in ("descriptor", "created_by", "created_at")})


def _words_last(_d):
    W = S.VisualWord.__table__
    return select(W.c.id, W.c.descriptor).order_by(W.c.id.desc()).limit(bindparam("w_n", type_=Integer))


# PostgreSQL: many rows as one statement over arrays (unnest) instead of an executemany, which psycopg runs as one
# INSERT per row (pipelined): ~4 ms for a frame's ~200 new words, ~1.5 ms for its ~45 place words (load ~3)
def _words_unnest(_d):
    from sqlalchemy.dialects.postgresql import ARRAY

    W = S.VisualWord.__table__
    u = (func.unnest(bindparam("w_descs", type_=ARRAY(LargeBinary)))
         .table_valued("d", with_ordinality="n").render_derived())
    rows = select(u.c.d, bindparam("w_by", type_=String), bindparam("w_at", type_=Float)).order_by(u.c.n)
    return W.insert().from_select(["descriptor", "created_by", "created_at"], rows)  # ids in array order


def _place_words_unnest(dialect):
    from sqlalchemy.dialects.postgresql import ARRAY

    t = S.PlaceWord.__table__
    rows = select(bindparam("pw_place", type_=S._Id), func.unnest(bindparam("pw_words", type_=ARRAY(String))),
                  func.unnest(bindparam("pw_totals", type_=ARRAY(Float))))
    ins = _insert(dialect)(t).from_select(["place_id", "word", "total"], rows)
    return ins.on_conflict_do_update(index_elements=["place_id", "word"],
                                     set_={"total": t.c.total + ins.excluded.total})


def _vectors_unnest(_d):
    from sqlalchemy.dialects.postgresql import ARRAY

    rows = select(bindparam("v_frame", type_=S._Id), func.unnest(bindparam("v_channels", type_=ARRAY(String))),
                  func.unnest(bindparam("v_data", type_=ARRAY(LargeBinary))))
    return S.FrameVector.__table__.insert().from_select(["frame_id", "channel", "data"], rows)


def upsert(model, keys: tuple[str, ...], update_cols: tuple[str, ...]):
    """Builder of INSERT ... ON CONFLICT (keys) DO UPDATE ``update_cols`` (none: DO NOTHING) for a dialect."""
    def build(dialect):
        insert = _insert(dialect)
        stmt = insert(model)
        if update_cols:
            return stmt.on_conflict_do_update(index_elements=list(keys),
                                              set_={c: getattr(stmt.excluded, c) for c in update_cols})
        return stmt.on_conflict_do_nothing(index_elements=list(keys))
    return build


PATCH_COLUMNS = ("owner", "category", "signature", "pixels", "pixels_type", "source_frame_id", "source",
                 "distance", "updated_at")

BUILDERS: dict[str, Callable[[str], Any]] = {
    "change_counter+1": _change_counter,
    "frame_stored": _frame_stored(False),
    "frame_stored_other": _frame_stored(True),
    "touch_place": _touch_place,
    "place_exists": _place_exists,
    "add_place": _add_place,
    "set_reference": _set_reference,
    "insert_frame": _insert_frame,
    "insert_vector": _insert_vector,
    "robot_update": _robot_update,
    "art_generation": _art_generation,
    "art_skeleton": _art_skeleton,
    "art_generation_state": _art_generation_state,
    "words_unnest": _words_unnest,
    "place_words_unnest": _place_words_unnest,
    "vectors_unnest": _vectors_unnest,
    "insert_words": _insert_words,
    "words_last": _words_last,
    "art_row_upsert": upsert(S.ArtRow, ("owner", "name", "row"), ("data",)),
    "patch_upsert": upsert(S.PatchMemoryRow, ("owner", "category"), PATCH_COLUMNS[2:]),
    "place_robot_insert": upsert(S.PlaceRobot, ("place_id", "robot_id"), ()),
}
