"""The simulator: deterministic per seed, ground truth consistent with the poses, a raycaster that agrees with
brute-force ray marching, and a tour with the promised structure."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from simulator import (
    area_changes,
    build_world,
    generate_tour,
    ground_truth_revisits,
    iter_frames,
    make_tour,
    parse_size,
    render,
    view_fractions,
)
from simulator.render import _cast_walls
from simulator.writer import REVISIT_DISTANCE, REVISIT_HEADING_DEG, REVISIT_MIN_SEPARATION


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tour")
    return generate_tour(out, seed=3, frames=240, size=(160, 120))


def test_same_seed_same_bytes_other_seed_differs(small_run, tmp_path):
    again = generate_tour(tmp_path / "a", seed=3, frames=240, size=(160, 120))
    for name in ("sequence.txt", "revisits.csv", "poses.csv", "world.json"):
        assert (tmp_path / "a" / name).read_bytes() == (small_run.out_dir / name).read_bytes(), name
    for rel in small_run.frame_paths[::37]:
        assert (tmp_path / "a" / rel).read_bytes() == (small_run.out_dir / rel).read_bytes()
    other = next(iter_frames(seed=4, frames=240, size=(160, 120)))[1]
    first = next(iter_frames(seed=3, frames=240, size=(160, 120)))[1]
    assert np.abs(other.astype(int) - first).mean() > 5  # other textures / palette
    assert len(again.tour) == 240


def test_files_follow_the_dataset_format(small_run):
    out = small_run.out_dir
    seq = (out / "sequence.txt").read_text().splitlines()
    assert len(seq) == 240 and all((out / p).is_file() for p in seq)
    with open(out / "revisits.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert rows and set(rows[0]) == {"frame", "match"}
    pairs = np.array([(int(r["frame"]), int(r["match"])) for r in rows])
    assert (pairs[:, 1] < pairs[:, 0]).all() and pairs.max() < len(seq)
    with open(out / "poses.csv") as fh:
        poses = list(csv.DictReader(fh))
    assert [int(p["frame"]) for p in poses] == list(range(240))
    meta = json.loads((out / "world.json").read_text())
    assert meta["frames"] == 240 and len(meta["areas"]) == len(set(int(p["area"]) for p in poses))
    # the place-word ground truth (bench_words): every area's surfaces named in the words' vocabulary
    from semslam_core.place_words import COLOURS, WORDS

    for area in meta["areas"]:
        assert set(area["truth"]) == {"ceiling", "walls", "floor"}, area
        assert all(any(w in COLOURS for w in ws) for ws in area["truth"].values()), area
        assert area["words"] == list(dict.fromkeys(w for r in ("ceiling", "walls", "floor") for w in area["truth"][r]))
        assert all(w in WORDS for w in area["words"]), area


def test_revisits_are_consistent_with_the_poses(small_run):
    """Every row is within the tolerances and not recent; and every pair within the tolerances is a row
    (checked by brute force over all pairs)."""
    t = small_run.tour
    got = {tuple(r) for r in small_run.revisits.tolist()}
    i, j = np.tril_indices(len(t), -1)  # i > j
    d = np.hypot(t.x[i] - t.x[j], t.y[i] - t.y[j])
    dh = np.degrees(np.abs(np.angle(np.exp(1j * (t.heading[i] - t.heading[j])))))
    sep = t.effort[i] - t.effort[j]
    want = (d < REVISIT_DISTANCE) & (dh <= REVISIT_HEADING_DEG) & (sep >= REVISIT_MIN_SEPARATION)
    assert got == set(zip(i[want].tolist(), j[want].tolist(), strict=True))


def test_tour_structure_loop_out_and_back_room_twice():
    world = build_world(0)
    tour = make_tour(world, 600, seed=0)
    names = [world.names[a] for a in tour.area]
    rev = ground_truth_revisits(tour, REVISIT_DISTANCE, REVISIT_HEADING_DEG, REVISIT_MIN_SEPARATION)
    legs = np.array(tour.leg)
    # the loop: after going round, the west and north corridors are revisited in the same direction
    closure = rev[legs[rev[:, 0]] == "loop-closure"]
    assert len(np.unique(closure[:, 0])) > 20
    assert "lap1" in set(legs[closure[:, 1]]) <= {"lap1", "room-north-visit1"}  # (the turn to the room)
    # the north room is entered twice and its second visit matches the first
    entries = [k for k in area_changes(tour) if names[k] == "room-north"]
    assert len(entries) == 2
    in_room = np.array(names) == "room-north"
    second = rev[(legs[rev[:, 0]] == "room-north-visit2") & in_room[rev[:, 0]]]
    assert len(np.unique(second[:, 0])) > 5 and set(legs[second[:, 1]]) == {"room-north-visit1"}
    # out and back along the dead end: back frames face the other way, so no revisit there
    assert (legs == "dead-end-out").any() and (legs == "dead-end-back").any()
    assert not (legs[rev[:, 0]] == "dead-end-back").any()
    # camera rate: consecutive poses are close and turn little
    step = np.hypot(np.diff(tour.x), np.diff(tour.y))
    assert step.max() < 0.5
    assert np.degrees(np.abs(np.angle(np.exp(1j * np.diff(tour.heading))))).max() < 15


def test_same_route_whatever_the_frame_count():
    world = build_world(1)
    a, b = make_tour(world, 300, seed=1), make_tour(world, 900, seed=1)
    assert a.effort[-1] == pytest.approx(b.effort[-1])
    assert sorted(set(a.area.tolist())) == sorted(set(b.area.tolist())) == list(range(len(world.names)))


def test_dda_agrees_with_brute_force_marching():
    """The vectorised DDA against a scalar oracle: march each ray in 1 mm steps to the first solid cell."""
    world = build_world(0)
    rng = np.random.default_rng(0)
    free = np.argwhere(world.area_map >= 0)
    for _ in range(5):
        cy, cx = free[rng.integers(len(free))]
        px, py = cx + rng.uniform(0.1, 0.9), cy + rng.uniform(0.1, 0.9)
        ang = rng.uniform(-np.pi, np.pi, 24)
        rdx, rdy = np.cos(ang), np.sin(ang)
        perp, _side, _u, last_area, hit_x, hit_y = _cast_walls(world, px, py, rdx, rdy)
        for k in range(len(ang)):
            s = np.arange(0.0, 60.0, 1e-3)
            cells = world.area_at(px + s * rdx[k], py + s * rdy[k])
            first = np.argmax(cells < 0)
            assert perp[k] == pytest.approx(s[first], abs=2e-3)  # unit rays: perpendicular = euclidean
            assert last_area[k] == cells[first - 1]
            end = s[first] + 1e-3
            assert (hit_x[k], hit_y[k]) == (int(np.floor(px + end * rdx[k])), int(np.floor(py + end * rdy[k])))


def test_render_shape_type_and_errors():
    world = build_world(0)
    img = render(world, 2.0, 12.0, -np.pi / 2, size=(96, 64))
    assert img.shape == (64, 96, 3) and img.dtype == np.uint8
    assert img.std() > 10  # textured, not blank
    with pytest.raises(ValueError, match="inside a wall"):
        render(world, 5.5, 12.5, 0.0, size=(96, 64))
    with pytest.raises(ValueError, match="640x480"):
        parse_size("640-480")
    with pytest.raises(ValueError, match="too small"):
        render(world, 2.0, 12.0, 0.0, size=(4, 4))


def _texture_stats(img: np.ndarray) -> np.ndarray:
    """A crude texture statistic (mean, contrast, edge energy in x and y, colour) of a grey/BGR image."""
    g = img.mean(axis=2)
    gx, gy = np.abs(np.diff(g, axis=1)).mean(), np.abs(np.diff(g, axis=0)).mean()
    return np.array([g.mean() / 4, g.std(), gx, gy, *(img.reshape(-1, 3).mean(0) / 4)])


def test_areas_look_alike_inside_and_differ_between():
    """Nearest-centroid classification of frames by area from a crude texture statistic: areas must be
    separable far above chance (7 areas: chance ~14%)."""
    feats, areas = [], []
    for _i, img, tour, _world in iter_frames(seed=0, frames=300, size=(96, 72)):
        feats.append(_texture_stats(img))
        areas.append(int(tour.area[_i]))
    f, a = np.array(feats), np.array(areas)
    f = (f - f.mean(0)) / f.std(0)
    train, test = np.arange(len(a)) % 2 == 0, np.arange(len(a)) % 2 == 1
    cents = {k: f[train & (a == k)].mean(0) for k in np.unique(a)}
    keys = np.array(list(cents))
    d = np.linalg.norm(f[test][:, None, :] - np.array([cents[k] for k in keys])[None], axis=2)
    acc = (keys[d.argmin(1)] == a[test]).mean()
    assert acc > 0.6, acc


def test_view_area_is_what_the_camera_sees(small_run):
    """``view_area`` (majority of the pixels) agrees with the camera's own area on most frames and changes just
    before it at doorways and corners (the camera sees the next area first)."""
    t = small_run.tour
    agree = (small_run.view_area == t.area).mean()
    assert agree > 0.85, agree
    views = view_fractions(small_run.world, t)
    assert np.allclose(views.sum(axis=1), 1.0)
    pos, seen = area_changes(t), area_changes(small_run.view_area)
    lead = [pos[k] - seen[np.argmin(np.abs(seen - pos[k]))] for k in range(len(pos))]
    assert np.median(lead) >= 0


def test_decals_on_a_third_of_the_faces_and_rendered_where_placed():
    """Wall textures repeat every metre; decals (unique fixtures) on ~30% of the faces that border free space
    make one spot of a corridor differ from the next. A camera facing a decorated face sees its decal there."""
    import dataclasses

    world = build_world(0)
    solid = world.area_map < 0
    free = np.pad(~solid, 1)
    borders = np.stack([free[1:-1, :-2], free[1:-1, 2:], free[:-2, 1:-1], free[2:, 1:-1]], axis=-1) & solid[..., None]
    frac = (world.decal_id[borders] >= 0).mean()
    assert 0.2 < frac < 0.4 and (world.decal_id[~borders] < 0).all()
    # a decorated west face (face 0) of a wall cell whose west neighbour is free space
    ys, xs = np.nonzero((world.decal_id[..., 0] >= 0) & borders[..., 0])
    cy, cx = int(ys[0]), int(xs[0])
    u0, u1, z0, z1 = world.decal_rect[cy, cx, 0]
    cam_y = cy + 1 - (u0 + u1) / 2  # u runs along -y on a face hit by rays going +x
    pose = (cx - 0.6, float(cam_y), 0.0)  # 0.6 m in front, facing +x
    with_decal = render(world, *pose, size=(160, 120)).astype(float)
    without = render(dataclasses.replace(world, decals=None), *pose, size=(160, 120)).astype(float)
    changed = np.abs(with_decal - without).sum(axis=2) > 30
    assert changed.mean() > 0.02  # the decal covers part of the view
    rows = np.nonzero(changed.any(axis=1))[0]
    f = 80 / np.tan(np.radians(35))
    # its height on the wall maps to the expected image rows (horizon at row 60, camera at 1 m)
    assert abs(rows.min() - (60 - (z1 - 1.0) * f / 0.6)) < 4 and abs(rows.max() - (60 - (z0 - 1.0) * f / 0.6)) < 4


def test_simulate_command(tmp_path, capsys):
    import argparse

    from service import cmd_simulate

    parser = argparse.ArgumentParser()
    cmd_simulate.add_arguments(parser)
    assert cmd_simulate.run(parser.parse_args(["--out", str(tmp_path / "t"), "--frames", "30", "--size", "96x72",
                                               "--format", "jpg"])) == 0
    assert "wrote 30 frames (96x72 jpg)" in capsys.readouterr().out
    seq = (tmp_path / "t" / "sequence.txt").read_text().split()
    assert len(seq) == 30 and seq[0].endswith(".jpg") and (tmp_path / "t" / seq[-1]).is_file()
    assert cmd_simulate.run(parser.parse_args(["--out", str(tmp_path / "u"), "--size", "96by72"])) == 2
    assert cmd_simulate.run(parser.parse_args(["--out", str(tmp_path / "u"), "--frames", "5"])) == 2
    assert "at least 20" in capsys.readouterr().err and not (tmp_path / "u").exists()
