"""art generation: ``art_meta.generation`` counts the saves of an owner's state, so a writer whose cached row blocks
are not the last save's re-reads them before writing only the changed blocks (two writers of one owner can no
longer leave row blocks of one save under the skeleton of another). Existing rows start at 0.

Revision ID: 0004
Revises: 0003
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("art_meta", sa.Column("generation", sa.BigInteger(), nullable=False, server_default="0"))


def downgrade() -> None:
    with op.batch_alter_table("art_meta", recreate="always") as batch:
        batch.drop_column("generation")
