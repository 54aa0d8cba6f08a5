"""``[core] profile``: the thesis' operating point as one setting, explicit fields winning over it, and a map that
remembers which signatures its ART categories were learned from."""

from __future__ import annotations

import pytest

from service.config import CORE_PROFILES, THESIS_SAME_AS_SERVICE, CoreSettings, load_settings
from service.core_profile import ART_PROFILE_KEY, ART_SIGNATURE_KEY, core_config
from service.mapper import Mapper
from storage import open_map_store


def test_thesis_profile_sets_the_thesis_operating_point():
    thesis = core_config(load_settings(None, core={"profile": "thesis"}))
    assert (thesis.signature.tamura_scope, thesis.signature.directionality, thesis.signature.calibration) == (
        "patch", "spread", "decimal")
    assert (thesis.resolver_mode, thesis.place_threshold, thesis.hysteresis_frames) == ("thesis", 5.0, 1)
    assert (thesis.vigilance, thesis.alpha, thesis.beta, thesis.memory_candidates) == (0.885, 1e-6, 1.0, 20)
    assert (thesis.grid.cols, thesis.grid.rows, thesis.signature.channels) == (8, 5, ("tamura",))
    service = core_config(load_settings(None))
    assert (service.signature.tamura_scope, service.signature.calibration, service.resolver_mode) == (
        "frame", "ranges", "category")
    assert service.memory_candidates == 1
    # every field the thesis profile names exists; those it shares with the service are the service defaults
    assert set(CORE_PROFILES["thesis"]) <= set(CoreSettings.model_fields)
    service_core = CoreSettings()
    assert all(getattr(service_core, k) == CORE_PROFILES["thesis"][k] for k in THESIS_SAME_AS_SERVICE)


def test_explicit_fields_win_and_are_what_pydantic_calls_set(tmp_path, monkeypatch):
    """Explicitly set = a key of the input (TOML, environment, keyword), i.e. ``model_fields_set``."""
    cfg = tmp_path / "c.toml"
    cfg.write_text('[core]\nprofile = "thesis"\nvigilance = 0.9\ncalibration = "ranges"\n')
    monkeypatch.setenv("SEMSLAM_CORE__RESOLVER_MODE", "category")
    core = load_settings(cfg).core
    assert (core.vigilance, core.calibration, core.resolver_mode) == (0.9, "ranges", "category")
    assert (core.tamura_scope, core.directionality, core.place_threshold) == ("patch", "spread", 5.0)  # profile
    assert core.model_fields_set == {"profile", "vigilance", "calibration", "resolver_mode"}
    assert core.profile_overrides() == {"calibration": "ranges", "resolver_mode": "category", "vigilance": 0.9}
    # the explicit fields alone reload to the same settings
    again = CoreSettings(**core.model_dump(exclude_unset=True))
    assert again == core and again.model_fields_set == core.model_fields_set
    # set explicitly to the profile's own value: set, but not an override
    same = CoreSettings(profile="thesis", tamura_scope="patch")
    assert same.model_fields_set == {"profile", "tamura_scope"} and same.profile_overrides() == {}
    assert CoreSettings().model_fields_set == set() and CoreSettings().profile == "service"
    with pytest.raises(ValueError, match="profile"):
        load_settings(None, core={"profile": "matlab"})


def _frames(n: int = 3):
    from simulator import iter_frames

    return [img for _i, img, _t, _w in iter_frames(0, 20, (160, 120))][:n]


def _run(url: str, profile: str | None, frames, **core) -> Mapper:
    settings = load_settings(None, core={**({"profile": profile} if profile else {}), **core})
    store = open_map_store(url)
    mapper = Mapper(store, settings)
    for i, img in enumerate(frames):
        mapper.process_frame("r1", img, i, float(i))
    mapper.close()
    store.close()
    return mapper


