"""The thesis profile at the thesis' own operating point, on a simulated tour the size of the thesis' first corridor
stream (322 frames at 640x480, thesis 5.1): the thesis reports 20 categories over its 322 frames (5.1) and, at the
threshold 5.0, no similarity score below 5.0, so one place (7.1). The service profile on the same frames, for the
departure. (benchmarks/bench_profiles.py prints the full comparison, revisits included, for more seeds.)

Measured (seed 0): thesis profile 24 categories, minimum score 5.22, 1 place, clusters covering 29.1 of 40 patches
per frame; service profile 271 categories, 14.5 patches.
"""

from __future__ import annotations

import numpy as np
import pytest

from semslam_core.pipeline import SemanticPipeline
from service.config import load_settings
from service.core_profile import core_config
from simulator import iter_frames

FRAMES, SIZE, SEED = 322, (640, 480), 0
THESIS_CATEGORIES = 20


@pytest.fixture(scope="module")
def tour():
    thesis = SemanticPipeline(core_config(load_settings(None, core={"profile": "thesis"})))
    service = SemanticPipeline(core_config(load_settings(None)))
    scores, places, covered = [], [], {"thesis": [], "service": []}
    for i, img, _tour, _world in iter_frames(SEED, FRAMES, SIZE):
        step = thesis.step(img)
        scores.append(step.decision.similarity)
        if step.decision.new_place:
            places.append(i)
        d = service.describe_frame(img)
        covered["thesis"].append(sum(c.size for c in step.description.descriptor.clusters))
        covered["service"].append(sum(c.size for c in d.descriptor.clusters))
    return thesis, service, np.array(scores), places, covered


@pytest.mark.slow
def test_thesis_profile_category_count_is_the_thesis_order(tour):
    thesis, service, _scores, _places, covered = tour
    n = thesis.art.n_categories
    print(f"\nthesis profile: {n} categories; service profile: {service.art.n_categories}")
    assert THESIS_CATEGORIES / 3 <= n <= THESIS_CATEGORIES * 3
    assert service.art.n_categories > 5 * n  # the service calibration spreads every feature over [0, 1]
    assert np.mean(covered["thesis"]) > 1.5 * np.mean(covered["service"])  # larger clusters with fewer categories


@pytest.mark.slow
def test_thesis_profile_reproduces_the_observation_of_chapter_7_1(tour):
    """"The first observation to be made is that none of the image frames recorded a score lower than the
    threshold score value of 5" (7.1): the reference never moves, one place."""
    thesis, _service, scores, places, _covered = tour
    assert scores[0] == pytest.approx(8.31, abs=0.005)  # the first frame (4.1.7)
    assert scores[1:].min() > 5.0, scores[1:].min()
    assert places == [0]
    assert len(thesis.memory) <= thesis.art.n_categories  # long-term records: used categories only (3.1.2)
