"""The daemon's mapper (thesis pipeline + location resolver + revisit detection + SQLite store) on the simulated
tour, against the simulator's ground truth: does revisit detection find the loop, and where do places start?

Truth follows the benchmark datasets' protocol (service/evaluation.py): a claimed revisit is right when the
matched frame is one of the frame's rows in ``revisits.csv``. Every frame is kept as a keyframe
(``storage.frame_sample_every = 1``, no retention pruning) so that the right frame can be matched at all.
"""

from __future__ import annotations

import numpy as np
import pytest

from simulator import area_changes, build_world, ground_truth_revisits, iter_frames, make_tour, view_fractions
from simulator.writer import REVISIT_DISTANCE, REVISIT_HEADING_DEG, REVISIT_MIN_SEPARATION

mapper_mod = pytest.importorskip("service.mapper", reason="the mapper is not built yet")

FRAMES, SIZE, SEED = 240, (160, 120), 0


@pytest.fixture(scope="module")
def mapped(tmp_path_factory):
    from service.config import load_settings
    from storage import open_map_store

    db = tmp_path_factory.mktemp("map") / "map.db"
    store = open_map_store(f"sqlite:///{db}")
    keep_all = {"frame_sample_every": 1, "keep_last_frames": None}  # as benchmarks/revisit.toml: no pruning
    mapper = mapper_mod.Mapper(store, load_settings(None, storage=keep_all))
    frame_of_id, claims, new_places, place_ids = {}, {}, [], []
    try:
        for i, img, _tour, _world in iter_frames(SEED, FRAMES, SIZE):
            out = mapper.process_frame("sim1", img, i, float(i))
            if out.frame_id is not None:
                frame_of_id[out.frame_id] = i
            if out.new_place:
                new_places.append(i)
            place_ids.append(out.place_id)
            if out.revisit is not None:
                claims[i] = out.revisit.frame_id
    finally:
        mapper.close()
    world = build_world(SEED)
    tour = make_tour(world, FRAMES, SEED)
    claims = {i: frame_of_id.get(fid, -1) for i, fid in claims.items()}
    place_changes = np.flatnonzero(np.diff(np.array(place_ids)) != 0) + 1
    return tour, world, claims, np.array(new_places), np.r_[0, place_changes]


def revisit_scores(tour, claims: dict[int, int]) -> dict:
    gt = ground_truth_revisits(tour, REVISIT_DISTANCE, REVISIT_HEADING_DEG, REVISIT_MIN_SEPARATION)
    truth: dict[int, set[int]] = {}
    for f, m in gt.tolist():
        truth.setdefault(f, set()).add(m)
    right = {i for i, j in claims.items() if j in truth.get(i, ())}
    legs = np.array(tour.leg)
    loop = {f for f in truth if legs[f] == "loop-closure"}
    return {"claims": len(claims), "right": len(right), "precision": len(right) / max(len(claims), 1),
            "frames_with_truth": len(truth), "recall": len(right) / max(len(truth), 1),
            "loop_frames": len(loop), "loop_found": len(right & loop)}


@pytest.mark.slow
def test_revisit_detection_finds_the_loop(mapped):
    tour, _world, claims, _new, _changes = mapped
    s = revisit_scores(tour, claims)
    print(f"\nmapper revisits on the simulated tour (seed {SEED}, {FRAMES} frames, {SIZE[0]}x{SIZE[1]}): {s}")
    assert s["loop_found"] >= 0.5 * s["loop_frames"], s


@pytest.mark.slow
def test_most_revisit_claims_are_right(mapped):
    """Measured at f405d89: 64 claims, 58 right (precision 0.91), recall 0.91."""
    tour, _world, claims, _new, _changes = mapped
    s = revisit_scores(tour, claims)
    assert s["precision"] >= 0.5, s


@pytest.mark.slow
@pytest.mark.xfail(strict=False, reason=(
    "measured at f405d89 (seed 0, 240 frames, 160x120): place changes within 3 frames of 11 of the 13 area changes, "
    "0.83 spurious per 100 frames (new places alone: 7 of 13, 0.0). The resolver alone meets the target "
    "(test_sim_segmentation.py); revisits re-anchoring it on known places at doorways cost the other 2"))
def test_mapper_places_follow_the_areas(mapped):
    """The map's place changes (a new place, or a revisit switching to a known one) against the camera's area
    changes: issue 7's target, a change within 3 frames of each area change and at most 1 spurious change per 100
    frames. New places alone are printed too: entering an area seen before should join its place, not add one."""
    from simulator import segmentation_scores

    tour, world, _claims, new, changes = mapped
    by_position = segmentation_scores(changes, area_changes(tour), len(tour))
    by_view = segmentation_scores(changes, area_changes(view_fractions(world, tour).argmax(axis=1)), len(tour))
    print(f"\nmapper place changes vs camera area: {by_position}\nmapper place changes vs view area:   {by_view}"
          f"\nmapper new places vs camera area:    {segmentation_scores(new, area_changes(tour), len(tour))}")
    assert by_position["detected"] == by_position["changes"], by_position
    assert by_position["spurious_per_100"] <= 1.0, by_position


def test_prepare_converts_to_grey_once_with_the_same_results(tmp_path):
    """``Mapper._prepare`` converts a frame to grey once for every grey consumer: its signatures, ORB features,
    gradient grid and hog equal those computed from the frame itself, for BGR, BGRA, grey and uint16 frames
    (whose ORB features are those of the 8-bit frame)."""
    import cv2

    from semslam_core.patch_signature import patch_signatures
    from semslam_core.retrieval_descriptor import FeatureExtractor
    from service.config import load_settings
    from storage import open_map_store

    store = open_map_store(f"sqlite:///{tmp_path / 'map.db'}")
    mapper = mapper_mod.Mapper(store, load_settings(None))
    try:
        _, bgr, _, _ = next(iter(iter_frames(SEED, 20, (320, 240))))
        ext = FeatureExtractor(mapper.rcfg.features)
        frames = [bgr, cv2.cvtColor(bgr, cv2.COLOR_BGR2BGRA), cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY),
                  bgr.astype(np.uint16) * 257]
        for image in frames:
            prep = mapper._prepare(image, thumbnail=False)
            np.testing.assert_array_equal(prep.signatures, patch_signatures(image, mapper.core.grid,
                                                                            mapper.core.signature))
            want = ext.features(image)
            np.testing.assert_array_equal(prep.features.points, want.points)
            np.testing.assert_array_equal(prep.features.descriptors, want.descriptors)
            np.testing.assert_array_equal(prep.gradient, ext.gradient(image))
            np.testing.assert_array_equal(prep.hog, ext.hog(image))
            # the same grey levels as the 8-bit frame (uint16 scaled, not saturated)
            np.testing.assert_array_equal(prep.features.descriptors, ext.features(bgr).descriptors)
    finally:
        mapper.close()
        store.close()
