import json

import numpy as np
import pytest
from core_images import halves, noise, stripes

from semslam_core.fuzzy_art import FuzzyART
from semslam_core.fuzzy_inference import MAX_SIMILARITY
from semslam_core.location_resolver import LocationResolver
from semslam_core.patch_grid import PatchGrid
from semslam_core.pipeline import CoreConfig, SemanticPipeline
from semslam_core.semantic_descriptor import describe


def _two_textures(i: int, h: int = 480, w: int = 640) -> np.ndarray:
    """Left half vertical stripes, right half noise (phase and noise change every frame)."""
    s = np.roll(stripes(h, w, period=12), i, axis=1)
    return halves(s, noise(h, w, seed=i))


def _patch_checker(i: int, h: int = 480, w: int = 640) -> np.ndarray:
    """The same two textures alternating patch by patch (no two 4-neighbours share a texture)."""
    s = np.roll(stripes(h, w, period=12), i, axis=1)
    n = noise(h, w, seed=1000 + i)
    ph, pw = h // 5, w // 8
    yy, xx = np.mgrid[:h, :w]
    mask = ((yy // ph + xx // pw) % 2).astype(bool)
    return np.where(mask, s, n)


def test_resolver_first_frame_threshold_and_reset():
    r = LocationResolver(threshold=5.0)
    a = describe(np.repeat([[0, 0, 0, 0, 1, 1, 1, 1]], 5, axis=0))
    empty = describe(np.arange(40).reshape(5, 8))
    first = r.update(a)
    assert first.new_place and first.similarity == MAX_SIMILARITY and first.differences is None
    same = r.update(a)
    assert not same.new_place and same.similarity == pytest.approx(8.3066, abs=1e-4)
    other = r.update(empty)
    assert other.new_place and other.similarity == pytest.approx(1.6934, abs=1e-4)
    assert r.reference is empty
    r.reset(a)
    assert not r.update(a).new_place
    r.reset(None)
    assert r.update(empty).new_place
    with pytest.raises(ValueError):
        LocationResolver(threshold=11)


def test_resolver_starts_a_new_place_exactly_where_the_sequence_switches_textures():
    frames = [_two_textures(i) for i in range(6)] + [_patch_checker(i) for i in range(6)]
    frames += [_two_textures(100 + i) for i in range(4)]
    pipe = SemanticPipeline(CoreConfig())
    decisions = [pipe.step(f, source=i).decision for i, f in enumerate(frames)]
    new_places = [i for i, d in enumerate(decisions) if d.new_place]
    assert new_places == [0, 6, 12]
    assert all(d.similarity > 8.0 for i, d in enumerate(decisions) if i not in new_places)
    assert all(d.similarity < 2.0 for i, d in enumerate(decisions) if i in (6, 12))


def test_describe_frame_two_halves_and_learn_flag():
    pipe = SemanticPipeline()
    d = pipe.describe_frame(_two_textures(0))
    assert d.category_grid.shape == (5, 8) and d.signatures.shape == (40, 3)
    assert len(set(d.category_grid[:, :4].ravel())) == 1 and len(set(d.category_grid[:, 4:].ravel())) == 1
    assert d.category_grid[0, 0] != d.category_grid[0, 7]
    assert [c.quadrant for c in d.descriptor.clusters] == [(1, 2), (3, 2)]
    assert d.new_categories == [0, 1]
    assert set(d.timings_ms) >= {"signatures", "art", "descriptor", "total"}
    n = pipe.art.n_categories
    lookup = pipe.describe_frame(np.full((480, 640), 30, np.uint8), learn=False)
    assert pipe.art.n_categories == n and lookup.new_categories == []
    assert np.all(lookup.category_grid == -1) and lookup.descriptor.n_clusters == 0


def test_any_frame_size_grey_bgr_uint16_and_clear_errors():
    pipe = SemanticPipeline()
    small = _two_textures(0, 120, 160)
    assert pipe.describe_frame(small).category_grid.shape == (5, 8)
    assert pipe.describe_frame(np.repeat(small[:, :, None], 3, axis=2)).signatures.shape == (40, 3)
    assert pipe.describe_frame(small.astype(np.uint16) * 257).signatures.shape == (40, 3)
    assert pipe.describe_frame(_two_textures(0, 333, 517)).category_grid.shape == (5, 8)
    with pytest.raises(ValueError, match="at least 4x4"):
        pipe.describe_frame(np.zeros((15, 30), np.uint8))
    with pytest.raises(ValueError):
        pipe.describe_frame(np.zeros((480, 640), np.float64))
    for bad in ({"vigilance": 1.5}, {"size_weight": 2.0}, {"min_cluster_size": 0}, {"place_threshold": -1.0}):
        with pytest.raises(ValueError):
            CoreConfig(**bad)
    custom = SemanticPipeline(CoreConfig(grid=PatchGrid(cols=4, rows=3)))
    assert custom.describe_frame(small).category_grid.shape == (3, 4)


def test_pipeline_resumes_from_saved_art_state():
    frames = [_two_textures(i, 120, 160) for i in range(3)]
    a = SemanticPipeline()
    for f in frames[:2]:
        a.describe_frame(f)
    b = SemanticPipeline(art=FuzzyART.from_state(json.loads(json.dumps(a.art.to_state()))))
    assert np.array_equal(a.describe_frame(frames[2]).category_grid, b.describe_frame(frames[2]).category_grid)
    with pytest.raises(ValueError):
        SemanticPipeline(art=FuzzyART(5))


def test_step_keeps_best_fit_patches_of_used_categories_and_reconstructs():
    pipe = SemanticPipeline()
    frame = _two_textures(0)
    res = pipe.step(frame, source="f0")
    assert sorted(res.memory_changed) == sorted(res.description.used_categories) == [0, 1]
    recon = pipe.memory.reconstruct(res.description.category_grid, (96, 80, 3))
    assert recon.shape == (480, 640, 3)
    rec = pipe.memory.best(0)
    assert rec.source == "f0" and rec.pixels.shape == (96, 80, 3)


def test_signatures_are_thread_safe():
    """The scratch buffers are per thread: concurrent frames of different sizes give the sequential results."""
    from concurrent.futures import ThreadPoolExecutor

    from semslam_core.patch_signature import patch_signatures

    frames = [_two_textures(i, *hw) for i, hw in enumerate([(480, 640), (120, 160), (240, 320), (480, 640)] * 3)]
    expected = [patch_signatures(f, PatchGrid()) for f in frames]
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda f: patch_signatures(f, PatchGrid()), frames))
    for e, g in zip(expected, got, strict=True):
        assert np.array_equal(e, g)
