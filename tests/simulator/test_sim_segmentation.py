"""Issue 7's place-segmentation target on the simulated tour, with the measured default resolver (mode "category"):
a new place within 3 frames of each area change of the camera, at most 1 spurious place per 100 frames; and the
thesis resolver (mode "thesis") still gives the thesis' figures on the same tour.

Truth: ``area_changes(tour)``, the frames where the camera's area id changes. (The area most of the view shows
changes a few frames earlier; those figures are printed too. benchmarks/bench_segmentation.py prints both for
more seeds and variants.)
"""

from __future__ import annotations

import pytest

from semslam_core.pipeline import CoreConfig, SemanticPipeline
from simulator import area_changes, build_world, iter_frames, make_tour, segmentation_scores, view_fractions

FRAMES, SIZE, SEED = 400, (320, 240), 0


def test_scores_on_a_known_case():
    s = segmentation_scores([0, 10, 31, 50], [12, 30, 70], 100)
    assert (s["detected"], s["spurious"], s["places"], s["spurious_per_100"]) == (2, 1, 4, 1.0)
    assert segmentation_scores([0], [5], 100)["detected"] == 0


@pytest.fixture(scope="module")
def tour_run():
    """One pass over the tour: the default category resolver inside ``SemanticPipeline.step``, and a thesis
    resolver fed the same descriptors."""
    pipe = SemanticPipeline(CoreConfig(resolver_mode="category"))
    thesis = CoreConfig(resolver_mode="thesis").make_resolver()
    new = {"category": [], "thesis": []}
    for i, img, _tour, _world in iter_frames(SEED, FRAMES, SIZE):
        step = pipe.step(img)
        if step.decision.new_place:
            new["category"].append(i)
        if thesis.update(step.description.descriptor).new_place:
            new["thesis"].append(i)
    world = build_world(SEED)
    tour = make_tour(world, FRAMES, SEED)
    return new, area_changes(tour), area_changes(view_fractions(world, tour).argmax(axis=1)), len(tour)


@pytest.mark.slow
def test_default_resolver_starts_a_place_at_each_area_change(tour_run):
    new, changes, view_changes, n = tour_run
    s = segmentation_scores(new["category"], changes, n)
    print(f"\ncategory resolver vs camera area: {s}\n"
          f"category resolver vs view area:   {segmentation_scores(new['category'], view_changes, n)}")
    assert s["changes"] == 13
    assert s["detected"] == s["changes"], s
    assert s["spurious_per_100"] <= 1.0, s


@pytest.mark.slow
def test_thesis_mode_keeps_the_thesis_figures(tour_run):
    """Measured before the category mode existed: 1 of 13 changes, 2.0 spurious places per 100 frames."""
    new, changes, _view, n = tour_run
    s = segmentation_scores(new["thesis"], changes, n)
    assert (s["detected"], s["changes"], s["places"], s["spurious_per_100"]) == (1, 13, 12, 2.0), s
