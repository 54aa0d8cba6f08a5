"""`semslam export`: the place graph of a map database as GraphML or node-link JSON, or the whole map (frames,
places, edges, events) as an MCAP recording for Foxglove (``--mcap FILE``, api/foxglove_mcap.py)."""

from __future__ import annotations

import argparse

HELP = "export the place graph of a map as GraphML / node-link JSON, or the map as an MCAP file for Foxglove"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("database_url", nargs="?", default=None,
                        help="SQLAlchemy URL of the map (default: storage.database_url of --config / SEMSLAM_*)")
    parser.add_argument("--config", default=None, help="settings TOML file (for the default database URL)")
    parser.add_argument("-o", "--output", default="-", help="output file (default: standard output)")
    parser.add_argument("--format", choices=("graphml", "json"), default=None,
                        help="graphml or json (node-link); default from the output suffix, else graphml")
    parser.add_argument("--robot", default=None, help="only places seen by this robot")
    parser.add_argument("--since", type=float, default=None, help="only places seen at or after this stamp")
    parser.add_argument("--until", type=float, default=None, help="only places seen at or before this stamp")
    parser.add_argument("--kinds", default=None,
                        help="comma-separated edge kinds to keep (traversal,revisit,operator; default all)")
    parser.add_argument("--mcap", metavar="FILE", default=None,
                        help="write the map (frames, places, edges, events) as an MCAP file Foxglove opens instead")
    parser.add_argument("--force", action="store_true", help="with --mcap: overwrite an existing file")


def _export_mcap(store, args: argparse.Namespace, kinds) -> int:
    import os
    import sys

    from api.foxglove_mcap import write_mcap
    from storage import PlaceGraph

    try:
        if os.path.exists(args.mcap) and not args.force:
            print(f"semslam export: {args.mcap} exists (--force overwrites it)", file=sys.stderr)
            return 2
        graph = PlaceGraph(store)
        sub = graph.subgraph(robot=args.robot, since=args.since, until=args.until, kinds=kinds)
        counts = write_mcap(store, args.mcap, sub, overwrite=args.force)
    finally:
        store.close()
    print(f"wrote {sub.number_of_nodes()} places, {sub.number_of_edges()} edges, {counts['images']} frame images, "
          f"{counts['events']} events and {counts['scenes']} scene updates (MCAP) to {args.mcap}", file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    import sys

    from storage import EDGE_KINDS, PlaceGraph, StorageError, open_map_store

    url = args.database_url
    if url is None:
        from service.config import load_settings

        try:
            url = load_settings(args.config).storage.database_url
        except ValueError as exc:
            print(f"semslam export: {exc}", file=sys.stderr)
            return 2
    kinds = None
    if args.kinds:
        kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
        bad = sorted(set(kinds) - set(EDGE_KINDS))
        if bad:
            print(f"semslam export: unknown edge kind(s) {bad}; known: {list(EDGE_KINDS)}", file=sys.stderr)
            return 2
    fmt = args.format or ("json" if args.output.endswith(".json") else "graphml")
    try:
        store = open_map_store(url, read_only=True)
    except StorageError as exc:
        print(f"semslam export: {exc}", file=sys.stderr)
        return 2
    if args.mcap is not None:
        return _export_mcap(store, args, kinds)
    try:
        graph = PlaceGraph(store)
        sub = graph.subgraph(robot=args.robot, since=args.since, until=args.until, kinds=kinds)
        text = graph.node_link_json(sub) if fmt == "json" else graph.graphml(sub)
    finally:
        store.close()
    if args.output == "-":
        try:
            sys.stdout.write(text if text.endswith("\n") else text + "\n")
            sys.stdout.flush()
        except BrokenPipeError:  # e.g. `semslam export ... | head`
            import os

            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    else:
        with open(args.output, "w", encoding="utf-8") as f:
            f.write(text)
        print(f"wrote {sub.number_of_nodes()} places and {sub.number_of_edges()} edges ({fmt}) to {args.output}",
              file=sys.stderr)
    return 0
