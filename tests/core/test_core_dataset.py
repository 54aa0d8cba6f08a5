"""The pipeline on real frames (../shared/datasets/corridor; skipped visibly when absent)."""

import json

import cv2
import numpy as np
import pytest

from semslam_core.fuzzy_art import FuzzyART
from semslam_core.patch_memory import PatchMemory
from semslam_core.pipeline import SemanticPipeline

pytestmark = pytest.mark.dataset


def _corridor(datasets_dir, n=None):
    seq = datasets_dir / "corridor" / "sequence.txt"
    paths = [seq.parent / ln.strip() for ln in seq.read_text().splitlines() if ln.strip()]
    return [cv2.imread(str(p), cv2.IMREAD_COLOR) for p in paths[:n]]


def test_restart_from_saved_state_gives_the_uninterrupted_run(datasets_dir):
    """Short- and long-term memory saved mid-sequence and restored reproduce every later decision exactly."""
    frames = _corridor(datasets_dir, 120)
    assert all(f is not None for f in frames)
    whole = SemanticPipeline()
    ref = [whole.step(f, source=i) for i, f in enumerate(frames)]

    first = SemanticPipeline()
    for i, f in enumerate(frames[:60]):
        first.step(f, source=i)
    art = FuzzyART.from_state(json.loads(json.dumps(first.art.to_state())))
    mem = PatchMemory.from_state(json.loads(json.dumps(first.memory.to_state())))
    resumed = SemanticPipeline(art=art, memory=mem)
    resumed.resolver.reset(first.resolver.reference)
    for i, f in enumerate(frames[60:], start=60):
        r = resumed.step(f, source=i)
        assert np.array_equal(r.description.category_grid, ref[i].description.category_grid)
        assert r.decision == ref[i].decision
    assert resumed.art.to_state() == whole.art.to_state()
    assert resumed.memory.categories() == whole.memory.categories()

    places = sum(r.decision.new_place for r in ref)
    assert 1 <= places < len(frames)  # the resolver does split a real corridor run into places
    assert 10 < whole.art.n_categories < 40 * len(frames)
