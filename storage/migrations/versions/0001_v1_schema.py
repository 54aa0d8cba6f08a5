"""The map schema of semslam 0.1.0 (``schema_version`` 1), the base of every later revision.

Frozen: these are the tables exactly as that release's ``Base.metadata.create_all`` made them (a copy, not an
import of ``storage.schema``, which moves on with later revisions). A map made by that release has these tables
and no ``alembic_version``; ``open_map_store`` stamps it with this revision and upgrades it from here. A fresh
map is made by running every revision from this one.

Revision ID: 0001
Revises: (none)
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

# BIGINT on PostgreSQL, INTEGER (the rowid alias) on SQLite.
_Id = sa.BigInteger().with_variant(sa.Integer(), "sqlite")
_AUTOINC = {"sqlite_autoincrement": True}  # SQLite AUTOINCREMENT: a deleted row's id is never handed out again

V1 = sa.MetaData()

sa.Table(
    "schema_version", V1,
    sa.Column("version", sa.Integer, primary_key=True, autoincrement=False),
    sa.Column("created_at", sa.Float, nullable=False),
    sa.Column("software", sa.String(64), nullable=False),
)
CHANGE_COUNTER = sa.Table(
    "change_counter", V1,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=False),
    sa.Column("value", _Id, nullable=False),
)
sa.Table(
    "robot", V1,
    sa.Column("id", sa.String(128), primary_key=True),
    sa.Column("first_seen", sa.Float, nullable=False),
    sa.Column("last_seen", sa.Float, nullable=False),
    sa.Column("last_place_id", _Id, sa.ForeignKey("place.id"), nullable=True),
    sa.Column("last_frame_id", _Id, nullable=True),
    sa.Column("last_seq", sa.BigInteger, nullable=True),
    sa.Column("last_session_id", _Id, nullable=True),
)
sa.Table(
    "session", V1,
    sa.Column("id", _Id, sa.Identity(), primary_key=True),
    sa.Column("robot_id", sa.String(128), sa.ForeignKey("robot.id"), nullable=False, index=True),
    sa.Column("started", sa.Float, nullable=False),
    sa.Column("ended", sa.Float, nullable=True),
    **_AUTOINC,
)
sa.Table(
    "place", V1,
    sa.Column("id", _Id, sa.Identity(), primary_key=True),
    sa.Column("first_seen", sa.Float, nullable=False),
    sa.Column("last_seen", sa.Float, nullable=False),
    sa.Column("visit_count", sa.Integer, nullable=False),
    sa.Column("created_by", sa.String(128), nullable=True),
    sa.Column("reference_frame_id", _Id,
              sa.ForeignKey("frame.id", use_alter=True, name="fk_place_reference_frame"), nullable=True),
    sa.Column("label", sa.String(256), nullable=True, index=True),
    sa.Column("note", sa.Text, nullable=True),
    sa.Column("rev", _Id, nullable=False),
    sa.Index("ix_place_rev", "rev"),
    sa.Index("ix_place_last_seen", "last_seen"),
    **_AUTOINC,
)
sa.Table(
    "place_robot", V1,
    sa.Column("place_id", _Id, sa.ForeignKey("place.id", ondelete="CASCADE"), primary_key=True),
    sa.Column("robot_id", sa.String(128), sa.ForeignKey("robot.id"), primary_key=True, index=True),
)
sa.Table(
    "frame", V1,
    sa.Column("id", _Id, sa.Identity(), primary_key=True),
    sa.Column("robot_id", sa.String(128), sa.ForeignKey("robot.id"), nullable=False),
    sa.Column("session_id", _Id, sa.ForeignKey("session.id"), nullable=True),
    sa.Column("seq", sa.BigInteger, nullable=False),
    sa.Column("stamp", sa.Float, nullable=False),
    sa.Column("place_id", _Id, sa.ForeignKey("place.id"), nullable=False),
    sa.Column("kind", sa.String(16), nullable=False),
    sa.Column("source", sa.String(1024), nullable=True),
    sa.Column("grid_rows", sa.Integer, nullable=True),
    sa.Column("grid_cols", sa.Integer, nullable=True),
    sa.Column("category_grid", sa.LargeBinary, nullable=True),
    sa.Column("descriptor", sa.JSON, nullable=True),
    sa.Column("similarity", sa.Float, nullable=True),
    sa.Column("thumbnail", sa.LargeBinary, nullable=True),
    sa.Column("thumbnail_type", sa.String(32), nullable=True),
    sa.Index("ix_frame_place_id", "place_id", "id"),
    sa.Index("ix_frame_robot_seq", "robot_id", "seq"),
    sa.CheckConstraint("kind IN ('place', 'revisit', 'sampled')", name="ck_frame_kind"),
    **_AUTOINC,
)
sa.Table(
    "frame_vector", V1,
    sa.Column("frame_id", _Id, sa.ForeignKey("frame.id", ondelete="CASCADE"), primary_key=True),
    sa.Column("channel", sa.String(64), primary_key=True),
    sa.Column("data", sa.LargeBinary, nullable=False),
    sa.Index("ix_frame_vector_channel", "channel", "frame_id"),
)
sa.Table(
    "edge", V1,
    sa.Column("id", _Id, sa.Identity(), primary_key=True),
    sa.Column("src", _Id, sa.ForeignKey("place.id"), nullable=False),
    sa.Column("dst", _Id, sa.ForeignKey("place.id"), nullable=False),
    sa.Column("lo", _Id, nullable=False),
    sa.Column("hi", _Id, nullable=False),
    sa.Column("kind", sa.String(16), nullable=False),
    sa.Column("score", sa.Float, nullable=True),
    sa.Column("robot_id", sa.String(128), nullable=True),
    sa.Column("created_at", sa.Float, nullable=False),
    sa.Column("updated_at", sa.Float, nullable=False),
    sa.Column("count", sa.Integer, nullable=False),
    sa.Column("removed", sa.Boolean, nullable=False),
    sa.Column("note", sa.Text, nullable=True),
    sa.Column("rev", _Id, nullable=False),
    sa.UniqueConstraint("lo", "hi", "kind", name="uq_edge_pair_kind"),
    sa.CheckConstraint("kind IN ('traversal', 'revisit', 'operator')", name="ck_edge_kind"),
    sa.CheckConstraint("lo < hi", name="ck_edge_order"),
    sa.Index("ix_edge_rev", "rev"),
    sa.Index("ix_edge_hi", "hi"),
    **_AUTOINC,
)
sa.Table(
    "art_meta", V1,
    sa.Column("owner", sa.String(128), primary_key=True),
    sa.Column("state", sa.JSON, nullable=False),
    sa.Column("saved_at", sa.Float, nullable=False),
)
sa.Table(
    "art_row", V1,
    sa.Column("owner", sa.String(128), primary_key=True),
    sa.Column("name", sa.String(256), primary_key=True),
    sa.Column("row", sa.Integer, primary_key=True, autoincrement=False),
    sa.Column("data", sa.LargeBinary, nullable=False),
)
sa.Table(
    "patch_memory", V1,
    sa.Column("owner", sa.String(128), primary_key=True),
    sa.Column("category", sa.Integer, primary_key=True, autoincrement=False),
    sa.Column("signature", sa.LargeBinary, nullable=False),
    sa.Column("pixels", sa.LargeBinary, nullable=False),
    sa.Column("pixels_type", sa.String(32), nullable=False),
    sa.Column("source_frame_id", _Id, sa.ForeignKey("frame.id", ondelete="SET NULL"), nullable=True),
    sa.Column("source", sa.String(1024), nullable=True),
    sa.Column("distance", sa.Float, nullable=False),
    sa.Column("updated_at", sa.Float, nullable=False),
)


def upgrade() -> None:
    bind = op.get_bind()
    V1.create_all(bind)
    bind.execute(CHANGE_COUNTER.insert().values(id=1, value=0))


def downgrade() -> None:
    V1.drop_all(op.get_bind())
