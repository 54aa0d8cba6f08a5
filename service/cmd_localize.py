"""``semslam localize QUERIES --db MAP --out loc.jsonl``: match frames to a saved map without changing it.

Localization mode (as RTAB-Map's): the map is opened read-only; each frame of QUERIES (any source ``run-sequence``
reads: a directory, a ``sequence.txt`` listing, a glob, a video, a bag) is described without learning (no ART
category, no visual word, no place, no write) and matched to the stored keyframes. By default the robot's own
temporal filter accumulates evidence over its recent frames, so a robot driving along a mapped route is
recognised even where one frame alone is ambiguous (``--single``: every frame alone, as the Zenoh / HTTP lookup).
One JSON object per line per frame, in order::

    {"frame": i, "source": "...", "place_id": q | null, "frame_id": j | null, "score": x | null,
     "verified": bool, "map_source": "..." | null,
     "candidates": [{"place_id": q, "frame_id": j, "score": x, "verified": bool}, ...]}

``place_id`` / ``frame_id`` / ``score``: the best candidate (null when the map has none); ``verified``: its score
reaches ``revisit.threshold`` (the place the robot is at; an unverified best candidate is a guess);
``map_source``: the stored frame's source name (what ``run-sequence`` was given when it mapped it).
"""

from __future__ import annotations

import argparse
import json
import sys

HELP = "match a frame sequence to a saved map (read-only; no places added, nothing learned); write JSONL results"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("src", help="directory (sorted file names), sequence.txt listing, glob, or video file")
    parser.add_argument("--db", required=True, help="the saved map: a path (SQLite) or SQLAlchemy URL")
    parser.add_argument("--out", required=True, help="results file (JSON lines)")
    parser.add_argument("--config", default=None, help="TOML settings file (the map's core / revisit settings)")
    parser.add_argument("--robot", default="localize", help="robot id of the temporal filter")
    parser.add_argument("--k", type=int, default=5, help="candidates per frame (default 5)")
    parser.add_argument("--single", action="store_true",
                        help="every frame on its own (no temporal filter over the robot's recent frames)")
    parser.add_argument("--fps", type=float, default=10.0, help="stamp = index / fps (default 10)")
    parser.add_argument("--limit", type=int, default=None, help="process only the first N frames")
    parser.add_argument("--skip-unreadable", action="store_true",
                        help="skip frames that cannot be read (with a warning) instead of stopping")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import cv2
    from tqdm import tqdm

    from service.cmd_run_sequence import _url
    from service.config import load_settings
    from service.frame_source import FrameSourceError, open_frame_source
    from service.mapper import Mapper
    from storage import StorageError, open_map_store

    cv2.setNumThreads(1)
    if args.k < 1:
        print("semslam localize: --k must be at least 1", file=sys.stderr)
        return 2
    try:
        settings = load_settings(args.config)
    except ValueError as exc:
        print(f"semslam localize: {exc}", file=sys.stderr)
        return 2
    try:
        source = open_frame_source(args.src, skip_unreadable=args.skip_unreadable)
    except FrameSourceError as exc:
        print(f"semslam localize: {exc}", file=sys.stderr)
        return 2
    try:
        store = open_map_store(_url(args.db), read_only=True, busy_timeout_s=settings.storage.busy_timeout_s)
    except StorageError as exc:
        print(f"semslam localize: {exc}", file=sys.stderr)
        return 2
    total = len(source) if args.limit is None else min(args.limit, len(source))
    sources: dict[int, str | None] = {}
    n = verified = errors = 0
    bar = tqdm(total=total, unit="frame", disable=args.no_progress or not sys.stderr.isatty(), file=sys.stderr)
    try:
        mapper = Mapper(store, settings)
        if len(mapper.detector) == 0:
            print(f"semslam localize: the map {args.db} has no keyframes to localize against", file=sys.stderr)
            return 2
        with open(args.out, "w") as out:
            for i, name, image in source:
                if i >= total:
                    break
                try:
                    loc = mapper.localize(args.robot, image, seq=i, stamp=i / args.fps, k=args.k,
                                          sequence=not args.single)
                except ValueError as exc:  # a bad frame: counted, reported, the run goes on
                    print(f"semslam localize: frame {i} ({name}): {exc}", file=sys.stderr)
                    errors += 1
                    bar.update(1)
                    continue
                if loc.frame_id is not None and loc.frame_id not in sources:
                    sources[loc.frame_id] = store.get_frame(loc.frame_id, vectors=False, thumbnail=False).source
                line = {"frame": i, "source": name, "place_id": loc.place_id, "frame_id": loc.frame_id,
                        "score": None if loc.score is None else round(loc.score, 4), "verified": loc.verified,
                        "map_source": sources.get(loc.frame_id),
                        "candidates": [{"place_id": c.place_id, "frame_id": c.frame_id, "score": round(c.score, 4),
                                        "verified": c.verified} for c in loc.candidates]}
                out.write(json.dumps(line) + "\n")
                n += 1
                verified += loc.verified
                bar.update(1)
    finally:
        bar.close()
        store.close()
    print(f"{n} frames localized, {verified} verified, {errors} bad frames -> {args.out}", file=sys.stderr)
    return 0
