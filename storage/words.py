"""Place words in the map (``semslam_core.place_words``): table ``place_word`` and ``place.word_frames``.

Writing one frame's scores is one increment per word, ``INSERT ... ON CONFLICT (place_id, word) DO UPDATE SET
total = total + excluded.total`` (one executemany), and ``word_frames + 1`` on the place row: the database adds,
so two daemons describing the same place never lose each other's frames, and no frame of the place is read.
A word's score is ``total / word_frames``, its frames' mean.

The operator's ``state`` of a word (``pinned`` / ``hidden``, NULL: automatic) lives in the same row and is never
touched by the increments. Searching (``search``) ranks places by words in SQL: a word matches a place when it
is pinned (score 1), when its score reaches ``min_score`` and it is not hidden, or when the place's operator
label contains it as whole words (score 1: the label wins over hiding); several words must all match, and a
place's match score is their minimum (fuzzy AND).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING

from sqlalchemy import Float, and_, case, cast, delete, func, literal, or_, select, union_all
from sqlalchemy.orm import Session as OrmSession

from . import schema as S  # noqa: N812
from . import statements as _sql
from .records import PlaceWordsRecord

if TYPE_CHECKING:
    from .writer import Writer

MAX_WORD_CHARS = 64
#: characters that separate the words of an operator label (besides spaces) when a search matches labels
LABEL_SEPARATORS = "-_,./()"


def _check_word(word: str) -> str:
    if not isinstance(word, str) or not word or len(word) > MAX_WORD_CHARS:
        raise ValueError(f"a place word is a string of 1..{MAX_WORD_CHARS} characters, got {word!r}")
    return word


# ---------------------------------------------------------------------------------------------- writes
def _increment_sql(w: Writer) -> tuple[str, tuple[str, ...] | None]:
    """The increment upsert compiled for the block's dialect: (SQL, positional parameter order or None for
    named parameters). Run through ``exec_driver_sql`` (the DBAPI's executemany: a 48-row frame costs a sixth of
    SQLAlchemy's per-row parameter processing)."""
    store = w._store
    cached = store._stmt_cache.get("place_word+=")
    if cached is None:
        if store.dialect == "postgresql":
            from sqlalchemy.dialects.postgresql import insert
        else:
            from sqlalchemy.dialects.sqlite import insert
        t = S.PlaceWord.__table__
        ins = insert(t).values(place_id=0, word="", total=0.0)
        stmt = ins.on_conflict_do_update(index_elements=["place_id", "word"],
                                         set_={"total": t.c.total + ins.excluded.total})
        compiled = stmt.compile(dialect=w._s.get_bind().dialect)
        cached = store._stmt_cache["place_word+="] = (
            str(compiled), tuple(compiled.positiontup) if compiled.positional else None)
    return cached


def add_scores(w: Writer, place_id: int, scores: Mapping[str, float]) -> None:
    """One described frame of ``place_id``: ``word_frames + 1`` and every word's total += its score (scores in
    [0, 1]; words left out scored 0)."""
    rows = []
    for word, value in scores.items():
        v = float(value)
        if not (0.0 <= v <= 1.0) or math.isnan(v):
            raise ValueError(f"place word {word!r}: score {value!r} is not in [0, 1]")
        if v > 0.0:
            rows.append({"place_id": int(place_id), "word": _check_word(word), "total": v})
    w._begin()
    # word_frames + 1 evaluated by the database (concurrent writers both count); NotFoundError for no such place
    w._change_place(place_id, word_frames=1)
    if rows and w._store.dialect == "postgresql":  # one statement over arrays (storage.statements)
        _sql.run(w, "place_words_unnest", {"pw_place": int(place_id), "pw_words": [r["word"] for r in rows],
                                           "pw_totals": [r["total"] for r in rows]})
    elif rows:
        sql, order = _increment_sql(w)
        params = [tuple(r[k] for k in order) for r in rows] if order is not None else rows
        w._conn().exec_driver_sql(sql, params)


def set_state(w: Writer, place_id: int, word: str, state: str | None) -> None:
    """The operator's ``pinned`` / ``hidden`` for a word of a place; None makes it automatic again."""
    if state is not None and state not in S.WORD_STATES:
        raise ValueError(f"word state must be one of {S.WORD_STATES} or None, got {state!r}")
    _check_word(word)
    rev = w._begin()
    p = w._place(place_id)
    p.rev = rev
    row = w._s.get(S.PlaceWord, (int(place_id), word))
    if row is None:
        if state is not None:
            w._s.add(S.PlaceWord(place_id=int(place_id), word=word, total=0.0, state=state))
        return
    row.state = state
    if state is None and not row.total:
        w._s.flush()
        w._s.execute(delete(S.PlaceWord).where(S.PlaceWord.place_id == place_id, S.PlaceWord.word == word,
                                               S.PlaceWord.total == 0))


# ---------------------------------------------------------------------------------------------- reads
def words_of(s: OrmSession, place_ids: Iterable[int] | None, min_score: float = 0.0
             ) -> dict[int, PlaceWordsRecord]:
    """The words of the places (None: every place), with their operator states; ``min_score`` > 0 keeps only
    the words scoring at least that (and every word with a state). Places without any word are left out."""
    from .queries import raw_rows  # (queries imports this module)

    P, W = S.Place, S.PlaceWord
    base = (select(W.place_id, W.word, W.total, W.state, P.word_frames).join(P, P.id == W.place_id))
    if min_score > 0:
        base = base.where(or_(W.state.is_not(None), W.total >= float(min_score) * P.word_frames))
    chunks: list[list[int] | None]
    if place_ids is None:
        chunks = [None]
    else:
        ids = sorted({int(i) for i in place_ids})
        chunks = [ids[i : i + 900] for i in range(0, len(ids), 900)]
    found: dict[int, tuple[int, dict[str, float], dict[str, str]]] = {}
    for chunk in chunks:
        # every place: straight from the cursor (a 100k-place export); a chunk of ids: expanding IN parameters
        rows = raw_rows(s.connection(), base) if chunk is None else s.execute(base.where(W.place_id.in_(chunk)))
        for pid, word, total, state, frames in rows:
            entry = found.setdefault(int(pid), (int(frames or 0), {}, {}))
            if total:
                entry[1][word] = float(total)
            if state is not None:
                entry[2][word] = state
    return {pid: PlaceWordsRecord(pid, frames, totals, states) for pid, (frames, totals, states) in found.items()}


def _label_text(col):
    """`` <label lower-cased, separators as spaces> ``: a word is in the label when `` word `` is in this."""
    e = func.lower(col)
    for ch in LABEL_SEPARATORS:
        e = func.replace(e, ch, " ")
    return literal(" ") + e + literal(" ")


def search(s: OrmSession, words: list[str], *, min_score: float, place_filter=None, limit: int | None = None,
           offset: int = 0) -> tuple[list[tuple[int, float]], int]:
    """Places matching every one of ``words`` (module docstring), best first (score, then id): ``(place id,
    match score)`` rows after ``offset`` / ``limit``, and how many places match in all. ``place_filter``:
    ``stmt -> stmt`` restricting ``S.Place`` (robot, label, times)."""
    P, W = S.Place, S.PlaceWord
    words = list(dict.fromkeys(_check_word(w) for w in words))
    if not words:
        raise ValueError("a word search needs at least one word")
    score = case((W.state == "pinned", literal(1.0)), else_=W.total / cast(P.word_frames, Float))
    auto = (select(W.place_id.label("pid"), W.word.label("word"), score.label("score"))
            .join(P, P.id == W.place_id)
            .where(W.word.in_(words), or_(W.state.is_(None), W.state != "hidden"),
                   or_(W.state == "pinned", and_(P.word_frames > 0, W.total >= float(min_score) * P.word_frames))))
    labelled = _label_text(P.label)
    by_label = [select(P.id.label("pid"), literal(w).label("word"), literal(1.0).label("score"))
                .where(P.label.is_not(None), labelled.contains(f" {w} ", autoescape=True)) for w in words]
    hits = union_all(auto, *by_label).subquery("hits")
    per_word = (select(hits.c.pid, hits.c.word, func.max(hits.c.score).label("score"))
                .group_by(hits.c.pid, hits.c.word).subquery("per_word"))
    matched = (select(per_word.c.pid, func.min(per_word.c.score).label("score"))
               .group_by(per_word.c.pid).having(func.count() == len(words)).subquery("matched"))
    stmt = select(matched.c.pid, matched.c.score, func.count().over().label("n")).join(P, P.id == matched.c.pid)
    if place_filter is not None:
        stmt = place_filter(stmt)
    page = stmt.order_by(matched.c.score.desc(), matched.c.pid).offset(offset)
    if limit is not None:
        page = page.limit(limit)
    rows = s.execute(page).all()  # the total comes with the page (a window count): one aggregation, not two
    # past the end (or nothing matches): count on its own
    total = int(rows[0][2]) if rows else int(s.scalar(select(func.count()).select_from(stmt.subquery())))
    return [(int(pid), float(sc)) for pid, sc, _n in rows], total
