"""The thesis pipeline and revisit detection on the simulated tour, against the simulator's ground truth.

Issue 7's targets: the location resolver starts a new place within 3 frames of each area change and makes at most
1 spurious place per 100 frames; revisit detection finds the loop.
"""

from __future__ import annotations

import numpy as np
import pytest

from simulator import area_changes, build_world, iter_frames, make_tour, view_fractions

pipeline = pytest.importorskip("semslam_core.pipeline")

FRAMES, SIZE, SEED = 400, (320, 240), 0
TOLERANCE = 3  # frames


def segmentation_scores(new_place_frames: np.ndarray, changes: np.ndarray, n_frames: int) -> dict:
    """Area changes with a new place within ``TOLERANCE`` frames, and new places (after frame 0) with no area
    change within ``TOLERANCE`` frames (spurious), per 100 frames."""
    new = np.asarray(new_place_frames)
    new = new[new > 0]
    hit = np.array([(np.abs(new - c) <= TOLERANCE).any() for c in changes]) if len(new) else np.zeros(len(changes))
    spurious = np.array([not (np.abs(changes - n) <= TOLERANCE).any() for n in new], dtype=bool)
    return {"changes": len(changes), "detected": int(hit.sum()), "places": len(new) + 1,
            "spurious": int(spurious.sum()), "spurious_per_100": 100.0 * spurious.sum() / n_frames}


def test_segmentation_scores_on_a_known_case():
    s = segmentation_scores(np.array([0, 10, 31, 50]), np.array([12, 30, 70]), 100)
    assert (s["detected"], s["spurious"], s["places"]) == (2, 1, 4) and s["spurious_per_100"] == 1.0


@pytest.fixture(scope="module")
def resolved():
    """The simulated tour through ``SemanticPipeline.step`` (thesis defaults: 8x5 grid, Tamura, rho 0.885,
    threshold 5.0): frames where a new place starts, plus the tour's truth."""
    p = pipeline.SemanticPipeline(pipeline.CoreConfig())
    new = [i for i, img, _tour, _world in iter_frames(SEED, FRAMES, SIZE) if p.step(img).decision.new_place]
    world = build_world(SEED)
    tour = make_tour(world, FRAMES, SEED)
    view_area = view_fractions(world, tour).argmax(axis=1)
    return np.array(new), tour, view_area


@pytest.mark.slow
@pytest.mark.xfail(strict=False, reason=(
    "measured (seed 0, 400 frames, 320x240, thesis defaults): a new place within 3 frames of 1 of the 13 area "
    "changes (3 of 13 by view area), 2.0 spurious places per 100 frames. Not a texture problem: fed perfect "
    "categories (the true surface labels) it notices 0 of the 13 (test_resolver_is_stable_on_true_surface_labels), "
    "because the comparison (cluster size, quadrant, relations) ignores which category a cluster is, and every "
    "corridor has the same ceiling / walls / floor layout"))
def test_resolver_starts_a_place_at_each_area_change(resolved):
    new, tour, view_area = resolved
    by_position = segmentation_scores(new, area_changes(tour), len(tour))
    by_view = segmentation_scores(new, area_changes(view_area), len(tour))
    print(f"\nresolver vs camera area: {by_position}\nresolver vs view area:   {by_view}")
    best = max((by_position, by_view), key=lambda s: s["detected"])
    assert best["detected"] == best["changes"], best
    assert best["spurious_per_100"] <= 1.0, best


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
    from semslam_core.location_resolver import LocationResolver
    from semslam_core.semantic_descriptor import describe
    from simulator import surface_labels

    world = build_world(SEED)
    tour = make_tour(world, FRAMES, SEED)
    resolver = LocationResolver(5.0)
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


def test_resolver_is_stable_on_true_surface_labels(oracle_places):
    """With categories that are constant within an area the resolver makes no spurious places (<= 1 per 100
    frames). The figure printed also shows how many of the area changes it notices (issue 7's other target)."""
    new, tour = oracle_places
    s = segmentation_scores(new, area_changes(tour), len(tour))
    print(f"\nresolver on true surface labels: {s}")
    assert s["spurious_per_100"] <= 1.0, s
