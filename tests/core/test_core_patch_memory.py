import json

import numpy as np
import pytest

from semslam_core.patch_memory import PatchMemory


def _patches(values, shape=(4, 5)):
    return np.stack([np.full(shape, v, np.uint8) for v in values])


def test_best_fit_is_the_member_closest_to_the_running_mean():
    mem = PatchMemory()
    sig = np.array([[0.0], [1.0], [0.4]])
    changed = mem.update([0, 0, 0], sig, _patches([10, 20, 30]), source="a")
    assert changed == [0]
    rec = mem.best(0)
    assert rec.pixels[0, 0] == 30 and rec.signature.tolist() == [0.4]  # mean 0.4667
    assert rec.distance == pytest.approx(abs(0.4 - 1.4 / 3))
    # the mean moves to (1.4 + 0.9 + 0.9) / 5 = 0.64: 0.4 is now 0.24 away, 0.7 only 0.06
    changed = mem.update([0, 0], np.array([[0.9], [0.7]]), _patches([40, 50]), source="b")
    assert changed == [0]
    assert mem.best(0).pixels[0, 0] == 50 and mem.best(0).source == "b"
    assert mem.mean_signature(0).tolist() == pytest.approx([(1.4 + 1.6) / 5])
    assert mem.update([0], np.array([[0.0]]), _patches([60]), source="c") == []  # 0.0 is farther than 0.7


def test_only_used_categories_are_kept_but_all_update_the_means():
    mem = PatchMemory()
    changed = mem.update([0, 1, 1, -1], np.array([[0.1], [0.5], [0.6], [0.9]]), _patches([1, 2, 3, 4]), "x", used={1})
    assert changed == [1] and mem.best(0) is None and mem.categories() == [1]
    assert mem.mean_signature(0).tolist() == [0.1]


def test_grid_shaped_patches_and_reconstruction():
    mem = PatchMemory()
    grid = np.array([[0, 0], [1, 1]])
    patches = np.stack([np.stack([np.full((4, 5, 3), 10 * (r * 2 + c), np.uint8) for c in range(2)]) for r in range(2)])
    mem.update(grid, np.array([[0.1], [0.1], [0.8], [0.8]]), patches, source=7)
    out = mem.reconstruct(np.array([[1, 0, 5]]), (4, 5, 3))
    assert out.shape == (4, 15, 3)
    assert out[0, 0, 0] == 20 and out[0, 5, 0] == 0 and out[0, 10, 0] == 128  # unknown category -> grey
    resized = mem.reconstruct(np.array([[0]]), (8, 10))  # resized; channels follow the stored patches
    assert resized.shape == (8, 10, 3) and resized[0, 0, 0] == 0


def test_state_round_trip_through_json():
    mem = PatchMemory()
    rng = np.random.default_rng(0)
    for i in range(5):
        cats = rng.integers(0, 4, 10)
        mem.update(cats, rng.uniform(0, 1, (10, 3)), rng.integers(0, 256, (10, 6, 4, 3)).astype(np.uint8), f"f{i}")
    back = PatchMemory.from_state(json.loads(json.dumps(mem.to_state())))
    assert back.categories() == mem.categories()
    for c in mem.categories():
        a, b = mem.best(c), back.best(c)
        assert np.array_equal(a.pixels, b.pixels) and np.array_equal(a.signature, b.signature)
        assert a.distance == b.distance and a.source == b.source
        assert np.array_equal(mem.mean_signature(c), back.mean_signature(c))


def test_bad_shapes_raise():
    mem = PatchMemory()
    with pytest.raises(ValueError):
        mem.update([0, 1], np.zeros((3, 2)), _patches([1, 2]), "x")
    with pytest.raises(ValueError):
        mem.update([0, 1], np.zeros((2, 2)), _patches([1, 2, 3]), "x")


def test_candidates_are_reconsidered_as_the_mean_moves():
    """Frame a: 0.3, 0.35, 0.7 (mean 0.45: 0.35 is the closest). Frame b: 1.0 moves the mean to 0.5875, where
    0.7 is the closest member of all. One candidate has dropped 0.7 for good; three keep it and bring it back."""
    one, three = PatchMemory(1), PatchMemory(3)
    for mem in (one, three):
        mem.update([0, 0, 0], np.array([[0.3], [0.35], [0.7]]), _patches([30, 35, 70]), source="a")
        mem.update([0], np.array([[1.0]]), _patches([100]), source="b")
    assert one.best(0).signature.tolist() == [0.35]
    assert three.best(0).signature.tolist() == [0.7] and three.best(0).source == "a"
    assert [r.signature[0] for r in three.candidates_of(0)] == [0.7, 0.35, 0.3]
    assert three.best(0).distance == pytest.approx(0.7 - 2.35 / 4)
    assert three.candidate_bytes() == 3 * 4 * 5


def test_a_category_used_later_gets_its_best_candidate_so_far():
    """Unused in frame a (no record, thesis 3.1.2) but its members stay candidates: used in frame b, the record
    is frame a's 0.55, closer to the mean 0.683 than frame b's own 1.0."""
    mem = PatchMemory(2)
    assert mem.update([0, 0], np.array([[0.5], [0.55]]), _patches([50, 55]), "a", used=set()) == []
    assert mem.best(0) is None and len(mem.candidates_of(0)) == 2
    assert mem.grey_patches(np.array([[0, 0]])) == 2  # reconstruction uses long-term records only (3.1.3)
    assert mem.update([0], np.array([[1.0]]), _patches([100]), "b", used={0}) == [0]
    assert mem.best(0).signature.tolist() == [0.55] and mem.best(0).source == "a"
    assert mem.grey_patches(np.array([[0, 1, -1]])) == 2


