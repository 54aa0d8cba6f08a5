"""frame pose: the robot's pose (x, y, z in m, yaw in rad) when a kept frame was taken; NULL for frames without one
(every frame of a map made before this revision).

Revision ID: 0003
Revises: 0002
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

_COLUMNS = ("pose_x", "pose_y", "pose_z", "pose_yaw")


def upgrade() -> None:
    for name in _COLUMNS:  # nullable: existing rows get NULL, no table rebuild (SQLite ALTER TABLE ADD COLUMN)
        op.add_column("frame", sa.Column(name, sa.Float(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("frame", recreate="always", table_kwargs={"sqlite_autoincrement": True}) as batch:
        for name in reversed(_COLUMNS):
            batch.drop_column(name)