def test_a_map_remembers_its_profile_and_refuses_the_other_calibration(tmp_path):
    url = f"sqlite:///{tmp_path / 'm.db'}"
    frames = _frames()
    m = _run(url, "thesis", frames)
    store = open_map_store(url)
    state = store.load_art_state()
    assert state[ART_PROFILE_KEY] == "thesis" and state[ART_SIGNATURE_KEY]["calibration"] == "decimal"
    assert len(state["counts"]) == m.pipeline.art.n_categories > 0
    store.close()
    with pytest.raises(ValueError, match=r"profile thesis: tamura_scope 'patch' \(configured: 'frame'\).*"
                                         r"calibration 'decimal' \(configured: 'ranges'\)"):
        _run(url, None, [])
    with pytest.raises(ValueError, match="calibration 'decimal'"):
        _run(url, "thesis", [], calibration="ranges")
    # the same signatures by explicit fields: the categories mean the same textures, the map opens
    again = _run(url, "service", frames[:1], tamura_scope="patch", directionality="spread", calibration="decimal")
    assert again.pipeline.art.n_categories >= m.pipeline.art.n_categories
    _run(url, "thesis", frames[:1])


def test_a_map_from_before_profiles_is_a_service_map(tmp_path):
    url = f"sqlite:///{tmp_path / 'm.db'}"
    _run(url, None, _frames(2))
    store = open_map_store(url)
    state = store.load_art_state()
    for key in (ART_SIGNATURE_KEY, ART_PROFILE_KEY):  # what a map written before this change holds
        state.pop(key)
    with store.write() as w:
        w.save_art_state(state)
    store.close()
    with pytest.raises(ValueError, match="service \\(before profiles were recorded\\)"):
        _run(url, "thesis", [])
    _run(url, "service", _frames(1))  # opens, and records the profile from now on
    store = open_map_store(url)
    assert store.load_art_state()[ART_PROFILE_KEY] == "service"
    store.close()


def test_patch_candidates_of_earlier_and_pruned_frames_point_at_stored_frames(tmp_path):
    """20 candidates per category (thesis profile): a record may be a patch of an earlier frame. Its stored source
    is that frame while it exists and none once retention pruned it, never a dangling frame id."""
    from simulator import iter_frames

    url = f"sqlite:///{tmp_path / 'm.db'}"
    settings = load_settings(None, core={"profile": "thesis"}, storage={"keep_last_frames": 2})
    store = open_map_store(url, keep_last_frames=2)
    mapper = Mapper(store, settings)
    for i, img, _t, _w in iter_frames(1, 40, (160, 120)):
        if i >= 24:
            break
        mapper.process_frame("r1", img, i, float(i), source=f"f{i}")
    mapper.close()
    entries = store.load_patch_memory()
    assert entries and len(entries) == len(mapper.memory)
    earlier = pruned = 0
    for cat, e in entries.items():
        rec = mapper.memory.best(cat)
        assert e.source_frame_id == rec.source[0] and e.source == rec.source[1]
        if e.source_frame_id is not None:
            assert store.get_frame(e.source_frame_id, vectors=False, thumbnail=False).source == e.source
        earlier += e.source != "f23"
        pruned += e.source_frame_id is None
    assert earlier > 0 and pruned > 0  # records from earlier frames, some of them pruned since
    store.close()


@pytest.mark.parametrize("profile", ["service", "thesis"])
def test_patch_records_are_held_as_stored_and_give_the_stored_pixels(tmp_path, profile):
    """Once written, a record holds no pixels (one candidate per category: the service profile; they are read back
    from the map) or the PNG written (20 candidates: the thesis profile); either way ``pixels`` is what the map
    stores, in this process and after a restart."""
    import cv2
    import numpy as np

    from simulator import iter_frames

    url = f"sqlite:///{tmp_path / 'm.db'}"
    settings = load_settings(None, core={"profile": profile})
    store = open_map_store(url)
    mapper = Mapper(store, settings)
    for i, img, _t, _w in iter_frames(1, 40, (160, 120)):
        if i >= 12:
            break
        mapper.process_frame("r1", img, i, float(i))
    for m in (mapper, Mapper(store, settings)):  # this process; a restart
        entries = store.load_patch_memory()
        assert entries and len(entries) == len(m.memory)
        for cat, e in entries.items():
            rec = m.memory.best(cat)
            stored = cv2.imdecode(np.frombuffer(e.pixels, np.uint8), cv2.IMREAD_UNCHANGED)
            assert np.array_equal(rec.pixels, stored)
            assert rec.nbytes == (0 if profile == "service" else len(e.pixels))
        m.close()
    store.close()
