"""`semslam migrate`: bring a map database to this software's schema revision (or, with --check, say whether
it needs it). Any writer (the daemon, `run-sequence`) upgrades a map when it opens it; this command does it on
its own, e.g. before `semslam export` or `semslam localize`, which open maps read-only and never upgrade."""

from __future__ import annotations

import argparse

HELP = "upgrade a map database to this software's schema revision (--check: only tell)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("database_url", nargs="?", default=None,
                        help="SQLAlchemy URL of the map (default: storage.database_url of --config / SEMSLAM_*)")
    parser.add_argument("--config", default=None, help="settings TOML file (for the default database URL)")
    parser.add_argument("--check", action="store_true",
                        help="open read-only and only tell: exit 0 when up to date, 1 when the map needs an upgrade")


def run(args: argparse.Namespace) -> int:
    import sys

    from storage import SchemaVersionError, StorageError, open_map_store

    url = args.database_url
    if url is None:
        from service.config import load_settings

        try:
            url = load_settings(args.config).storage.database_url
        except ValueError as exc:
            print(f"semslam migrate: {exc}", file=sys.stderr)
            return 2
    try:
        store = open_map_store(url, read_only=args.check, create=False)
    except SchemaVersionError as exc:
        print(f"semslam migrate: {exc}", file=sys.stderr)
        return 1 if args.check and exc.outdated else 2
    except StorageError as exc:
        print(f"semslam migrate: {exc}", file=sys.stderr)
        return 2
    with store:
        revision = store.schema_revision()
        if store.upgraded_from is not None:
            print(f"{store.url}: upgraded from schema revision {store.upgraded_from} to {revision}")
        else:
            print(f"{store.url}: schema revision {revision}, up to date")
    return 0
