"""A simulated robot in a procedural indoor world, for tests, benchmarks and the demo.

A 2D plan of corridors and rooms (each area with its own procedural wall, floor and ceiling textures), rendered
by a vectorised raycaster along a tour that closes a loop, goes out and back along a dead end and enters a room
twice. Everything is deterministic per seed.

    from simulator import generate_tour, iter_frames, build_world, make_tour, render
    run = generate_tour("out/", seed=0, frames=300, size=(160, 120))   # files + ground truth
    for i, image, tour, world in iter_frames(seed=0, frames=300, size=(160, 120)):   # in memory
        ...
"""

from simulator.render import render, render_view, surface_labels
from simulator.tour import (
    TOUR,
    Tour,
    area_changes,
    ground_truth_revisits,
    make_tour,
    segmentation_scores,
    view_fractions,
)
from simulator.world import AREAS, World, build_world
from simulator.writer import TourRun, generate_tour, iter_frames, parse_size

__all__ = [
    "AREAS",
    "TOUR",
    "Tour",
    "TourRun",
    "World",
    "area_changes",
    "segmentation_scores",
    "build_world",
    "generate_tour",
    "ground_truth_revisits",
    "iter_frames",
    "make_tour",
    "parse_size",
    "render",
    "render_view",
    "surface_labels",
    "view_fractions",
]
