"""The location resolver on the simulated tour with *perfect* categories (the simulator's per-pixel surface labels
instead of Fuzzy ART's): what the comparison + FIS make of categories that are exactly constant within an area.

Issue 7's target (a new place within 3 frames of each area change, at most 1 spurious place per 100 frames) with
the real pipeline is in test_sim_segmentation.py (both resolver modes); revisit detection in test_sim_mapper.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from simulator import area_changes, build_world, make_tour, segmentation_scores

pipeline = pytest.importorskip("semslam_core.pipeline")

FRAMES, SIZE, SEED = 400, (320, 240), 0


def test_segmentation_scores_on_a_known_case():
    s = segmentation_scores(np.array([0, 10, 31, 50]), np.array([12, 30, 70]), 100)
    assert (s["detected"], s["spurious"], s["places"]) == (2, 1, 4) and s["spurious_per_100"] == 1.0


def oracle_category_grid(labels: np.ndarray, rows: int = 5, cols: int = 8) -> np.ndarray:
    """Perfect categorisation: each patch's category is the surface label covering most of its pixels."""
    h, w = labels.shape
    ph, pw = h // rows, w // cols
    blocks = labels[: ph * rows, : pw * cols].reshape(rows, ph, cols, pw).transpose(0, 2, 1, 3).reshape(rows, cols, -1)
    counts = np.apply_along_axis(np.bincount, 2, blocks, minlength=int(labels.max()) + 1)
    return counts.argmax(axis=2)


@pytest.fixture(scope="module")
def oracle_places():
    """The location resolver fed with perfect categories (the simulator's per-pixel surface labels) instead of
    Fuzzy ART's: separates what the categorisation contributes from what the comparison + FIS contribute."""
    from semslam_core.semantic_descriptor import describe
    from simulator import surface_labels

    world = build_world(SEED)
    tour = make_tour(world, FRAMES, SEED)
    resolver = pipeline.CoreConfig(resolver_mode="thesis").make_resolver()
    new = []
    for i in range(len(tour)):
        grid = oracle_category_grid(surface_labels(world, tour.x[i], tour.y[i], tour.heading[i], SIZE))
        if resolver.update(describe(grid)).new_place:
            new.append(i)
    return np.array(new), tour


def test_oracle_category_grid():
    labels = np.zeros((10, 16), int)
    labels[:, 8:] = 3
    labels[:2, :] = 1
    grid = oracle_category_grid(labels, rows=5, cols=8)
    assert grid.shape == (5, 8) and (grid[0] == 1).all() and (grid[1:, :4] == 0).all() and (grid[1:, 4:] == 3).all()


def test_thesis_resolver_on_true_surface_labels(oracle_places):
    """With categories exactly constant within an area the thesis resolver makes no spurious place, and notices
    none of the 13 area changes either (measured: 1 place in 400 frames): its comparison (cluster size, quadrant,
    compass relations) ignores which category a cluster is, and every corridor has the same ceiling / walls /
    floor layout. Texture design cannot fix that; the category resolver mode exists for it."""
    new, tour = oracle_places
    s = segmentation_scores(new, area_changes(tour), len(tour))
    print(f"\nthesis resolver on true surface labels: {s}")
    assert s["spurious_per_100"] <= 1.0, s
    assert s["detected"] <= 1, s  # the layout-only comparison is blind to a change of textures
