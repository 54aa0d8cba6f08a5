"""`semslam simulate`: render a simulated robot tour (frames + sequence.txt + revisits.csv + poses.csv)."""

from __future__ import annotations

import argparse

HELP = "render a simulated indoor robot tour with ground truth (revisits, poses, areas)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output directory (created)")
    parser.add_argument("--seed", type=int, default=0, help="world and route seed (default 0)")
    parser.add_argument("--frames", type=int, default=1200,
                        help="frames over the whole tour (default 1200: ~0.17 m or 7 degrees per frame)")
    parser.add_argument("--size", default="640x480", help="image size WIDTHxHEIGHT (default 640x480)")
    parser.add_argument("--format", default="png", choices=("png", "jpg"), help="frame file format (default png)")
    parser.add_argument("--noise", type=float, default=None, help="sensor noise sigma in grey levels (default 2)")


def run(args: argparse.Namespace) -> int:
    import sys
    import time

    from simulator import generate_tour, parse_size
    from simulator.tour import check_frames
    from simulator.writer import NOISE_SIGMA

    try:
        size = parse_size(args.size)
        check_frames(args.frames)
    except ValueError as exc:
        print(f"semslam simulate: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    noise = NOISE_SIGMA if args.noise is None else args.noise
    run_ = generate_tour(args.out, seed=args.seed, frames=args.frames, size=size, fmt=args.format, noise_sigma=noise)
    dt = time.perf_counter() - t0
    n_rev = len(set(run_.revisits[:, 0].tolist())) if len(run_.revisits) else 0
    n_changes = int((run_.tour.area[1:] != run_.tour.area[:-1]).sum())
    print(f"wrote {len(run_.tour)} frames ({size[0]}x{size[1]} {args.format}) to {run_.out_dir} in {dt:.1f} s; "
          f"{len(set(run_.tour.area.tolist()))} areas, {n_changes} area changes, "
          f"{n_rev} frames with a true revisit ({len(run_.revisits)} rows in revisits.csv)")
    return 0