def test_put_seeds_the_candidates_and_state_round_trips_with_them():
    mem = PatchMemory(3)
    rng = np.random.default_rng(1)
    for i in range(6):
        cats = rng.integers(0, 4, 10)
        mem.update(cats, rng.uniform(0, 1, (10, 3)), rng.integers(0, 256, (10, 6, 4, 3)).astype(np.uint8), f"f{i}",
                   used={0, 1, 2})
    back = PatchMemory.from_state(json.loads(json.dumps(mem.to_state())))
    assert back.candidates == 3 and back.categories() == mem.categories() == [0, 1, 2]
    for c in range(4):
        assert [r.source for r in back.candidates_of(c)] == [r.source for r in mem.candidates_of(c)]
    for c in mem.categories():
        assert back.best(c) is back.candidates_of(c)[0] or mem.best(c) is not mem.candidates_of(c)[0]
    restored = PatchMemory(3)
    restored.put(mem.best(0))
    assert restored.candidates_of(0) == [mem.best(0)]
    with pytest.raises(ValueError):
        PatchMemory(0)


def test_a_record_held_as_png_gives_the_same_pixels_in_fewer_bytes():
    from semslam_core.patch_memory import PatchRecord, record_from_dict, record_to_dict

    yy, xx = np.mgrid[0:96, 0:80]
    px = np.stack([yy * 2, xx * 3, (yy + xx) % 256], axis=2).astype(np.uint8)
    rec = PatchRecord(3, np.array([0.5]), px.copy(), 0.1, (7, "a"))
    png = rec.png()
    assert rec.keep_png(png) and rec.png() == png and rec.nbytes == len(png) < px.nbytes
    assert np.array_equal(rec.pixels, px) and rec.pixels.dtype == np.uint8
    assert np.array_equal(record_from_dict(record_to_dict(rec)).pixels, px)
    mem = PatchMemory()
    mem.put(rec)
    assert mem.candidate_bytes() == len(png) and np.array_equal(mem.reconstruct([[3]], (96, 80, 3)), px)
    rec.pixels = px  # setting pixels drops the kept PNG
    assert rec.nbytes == px.nbytes
    noise = np.random.default_rng(0).integers(0, 255, px.shape, dtype=np.uint8)  # larger as PNG
    for odd in (px.astype(np.float32), px[:, :, :1], noise):  # not lossless / not smaller as PNG: kept raw
        r = PatchRecord(0, np.array([0.0]), odd, 0.0, None)
        assert not r.keep_png() and r.pixels is odd


def test_a_record_without_pixels_loads_them_when_asked():
    from semslam_core.patch_memory import PatchRecord

    px = np.full((4, 5, 3), 9, np.uint8)
    asked = []
    rec = PatchRecord(2, np.array([0.5]), px, 0.1, None)
    rec.drop_pixels(lambda c: asked.append(c) or px)
    assert rec.nbytes == 0 and not rec.keep_png() and np.array_equal(rec.pixels, px) and asked == [2]
    assert rec.png() is not None and asked == [2, 2]


def test_settled_candidates_are_held_as_png_with_the_same_pixels_and_state(monkeypatch):
    """A candidate still kept ``compress_after`` updates after it arrived is held as PNG (fewer bytes); the
    records, candidates and state are those of a memory that keeps raw pixels (compress_after=0: the oracle);
    candidates replaced before are never encoded."""
    from semslam_core import patch_memory

    rng = np.random.default_rng(1)
    yy, xx = np.mgrid[0:24, 0:20]
    smooth = [np.stack([(yy * k) % 256, (xx * k) % 256, (yy + xx + k) % 256], axis=2).astype(np.uint8)
              for k in range(1, 30)]
    lazy, raw = PatchMemory(2, compress_after=3), PatchMemory(2, compress_after=0)
    encoded = []
    real = patch_memory.PatchRecord.keep_png

    def spy(self, png=None):
        encoded.append(self)
        return real(self, png)

    monkeypatch.setattr(patch_memory.PatchRecord, "keep_png", spy)
    for i in range(40):
        cats = rng.integers(0, 6, 8)
        sig = rng.uniform(0, 1, (8, 3))
        pix = np.stack([smooth[int(j)] for j in rng.integers(0, len(smooth), 8)])
        used = set(rng.choice(6, 2, replace=False).tolist())
        assert lazy.update(cats, sig, pix, f"f{i}", used=used) == raw.update(cats, sig, pix, f"f{i}", used=used)
    monkeypatch.undo()
    kept = {id(r) for pool in lazy._pool.values() for r in pool}
    assert encoded and all(r._png is not None for r in encoded if id(r) in kept)
    assert len(encoded) < 40 * 8  # not every arrival: the replaced ones were let go unencoded
    assert lazy.candidate_bytes() < raw.candidate_bytes()
    for c in range(6):
        a, b = lazy.candidates_of(c), raw.candidates_of(c)
        assert [(r.distance, r.source) for r in a] == [(r.distance, r.source) for r in b]
        assert all(np.array_equal(x.pixels, y.pixels) and np.array_equal(x.signature, y.signature)
                   for x, y in zip(a, b, strict=True))
    assert json.dumps(lazy.to_state()) == json.dumps(raw.to_state())
