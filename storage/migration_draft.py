"""Draft the next schema revision from ``storage.schema`` (Alembic autogenerate)::

    .venv/bin/python -m storage.migration_draft "frame pose"

writes ``storage/migrations/versions/<next number>_<slug>.py`` with ``down_revision`` = the current head and the
operations Alembic finds between a scratch SQLite map at head and the ORM schema. Review it: a draft is a start,
not a migration (docs: the storage page, "adding a migration").
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from alembic import command
from sqlalchemy import create_engine
from sqlalchemy.pool import NullPool

from .migrate import MapRevision, alembic_config, known_revisions, run_upgrade, scripts


def draft_revision(message: str) -> Path:
    """Write the draft of the next revision; returns its path."""
    rev_id = f"{max(int(r) for r in known_revisions() if r.isdigit()) + 1:04d}"
    with tempfile.TemporaryDirectory() as tmp:
        engine = create_engine(f"sqlite:///{tmp}/draft.db", poolclass=NullPool)
        try:
            with engine.begin() as conn:
                run_upgrade(conn, MapRevision(None))
                script = command.revision(alembic_config(conn), message=message, autogenerate=True, rev_id=rev_id)
        finally:
            engine.dispose()
    scripts.cache_clear()
    return Path(script.path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m storage.migration_draft", description=__doc__.split("::")[0])
    parser.add_argument("message", help="what the revision changes, e.g. 'frame pose' (also the file name)")
    args = parser.parse_args(argv)
    print(f"wrote {draft_revision(args.message)}: review it, then test it (docs: adding a migration)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
