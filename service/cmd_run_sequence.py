"""``semslam run-sequence SRC --out results.jsonl``: a frame sequence through the Mapper offline (no network).

One JSON object per line per frame, in order::

    {"frame": i, "source": "...", "place_id": p, "new_place": bool, "similarity": s,
     "revisit": {"place_id": q, "frame": j, "score": x} | null,
     "candidates": [{"frame": j, "place_id": q, "score": x}, ...],
     "pose": [x, y, z, yaw] | null, "ms": t}

``ms``: the frame's processing time in the mapper (wall milliseconds of ``Mapper.process_frame``, reading the
frame excluded).

A bag (rosbag2 folder / ``.mcap`` / ``.db3`` / ROS 1 ``.bag``) is read through ``service.bag_source``: ``--topic``
picks the image topic, the header stamps are the frames' stamps, ``--odom-topic`` (``nav_msgs/Odometry`` or a TF
child frame) gives each frame the pose nearest in time.

``frame`` indices are 0-based positions in SRC; ``revisit.frame`` / ``candidates[].frame`` are the SRC positions
of the stored frames that matched (frames stored by an earlier run on the same ``--db`` have no position in this
SRC: they are reported as ``null`` with their ``frame_id``).
"""

from __future__ import annotations

import argparse
import json
import sys

HELP = "run a frame sequence (directory, sequence.txt, glob, video, bag) through the mapper; write JSONL results"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("src", help="directory (sorted file names), sequence.txt listing, glob, video file, or bag "
                        "(rosbag2 folder, .mcap, .db3, ROS 1 .bag)")
    parser.add_argument("--topic", default=None, help="bags: the image topic (default: the only one)")
    parser.add_argument("--odom-topic", default=None,
                        help="bags: nav_msgs/Odometry topic or TF child frame giving each frame its pose")
    parser.add_argument("--out", required=True, help="results file (JSON lines)")
    parser.add_argument("--db", default=None, help="map database: a path (SQLite) or SQLAlchemy URL "
                        "(default: a fresh in-memory map)")
    parser.add_argument("--config", default=None, help="TOML settings file")
    parser.add_argument("--robot", default="robot0", help="robot id the frames are attributed to")
    parser.add_argument("--fps", type=float, default=10.0,
                        help="stamp = index / fps (default 10; bags: the header stamps)")
    parser.add_argument("--limit", type=int, default=None, help="process only the first N frames")
    parser.add_argument("--skip-unreadable", action="store_true",
                        help="skip frames that cannot be read (with a warning) instead of stopping")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _url(db: str | None) -> str:
    if db is None:
        return "sqlite://"
    return db if "://" in db else f"sqlite:///{db}"


def run(args: argparse.Namespace) -> int:
    import inspect

    import cv2
    from tqdm import tqdm

    from service.config import load_settings
    from service.frame_source import FrameSourceError, open_frame_source
    from service.mapper import Mapper
    from storage import StorageError, open_map_store

    cv2.setNumThreads(1)
    try:
        settings = load_settings(args.config)
    except ValueError as exc:
        print(f"semslam run-sequence: {exc}", file=sys.stderr)
        return 2
    try:
        source = open_frame_source(args.src, skip_unreadable=args.skip_unreadable, topic=args.topic,
                                   odom_topic=args.odom_topic)
    except FrameSourceError as exc:
        print(f"semslam run-sequence: {exc}", file=sys.stderr)
        return 2
    try:
        store = open_map_store(_url(args.db), keep_last_frames=settings.storage.keep_last_frames,
                               busy_timeout_s=settings.storage.busy_timeout_s)
    except StorageError as exc:
        print(f"semslam run-sequence: {exc}", file=sys.stderr)
        return 2
    total = len(source) if args.limit is None else min(args.limit, len(source))
    index_of: dict[int, int] = {}  # stored frame id -> position in SRC
    mapper = Mapper(store, settings)

    def process(robot, image, *, seq, stamp, source, pose):
        if pose is not None and takes_pose:
            return mapper.process_frame(robot, image, seq=seq, stamp=stamp, source=source, pose=pose)
        return mapper.process_frame(robot, image, seq=seq, stamp=stamp, source=source)

    takes_pose = "pose" in inspect.signature(mapper.process_frame).parameters
    bar = tqdm(total=total, unit="frame", disable=args.no_progress or not sys.stderr.isatty(), file=sys.stderr)
    try:
        with open(args.out, "w") as out:
            for i, name, image in source:
                if i >= total:
                    break
                info = source.frame_info(i)
                stamp = info.stamp if info.stamp is not None else i / args.fps
                try:
                    res = process(args.robot, image, seq=i, stamp=stamp, source=name, pose=info.pose)
                except ValueError as exc:  # a bad frame: counted, reported, the run goes on
                    print(f"semslam run-sequence: frame {i} ({name}): {exc}", file=sys.stderr)
                    mapper.stats["errors"] += 1
                    bar.update(1)
                    continue
                if res.frame_id is not None:
                    index_of[res.frame_id] = i

                def ref(fid: int) -> dict:
                    j = index_of.get(fid)
                    return {"frame": j} if j is not None else {"frame": None, "frame_id": fid}

                line = {
                    "frame": i, "source": name, "place_id": res.place_id, "new_place": res.new_place,
                    "similarity": round(res.similarity, 4),
                    "revisit": None if res.revisit is None else {
                        "place_id": res.revisit.place_id, **ref(res.revisit.frame_id),
                        "score": round(res.revisit.score, 4)},
                    "candidates": [{**ref(c.frame_id), "place_id": c.place_id, "score": round(c.score, 4)}
                                   for c in res.candidates],
                    "pose": None if info.pose is None else [round(v, 6) for v in info.pose],
                    "ms": round(res.timings_ms.get("total", float("nan")), 3),
                }
                out.write(json.dumps(line) + "\n")
                bar.update(1)
    finally:
        bar.close()
        mapper.close()
        store.close()
    s = mapper.stats
    print(f"{s['frames']} frames, {s['places']} new places, {s['revisits']} revisits, "
          f"{mapper.pipeline.art.n_categories} ART categories ([core] profile {mapper.profile}), "
          f"{s['keyframes']} keyframes stored, {s['errors']} bad frames -> {args.out}", file=sys.stderr)
    return 0
