"""The map database schema (SQLAlchemy 2.x typed ORM).

One schema for SQLite and PostgreSQL. Ids come from identity columns (PostgreSQL sequences; SQLite
``AUTOINCREMENT``, so a pruned frame's id is never handed out again). Every place / edge row carries ``rev``,
the value of the map's change counter when the transaction that last changed it committed; readers in other
processes refresh their view with ``rev > high-water mark`` (see ``storage.graph``).

Tables (after RTAB-Map's Node / Link / Admin split):

| table | what |
|---|---|
| ``schema_version`` | one row: the schema version the database was made with |
| ``change_counter`` | one row: the map's change counter (bumped once per committed write transaction) |
| ``robot`` | robots, with where each one was last (place, frame, sequence number) |
| ``session`` | every run of a robot (started, ended) |
| ``place`` | graph nodes: first / last seen, visit count, reference frame, operator label and note, frames described |
| ``place_word`` | place words: per place and word, the sum of its frames' scores and the operator's pin / hide |
| ``place_robot`` | which robots saw a place |
| ``frame`` | kept frames (keyframes + sampled): category grid, semantic descriptor, thumbnail |
| ``frame_vector`` | retrieval vectors of a frame, one row per channel (opaque bytes; new channels need no migration) |
| ``edge`` | traversal / revisit / operator edges between places (one row per unordered pair and kind) |
| ``art_meta``, ``art_row`` | short-term memory: Fuzzy ART state per owner, arrays stored row by row |
| ``patch_memory`` | long-term memory: per owner and category, the best-fit patch (signature, PNG pixels, source) |
| ``visual_word`` | the map's visual vocabulary: append-only ORB words, ids from the database (revision 0005) |
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    CheckConstraint,
    Float,
    ForeignKey,
    Identity,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

#: Bump when the schema changes incompatibly (and add an Alembic migration from the previous version).
SCHEMA_VERSION = 1

EDGE_KINDS = ("traversal", "revisit", "operator")
FRAME_KINDS = ("place", "revisit", "sampled")

# BIGINT on PostgreSQL, INTEGER (the rowid alias) on SQLite.
_Id = BigInteger().with_variant(Integer(), "sqlite")


class Base(DeclarativeBase):
    type_annotation_map = {dict[str, Any]: JSON}


class SchemaVersion(Base):
    __tablename__ = "schema_version"
    version: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)
    created_at: Mapped[float] = mapped_column(Float)
    software: Mapped[str] = mapped_column(String(64))


class ChangeCounter(Base):
    __tablename__ = "change_counter"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)
    value: Mapped[int] = mapped_column(_Id, default=0)


class Robot(Base):
    __tablename__ = "robot"
    id: Mapped[str] = mapped_column(String(128), primary_key=True)
    first_seen: Mapped[float] = mapped_column(Float)
    last_seen: Mapped[float] = mapped_column(Float)
    last_place_id: Mapped[int | None] = mapped_column(_Id, ForeignKey("place.id"), nullable=True)
    last_frame_id: Mapped[int | None] = mapped_column(_Id, nullable=True)
    last_seq: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    last_session_id: Mapped[int | None] = mapped_column(_Id, nullable=True)


class Session(Base):
    __tablename__ = "session"
    __table_args__ = {"sqlite_autoincrement": True}
    id: Mapped[int] = mapped_column(_Id, Identity(), primary_key=True)
    robot_id: Mapped[str] = mapped_column(ForeignKey("robot.id"), index=True)
    started: Mapped[float] = mapped_column(Float)
    ended: Mapped[float | None] = mapped_column(Float, nullable=True)


class Place(Base):
    __tablename__ = "place"
    __table_args__ = (
        Index("ix_place_rev", "rev"),
        Index("ix_place_last_seen", "last_seen"),
        {"sqlite_autoincrement": True},
    )
    id: Mapped[int] = mapped_column(_Id, Identity(), primary_key=True)
    first_seen: Mapped[float] = mapped_column(Float)
    last_seen: Mapped[float] = mapped_column(Float)
    visit_count: Mapped[int] = mapped_column(Integer, default=1)
    created_by: Mapped[str | None] = mapped_column(String(128), nullable=True)
    reference_frame_id: Mapped[int | None] = mapped_column(
        _Id, ForeignKey("frame.id", use_alter=True, name="fk_place_reference_frame"), nullable=True
    )
    label: Mapped[str | None] = mapped_column(String(256), nullable=True, index=True)
    note: Mapped[str | None] = mapped_column(Text, nullable=True)
    rev: Mapped[int] = mapped_column(_Id, default=0)
    #: frames whose place words were added (a word's score is its place_word.total / word_frames)
    word_frames: Mapped[int] = mapped_column(Integer, default=0, server_default="0")


WORD_STATES = ("pinned", "hidden")


class PlaceWord(Base):
    """One word of a place: ``total`` is the sum of its frames' scores (incremented per frame, so the score
    ``total / place.word_frames`` is the mean without re-reading frames); ``state`` the operator's ``pinned`` /
    ``hidden`` (NULL: automatic)."""

    __tablename__ = "place_word"
    __table_args__ = (
        Index("ix_place_word_word", "word", "place_id"),
        CheckConstraint("state IS NULL OR state IN ('pinned', 'hidden')", name="ck_place_word_state"),
    )
    place_id: Mapped[int] = mapped_column(ForeignKey("place.id", ondelete="CASCADE"), primary_key=True)
    word: Mapped[str] = mapped_column(String(64), primary_key=True)
    total: Mapped[float] = mapped_column(Float, default=0.0, server_default="0")
    state: Mapped[str | None] = mapped_column(String(8), nullable=True)


class PlaceRobot(Base):
    __tablename__ = "place_robot"
    place_id: Mapped[int] = mapped_column(ForeignKey("place.id", ondelete="CASCADE"), primary_key=True)
    robot_id: Mapped[str] = mapped_column(ForeignKey("robot.id"), primary_key=True, index=True)


class Frame(Base):
    __tablename__ = "frame"
    __table_args__ = (
        Index("ix_frame_place_id", "place_id", "id"),
        Index("ix_frame_robot_seq", "robot_id", "seq"),
        CheckConstraint("kind IN ('place', 'revisit', 'sampled')", name="ck_frame_kind"),
        {"sqlite_autoincrement": True},
    )
    id: Mapped[int] = mapped_column(_Id, Identity(), primary_key=True)
    robot_id: Mapped[str] = mapped_column(ForeignKey("robot.id"))
    session_id: Mapped[int | None] = mapped_column(ForeignKey("session.id"), nullable=True)
    seq: Mapped[int] = mapped_column(BigInteger)
    stamp: Mapped[float] = mapped_column(Float)
    place_id: Mapped[int] = mapped_column(ForeignKey("place.id"))
    kind: Mapped[str] = mapped_column(String(16), default="sampled")
    source: Mapped[str | None] = mapped_column(String(1024), nullable=True)
    grid_rows: Mapped[int | None] = mapped_column(Integer, nullable=True)
    grid_cols: Mapped[int | None] = mapped_column(Integer, nullable=True)
    category_grid: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)  # int32, row-major
    descriptor: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    similarity: Mapped[float | None] = mapped_column(Float, nullable=True)
    thumbnail: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True, deferred=True)
    thumbnail_type: Mapped[str | None] = mapped_column(String(32), nullable=True)
    # the robot's pose when the frame was taken (odometry / map frame; all four or none), revision 0003
    pose_x: Mapped[float | None] = mapped_column(Float, nullable=True)
    pose_y: Mapped[float | None] = mapped_column(Float, nullable=True)
    pose_z: Mapped[float | None] = mapped_column(Float, nullable=True)
    pose_yaw: Mapped[float | None] = mapped_column(Float, nullable=True)


class FrameVector(Base):
    __tablename__ = "frame_vector"
    __table_args__ = (Index("ix_frame_vector_channel", "channel", "frame_id"),)
    frame_id: Mapped[int] = mapped_column(ForeignKey("frame.id", ondelete="CASCADE"), primary_key=True)
    channel: Mapped[str] = mapped_column(String(64), primary_key=True)
    data: Mapped[bytes] = mapped_column(LargeBinary)


class Edge(Base):
    __tablename__ = "edge"
    __table_args__ = (
        UniqueConstraint("lo", "hi", "kind", name="uq_edge_pair_kind"),
        CheckConstraint("kind IN ('traversal', 'revisit', 'operator')", name="ck_edge_kind"),
        CheckConstraint("lo < hi", name="ck_edge_order"),
        Index("ix_edge_rev", "rev"),
        Index("ix_edge_hi", "hi"),
        {"sqlite_autoincrement": True},
    )
    id: Mapped[int] = mapped_column(_Id, Identity(), primary_key=True)
    src: Mapped[int] = mapped_column(ForeignKey("place.id"))
    dst: Mapped[int] = mapped_column(ForeignKey("place.id"))
    lo: Mapped[int] = mapped_column(_Id)  # min(src, dst): the unordered pair, for the unique constraint
    hi: Mapped[int] = mapped_column(_Id)
    kind: Mapped[str] = mapped_column(String(16))
    score: Mapped[float | None] = mapped_column(Float, nullable=True)
    robot_id: Mapped[str | None] = mapped_column(String(128), nullable=True)
    created_at: Mapped[float] = mapped_column(Float)
    updated_at: Mapped[float] = mapped_column(Float)
    count: Mapped[int] = mapped_column(Integer, default=1)
    removed: Mapped[bool] = mapped_column(default=False)
    note: Mapped[str | None] = mapped_column(Text, nullable=True)
    rev: Mapped[int] = mapped_column(_Id, default=0)


class ArtMeta(Base):
    __tablename__ = "art_meta"
    owner: Mapped[str] = mapped_column(String(128), primary_key=True)
    state: Mapped[dict[str, Any]] = mapped_column(JSON)  # the state with arrays replaced by references
    saved_at: Mapped[float] = mapped_column(Float)
    #: saves of this owner so far (revision 0004): a writer whose cached rows are older re-reads them first
    generation: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")


class ArtRow(Base):
    __tablename__ = "art_row"
    owner: Mapped[str] = mapped_column(String(128), primary_key=True)
    name: Mapped[str] = mapped_column(String(256), primary_key=True)
    row: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)
    data: Mapped[bytes] = mapped_column(LargeBinary)


class PatchMemoryRow(Base):
    __tablename__ = "patch_memory"
    owner: Mapped[str] = mapped_column(String(128), primary_key=True)
    category: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)
    signature: Mapped[bytes] = mapped_column(LargeBinary)  # float64
    pixels: Mapped[bytes] = mapped_column(LargeBinary)  # PNG (or any image container the caller chose)
    pixels_type: Mapped[str] = mapped_column(String(32), default="image/png")
    source_frame_id: Mapped[int | None] = mapped_column(ForeignKey("frame.id", ondelete="SET NULL"), nullable=True)
    source: Mapped[str | None] = mapped_column(String(1024), nullable=True)
    distance: Mapped[float] = mapped_column(Float)
    updated_at: Mapped[float] = mapped_column(Float)


class VisualWord(Base):
    """One visual word of the map's vocabulary (shared by every daemon): a 256-bit ORB descriptor. Rows are only
    ever added; ``id`` is the word id stored in the keyframes' ``words`` vectors (revision 0005)."""

    __tablename__ = "visual_word"
    __table_args__ = {"sqlite_autoincrement": True}
    id: Mapped[int] = mapped_column(_Id, Identity(), primary_key=True)
    descriptor: Mapped[bytes] = mapped_column(LargeBinary)  # 32 bytes
    created_by: Mapped[str | None] = mapped_column(String(128), nullable=True)  # owner of the daemon that added it
    created_at: Mapped[float] = mapped_column(Float)


TABLES = [t.name for t in Base.metadata.sorted_tables]
