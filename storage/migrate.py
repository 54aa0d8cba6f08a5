"""Schema versions of a map: Alembic revisions in ``storage/migrations/versions``, run programmatically.

A map's version is its Alembic revision (table ``alembic_version``). ``0001`` is the schema of semslam 0.1.0,
whose maps have ``schema_version`` 1 and no ``alembic_version``: they count as ``0001`` (and get stamped so on
their first writable open). ``schema_version`` stays as the creating-software marker (version 1 = an
Alembic-managed semslam map, when and by which software it was made); a different number is a map this
software cannot read at all.

``bring_to_head`` runs under the map's write lock (SQLite ``BEGIN IMMEDIATE``; PostgreSQL an advisory lock in
the same transaction), and every revision of one upgrade runs in that one transaction: two processes opening
an outdated map at once upgrade it once (the second waits, then finds it at head), and a failed upgrade leaves
the map as it was. On SQLite it uses its own connection with ``foreign_keys=OFF`` (SQLite's table rebuild
procedure: a rebuilt table must not cascade deletes) and checks ``PRAGMA foreign_key_check`` before committing.

Drafting a new revision: ``storage.migration_draft`` (docs: the storage page, "adding a migration").
"""

from __future__ import annotations

import functools
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

if logging.getLogger("alembic").level == logging.NOTSET:  # Alembic's INFO chatter (plugins at import, impl per
    logging.getLogger("alembic").setLevel(logging.WARNING)  # run); ours says what was upgraded. Explicit level kept.

from alembic import command  # noqa: E402
from alembic.config import Config  # noqa: E402
from alembic.script import ScriptDirectory  # noqa: E402
from sqlalchemy import Connection, inspect, text  # noqa: E402

from . import schema as S  # noqa: E402, N812
from .engines import Engines, sqlite_engine  # noqa: E402
from .records import SchemaVersionError, StorageError  # noqa: E402

log = logging.getLogger(__name__)

SOFTWARE = "semslam 0.1.0"
MIGRATIONS = Path(__file__).with_name("migrations")
V1_REVISION = "0001"  # the schema of the maps with schema_version 1 and no alembic_version
ADVISORY_LOCK_KEY = 7412093  # PostgreSQL: one process at a time creates / upgrades a map in a database
#: folders of revision files (tests add one with revisions of their own)
VERSION_LOCATIONS: list[Path] = [MIGRATIONS / "versions"]


def alembic_config(connection: Connection | None = None) -> Config:
    """The Alembic configuration of the map schema (no alembic.ini); ``connection``: the one env.py migrates."""
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS).replace("%", "%%"))
    cfg.set_main_option("path_separator", "os")
    cfg.set_main_option("version_locations", os.pathsep.join(str(p) for p in VERSION_LOCATIONS).replace("%", "%%"))
    cfg.set_main_option("file_template", "%%(rev)s_%%(slug)s")
    cfg.attributes["connection"] = connection
    return cfg


@functools.cache
def scripts() -> ScriptDirectory:
    return ScriptDirectory.from_config(alembic_config())


def known_revisions() -> list[str]:
    """Every revision this software has, oldest first."""
    return [s.revision for s in reversed(list(scripts().walk_revisions()))]


def head() -> str:
    """The revision this software writes (the newest)."""
    heads = scripts().get_heads()
    if len(heads) != 1:
        raise SchemaVersionError(f"this software's migrations have {len(heads)} heads {sorted(heads)}: two "
                                 "revisions revise the same one; renumber the newer (down_revision = the other)")
    return heads[0]


@dataclass(frozen=True)
class MapRevision:
    """What a database holds: ``revision`` None for no map; ``stamped`` False for a 0.1.0 map (no alembic_version)."""

    revision: str | None
    stamped: bool = True


