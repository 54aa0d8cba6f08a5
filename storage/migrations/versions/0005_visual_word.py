"""visual word: the map's visual vocabulary as an append-only table shared by every daemon (ids from the
database). A map's existing vocabulary (the ``default:orb-vocabulary`` ART-store state; without one, the largest
``*:orb-vocabulary``) becomes its rows with ids 0..n-1, its word positions, so the stored keyframes' ``words``
vectors keep their meaning; the per-owner vocabulary states are removed.

Revision ID: 0005
Revises: 0004
"""

from __future__ import annotations

import time

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

_Id = sa.BigInteger().with_variant(sa.Integer(), "sqlite")
_SUFFIX = ":orb-vocabulary"
_WORD_BYTES = 32


def _legacy_words(conn) -> tuple[str | None, bytes]:
    meta = sa.table("art_meta", sa.column("owner", sa.String), sa.column("state", sa.JSON))
    rows = sa.table("art_row", sa.column("owner", sa.String), sa.column("name", sa.String),
                    sa.column("row", sa.Integer), sa.column("data", sa.LargeBinary))
    found: dict[str, int] = {}
    for owner, state in conn.execute(sa.select(meta.c.owner, meta.c.state).where(meta.c.owner.like(f"%{_SUFFIX}"))):
        ref = (state or {}).get("words") if isinstance(state, dict) else None
        if isinstance(ref, dict) and ref.get("shape"):
            found[owner] = int(ref["shape"][0])
    if not found:
        return None, b""
    owner = f"default{_SUFFIX}" if f"default{_SUFFIX}" in found else max(found, key=found.get)
    data = b"".join(bytes(d) for (d,) in conn.execute(
        sa.select(rows.c.data).where(rows.c.owner == owner, rows.c.name == "/words").order_by(rows.c.row)))
    n = min(found[owner], len(data) // _WORD_BYTES)
    return owner, data[: n * _WORD_BYTES]


def upgrade() -> None:
    op.create_table(
        "visual_word",
        sa.Column("id", _Id, sa.Identity(), primary_key=True),
        sa.Column("descriptor", sa.LargeBinary(), nullable=False),
        sa.Column("created_by", sa.String(128), nullable=True),
        sa.Column("created_at", sa.Float(), nullable=False),
        sqlite_autoincrement=True,
    )
    conn = op.get_bind()
    owner, data = _legacy_words(conn)
    if data:
        t = sa.table("visual_word", sa.column("id", _Id), sa.column("descriptor", sa.LargeBinary),
                     sa.column("created_by", sa.String), sa.column("created_at", sa.Float))
        now, by = time.time(), owner[: -len(_SUFFIX)]
        n = len(data) // _WORD_BYTES
        for i in range(0, n, 5000):
            conn.execute(t.insert(), [{"id": j, "descriptor": data[j * _WORD_BYTES : (j + 1) * _WORD_BYTES],
                                       "created_by": by, "created_at": now} for j in range(i, min(n, i + 5000))])
        if conn.dialect.name == "postgresql":  # the identity goes on after the copied ids
            conn.execute(sa.text("SELECT setval(pg_get_serial_sequence('visual_word', 'id'), :n, false)"), {"n": n})
    for table in ("art_row", "art_meta"):
        op.execute(sa.text(f"DELETE FROM {table} WHERE owner LIKE :p").bindparams(p=f"%{_SUFFIX}"))


def downgrade() -> None:
    op.drop_table("visual_word")
