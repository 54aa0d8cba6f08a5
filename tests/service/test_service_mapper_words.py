"""The mapper's place words: every processed frame's words (semslam_core.place_words) reach its place in the
frame's write block, whatever the core's signature channels; lookups and localisation add none."""

from __future__ import annotations

import numpy as np
import pytest

from semslam_core.patch_grid import PatchGrid
from semslam_core.place_words import VOCABULARY, frame_words
from service.config import load_settings
from service.mapper import Mapper
from simulator import iter_frames
from storage import open_map_store

FRAMES = 14


@pytest.fixture(scope="module")
def frames():
    return [img for _i, img, _t, _w in iter_frames(0, 60, (160, 120))][20 : 20 + FRAMES]


@pytest.mark.parametrize("channels", [["tamura"], ["hsv"], ["wavelet", "hsv"]])
def test_every_frame_reaches_its_place(tmp_path, frames, channels):
    store = open_map_store(f"sqlite:///{tmp_path / 'map.db'}")
    mapper = Mapper(store, load_settings(None, core={"channels": channels}, storage={"frame_sample_every": 3}))
    try:
        place_of = [mapper.process_frame("r1", img, i, float(i)).place_id for i, img in enumerate(frames)]
        before = store.place_words_of()
        mapper.lookup(image=frames[0])  # read-only: no words
        mapper.localize("r2", frames[1], 0, 0.0)
        assert store.place_words_of() == before
    finally:
        mapper.close()
    names = [w.name for w in VOCABULARY]
    for pid in set(place_of):
        mine = [frame_words(img, PatchGrid()) for img, p in zip(frames, place_of, strict=True) if p == pid]
        rec = store.place_words(pid)
        assert rec.frames == len(mine)  # kept or not (frame_sample_every 3 keeps a third of the others)
        want = {n: float(v) for n, v in zip(names, np.mean(mine, axis=0), strict=True) if v > 0}
        assert rec.scores() == pytest.approx(want, abs=1e-6)
    store.close()