def map_revision(conn: Connection, where: str) -> MapRevision:
    """The map's revision; ``SchemaVersionError`` for a map this software cannot open (newer, foreign, damaged)."""
    names = set(inspect(conn).get_table_names())
    ours = set(S.TABLES) | {"alembic_version"}
    if "schema_version" not in names:
        if names & ours:
            raise SchemaVersionError(f"{where}: has tables {sorted(names & ours)} but no schema_version table: "
                                     "not a map this software made")
        return MapRevision(None)
    versions = [r[0] for r in conn.execute(text("SELECT version FROM schema_version"))]
    if versions != [S.SCHEMA_VERSION]:
        found = max(versions) if versions else "none"
        raise SchemaVersionError(
            f"{where}: map schema version {found}, but this software ({SOFTWARE}) reads version {S.SCHEMA_VERSION} "
            f"maps only (their later changes are Alembic revisions); open it with a matching semslam version")
    if "alembic_version" not in names:
        return MapRevision(V1_REVISION, stamped=False)
    revs = [r[0] for r in conn.execute(text("SELECT version_num FROM alembic_version"))]
    if not revs:
        return MapRevision(V1_REVISION, stamped=False)
    known = known_revisions()
    unknown = [r for r in revs if r not in known]
    if unknown or len(revs) > 1:
        raise SchemaVersionError(
            f"{where}: map at schema revision {', '.join(revs)}, which this software ({SOFTWARE}) does not know "
            f"(it knows {', '.join(known)}; head {head()}): the map was made or upgraded by a newer semslam; "
            "open it with that version")
    return MapRevision(revs[0])


def check_complete(conn: Connection, where: str) -> None:
    """A map at head must have every table of the ORM schema."""
    missing = set(S.TABLES) - set(inspect(conn).get_table_names())
    if missing:
        raise SchemaVersionError(f"{where}: schema revision {head()} but tables {sorted(missing)} are missing: "
                                 "damaged map")


def outdated_message(where: str, found: MapRevision) -> str:
    state = f"revision {found.revision}" + ("" if found.stamped else " (schema_version 1, before Alembic)")
    return (f"{where}: map at schema {state}, this software needs revision {head()}; a read-only open never "
            f"upgrades: run `semslam migrate {where}` once (or open the map with a writer, e.g. the daemon)")


def run_upgrade(conn: Connection, found: MapRevision) -> None:
    cfg = alembic_config(conn)
    if found.revision is not None and not found.stamped:
        command.stamp(cfg, V1_REVISION)
    command.upgrade(cfg, "head")
    if found.revision is None:
        conn.execute(S.SchemaVersion.__table__.insert().values(
            version=S.SCHEMA_VERSION, created_at=time.time(), software=SOFTWARE))


def bring_to_head(engines: Engines, *, create: bool, where: str, busy_ms: int) -> tuple[MapRevision, bool]:
    """Create (with ``create``) or upgrade the map to head under its write lock. Returns (what the map was when
    the lock was held, whether this call changed it); ``StorageError`` for no map and ``create=False``."""
    own = engines.dialect == "sqlite" and not engines.memory
    engine = sqlite_engine(engines.url, writer=True, busy_ms=busy_ms, foreign_keys=False, pooled=False) if own \
        else engines.write
    try:
        with engine.begin() as conn:
            if engines.dialect == "postgresql":  # two daemons opening a map at once: one creates / upgrades it
                conn.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": ADVISORY_LOCK_KEY})
            found = map_revision(conn, where)
            target = head()
            if found.revision == target and found.stamped:
                check_complete(conn, where)
                return found, False
            if found.revision is None and not create:
                raise StorageError(f"{where}: no semslam map there (open with create=True to make one)")
            if found.revision is None:
                log.info("%s: creating a new map at schema revision %s", where, target)
            else:
                log.info("%s: upgrading the map schema from revision %s%s to %s", where, found.revision,
                         "" if found.stamped else " (schema_version 1, unstamped)", target)
            run_upgrade(conn, found)
            if engines.dialect == "sqlite":
                bad = conn.exec_driver_sql("PRAGMA foreign_key_check").fetchall()
                if bad:
                    raise StorageError(f"{where}: the schema upgrade to {target} broke {len(bad)} foreign keys "
                                       f"(first: {tuple(bad[0])}); rolled back, the map is unchanged")
            check_complete(conn, where)
            return found, True
    finally:
        if own:
            engine.dispose()
