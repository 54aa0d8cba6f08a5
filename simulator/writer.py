"""Render a tour to disk in the benchmark datasets' layout (``sequence.txt`` + ``revisits.csv``), plus the
per-frame truth (``poses.csv``) and a ``world.json`` describing the run."""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simulator.render import DEFAULT_FOV_DEG, render
from simulator.tour import Tour, area_changes, ground_truth_revisits, make_tour, view_fractions
from simulator.world import AREAS, World, build_world

REVISIT_DISTANCE = 0.5  #: metres, camera positions of a true revisit
REVISIT_HEADING_DEG = 20.0
REVISIT_MIN_SEPARATION = 10.0  #: metres of effort between a frame and its match (recent frames excluded)
NOISE_SIGMA = 2.0  #: sensor noise, grey levels


@dataclass(frozen=True)
class TourRun:
    """What ``generate_tour`` wrote."""

    out_dir: Path
    world: World
    tour: Tour
    revisits: np.ndarray  # (M, 2) frame, match
    view_area: np.ndarray  # (N,) the area whose surfaces fill most of the frame
    frame_paths: tuple[str, ...]  # relative to out_dir, as in sequence.txt


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> ``(640, 480)``; a clear ``ValueError`` otherwise."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"size must look like 640x480, got {text!r}") from None
    if w < 8 or h < 8 or w > 8192 or h > 8192:
        raise ValueError(f"size {w}x{h} out of range (8..8192 per side)")
    return w, h


def iter_frames(
    seed: int = 0, frames: int = 1200, size: tuple[int, int] = (640, 480), noise_sigma: float = NOISE_SIGMA
) -> Iterator[tuple[int, np.ndarray, Tour, World]]:
    """In memory: ``(index, BGR image, tour, world)`` for each frame of the tour of ``seed``."""
    world = build_world(seed)
    tour = make_tour(world, frames, seed)
    for i in range(len(tour)):
        rng = np.random.default_rng([seed, i])
        img = render(world, tour.x[i], tour.y[i], tour.heading[i], size, noise_sigma=noise_sigma, rng=rng)
        yield i, img, tour, world


def generate_tour(
    out_dir: str | Path,
    seed: int = 0,
    frames: int = 1200,
    size: tuple[int, int] = (640, 480),
    fmt: str = "png",
    noise_sigma: float = NOISE_SIGMA,
    jpeg_quality: int = 90,
) -> TourRun:
    """Render the tour of ``seed`` with ``frames`` frames of ``size`` (width, height) into ``out_dir``:
    ``frames/NNNNNN.<fmt>``, ``sequence.txt``, ``revisits.csv`` (frame,match), ``poses.csv``
    (frame,x,y,heading,area,area_name,leg,view_area,view_fraction: ``area`` is where the camera is, ``view_area``
    the area whose surfaces fill most of the image) and ``world.json``. Deterministic per seed (byte-identical PNGs)."""
    import cv2  # heavy import only when writing files

    fmt = fmt.lower().lstrip(".")
    if fmt not in ("png", "jpg", "jpeg"):
        raise ValueError(f"frame format must be png or jpg, got {fmt!r}")
    ext = "jpg" if fmt in ("jpg", "jpeg") else "png"
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if ext == "jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 1]
    out = Path(out_dir)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    paths: list[str] = []
    world = build_world(seed)
    tour = make_tour(world, frames, seed)
    for i, img, _tour, _world in iter_frames(seed, frames, size, noise_sigma):
        rel = f"frames/{i:06d}.{ext}"
        if not cv2.imwrite(str(out / rel), img, params):
            raise OSError(f"could not write {out / rel}")
        paths.append(rel)
    views = view_fractions(world, tour)
    view_area = views.argmax(axis=1)
    revisits = ground_truth_revisits(tour, REVISIT_DISTANCE, REVISIT_HEADING_DEG, REVISIT_MIN_SEPARATION)
    (out / "sequence.txt").write_text("".join(p + "\n" for p in paths))
    with open(out / "revisits.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "match"])
        w.writerows(revisits.tolist())
    with open(out / "poses.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "x", "y", "heading", "area", "area_name", "leg", "view_area", "view_fraction"])
        for i in range(len(tour)):
            a, v = int(tour.area[i]), int(view_area[i])
            w.writerow([i, f"{tour.x[i]:.4f}", f"{tour.y[i]:.4f}", f"{tour.heading[i]:.5f}", a, world.names[a],
                        tour.leg[i], v, f"{views[i, v]:.3f}"])
    legs: list[dict] = []
    for i, leg in enumerate(tour.leg):
        if legs and legs[-1]["leg"] == leg:
            legs[-1]["last"] = i
        else:
            legs.append({"leg": leg, "first": i, "last": i})
    meta = {
        "generator": "semslam simulator",
        "seed": seed,
        "frames": len(tour),
        "size": list(size),
        "format": ext,
        "fov_deg": DEFAULT_FOV_DEG,
        "noise_sigma": noise_sigma,
        "effort_per_frame_m": float(tour.effort[1] - tour.effort[0]),
        # truth: the words a person gives each area's surfaces (AreaSpec.truth), for bench_words
        "areas": [{"id": i, "name": n, "truth": {r: list(w) for r, w in AREAS[i].truth.items()},
                   "words": AREAS[i].true_words()} for i, n in enumerate(world.names)],
        "area_changes": area_changes(tour).tolist(),
        "view_area_changes": area_changes(view_area).tolist(),
        "legs": legs,
        "revisit_tolerance": {"distance_m": REVISIT_DISTANCE, "heading_deg": REVISIT_HEADING_DEG,
                              "min_separation_m": REVISIT_MIN_SEPARATION},
        "revisit_rows": int(len(revisits)),
        "frames_with_revisit": int(len(np.unique(revisits[:, 0]))) if len(revisits) else 0,
    }
    (out / "world.json").write_text(json.dumps(meta, indent=2) + "\n")
    return TourRun(out_dir=out, world=world, tour=tour, revisits=revisits, view_area=view_area,
                   frame_paths=tuple(paths))
