"""Place words (issue 15): table ``place_word`` (per place and word the sum of its frames' scores and the
operator's pin / hide) and ``place.word_frames`` (how many frames were described; existing places start at 0
and gain words with their next frames).

Revision ID: 0002
Revises: 0001
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

# BIGINT on PostgreSQL, INTEGER (the rowid alias) on SQLite, as place.id
_Id = sa.BigInteger().with_variant(sa.Integer(), "sqlite")


def upgrade() -> None:
    op.create_table(
        "place_word",
        sa.Column("place_id", _Id, sa.ForeignKey("place.id", ondelete="CASCADE"), primary_key=True),
        sa.Column("word", sa.String(64), primary_key=True),
        sa.Column("total", sa.Float, server_default="0", nullable=False),
        sa.Column("state", sa.String(8), nullable=True),
        sa.CheckConstraint("state IS NULL OR state IN ('pinned', 'hidden')", name="ck_place_word_state"),
    )
    op.create_index("ix_place_word_word", "place_word", ["word", "place_id"])
    # ALTER TABLE ADD COLUMN on both backends (no table rebuild): existing places get 0
    op.add_column("place", sa.Column("word_frames", sa.Integer, server_default="0", nullable=False))


def downgrade() -> None:
    with op.batch_alter_table("place", table_kwargs={"sqlite_autoincrement": True}) as b:
        b.drop_column("word_frames")
    op.drop_index("ix_place_word_word", table_name="place_word")
    op.drop_table("place_word")
