"""The robot's tour through the plan and the ground truth derived from its poses.

The tour (see ``TOUR``) drives once round the corridor loop and on past its start (the loop closure), enters the
north room twice, the east room once, and goes out and back along the dead-end corridor. The robot turns in place
at each waypoint and drives straight between them; poses are sampled at equal steps of *effort* (metres driven plus
``TURN_COST`` metres per radian turned), then lightly smoothed, so a tour of N frames always covers the whole route
and consecutive poses are close (camera rate). A smooth seeded wobble (a few cm, a few degrees) makes the route a
little different per seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import cKDTree

from simulator.world import World

TURN_COST = 1.5  #: metres of effort per radian turned in place
SMOOTHING = 0.25  #: Gaussian smoothing of the sampled poses, in metres of effort

#: waypoints (x, y) and the leg each drive belongs to
TOUR: tuple[tuple[float, float, str], ...] = (
    (2.0, 17.0, "start"),
    (2.0, 8.0, "lap1"),
    (14.5, 8.0, "lap1"),
    (14.5, 3.5, "room-north-visit1"),
    (14.5, 8.0, "room-north-visit1"),
    (28.0, 8.0, "lap1"),
    (28.0, 13.5, "lap1"),
    (33.0, 13.5, "room-east-visit"),
    (28.0, 13.5, "room-east-visit"),
    (28.0, 20.0, "lap1"),
    (9.0, 20.0, "lap1"),
    (9.0, 29.5, "dead-end-out"),
    (9.0, 20.0, "dead-end-back"),
    (2.0, 20.0, "lap1"),
    (2.0, 8.0, "loop-closure"),
    (14.5, 8.0, "loop-closure"),
    (14.5, 3.5, "room-north-visit2"),
    (14.5, 8.0, "room-north-visit2"),
    (22.0, 8.0, "end"),
)


@dataclass(frozen=True)
class Tour:
    """Sampled poses of one tour."""

    x: np.ndarray  # (N,) metres
    y: np.ndarray
    heading: np.ndarray  # radians from +x towards +y, wrapped to (-pi, pi]
    effort: np.ndarray  # (N,) cumulative effort, metres
    area: np.ndarray  # (N,) area id of the cell the camera is in
    leg: tuple[str, ...]  # (N,) the leg of TOUR each frame belongs to

    def __len__(self) -> int:
        return len(self.x)


def _keyframes() -> tuple[np.ndarray, list[str]]:
    """(K, 4) rows (effort, x, y, unwrapped heading) at the ends of every turn and drive, and each row's leg."""
    x0, y0, _ = TOUR[0]
    dx, dy = TOUR[1][0] - x0, TOUR[1][1] - y0
    th = float(np.arctan2(dy, dx))
    rows = [(0.0, x0, y0, th)]
    legs = [TOUR[1][2]]
    s = 0.0
    for (xa, ya, _), (xb, yb, leg) in zip(TOUR[:-1], TOUR[1:], strict=True):
        want = float(np.arctan2(yb - ya, xb - xa))
        turn = (want - th + np.pi) % (2 * np.pi) - np.pi
        if abs(abs(turn) - np.pi) < 1e-9:
            turn = np.pi  # turn round anticlockwise on the plan
        if abs(turn) > 1e-9:
            th += turn
            s += abs(turn) * TURN_COST
            rows.append((s, xa, ya, th))
            legs.append(leg)
        s += float(np.hypot(xb - xa, yb - ya))
        rows.append((s, xb, yb, th))
        legs.append(leg)
    return np.asarray(rows), legs


MIN_FRAMES = 20


def check_frames(frames: int) -> int:
    """``frames`` if a tour can be spread over that many frames; a clear ``ValueError`` otherwise."""
    if frames < MIN_FRAMES:
        raise ValueError(f"a tour needs at least {MIN_FRAMES} frames, got {frames}")
    return frames


def make_tour(world: World, frames: int, seed: int = 0) -> Tour:
    """``frames`` poses along the whole of ``TOUR`` (deterministic per ``seed``)."""
    check_frames(frames)
    key, key_legs = _keyframes()
    total = key[-1, 0]
    s = np.linspace(0.0, total, frames)
    x = np.interp(s, key[:, 0], key[:, 1])
    y = np.interp(s, key[:, 0], key[:, 2])
    th = np.interp(s, key[:, 0], key[:, 3])
    sigma = SMOOTHING / (total / (frames - 1))
    if sigma > 0.3:
        x, y, th = (gaussian_filter1d(a, sigma, mode="nearest") for a in (x, y, th))
    # seeded wobble: smooth noise defined on a 0.5 m effort grid, so it does not depend on the frame count
    rng = np.random.default_rng([seed, 7])
    grid = np.arange(0.0, total + 1.0, 0.5)
    wob = gaussian_filter1d(rng.standard_normal((3, grid.size)), 4.0, axis=1, mode="wrap") * 4.0
    lat = np.interp(s, grid, wob[0]) * 0.05
    th = th + np.interp(s, grid, wob[1]) * np.radians(2.0)
    x = x - np.sin(th) * lat
    y = y + np.cos(th) * lat
    area = world.area_at(x, y)
    if (area < 0).any():
        raise RuntimeError("tour leaves the free space of the plan")  # a bug in TOUR, not bad input
    leg_idx = np.searchsorted(key[:, 0], s, side="left").clip(0, len(key_legs) - 1)
    legs = tuple(key_legs[i] for i in leg_idx)
    heading = (th + np.pi) % (2 * np.pi) - np.pi
    return Tour(x=x, y=y, heading=heading, effort=s, area=area.astype(int), leg=legs)


def ground_truth_revisits(
    tour: Tour, distance: float = 0.5, heading_deg: float = 20.0, min_separation: float = 10.0
) -> np.ndarray:
    """``(M, 2)`` rows ``(frame, match)``, ``match < frame``: the camera poses are within ``distance`` metres and
    ``heading_deg`` degrees, and the robot has moved at least ``min_separation`` metres of effort in between
    (the recent frames excluded). Sorted by frame, then match."""
    pts = np.column_stack([tour.x, tour.y])
    pairs = cKDTree(pts).query_pairs(distance, output_type="ndarray")
    if pairs.size == 0:
        return np.zeros((0, 2), dtype=int)
    a, b = pairs.min(axis=1), pairs.max(axis=1)
    dh = np.abs((tour.heading[b] - tour.heading[a] + np.pi) % (2 * np.pi) - np.pi)
    keep = (dh <= np.radians(heading_deg)) & (tour.effort[b] - tour.effort[a] >= min_separation)
    out = np.column_stack([b[keep], a[keep]])
    return out[np.lexsort((out[:, 1], out[:, 0]))]


def area_changes(tour: Tour | np.ndarray) -> np.ndarray:
    """Frame indices where the area (the camera's, or any per-frame area array) differs from the previous frame's."""
    area = tour.area if isinstance(tour, Tour) else np.asarray(tour)
    return np.flatnonzero(np.diff(area) != 0) + 1


def segmentation_scores(new_place_frames, changes, n_frames: int, tolerance: int = 3) -> dict:
    """Score place segmentation against the tour's truth: area ``changes`` with a new place within ``tolerance``
    frames (detected), and new places after frame 0 with no change within ``tolerance`` frames (spurious, also
    per 100 frames). Issue 7's target: every change detected, at most 1 spurious place per 100 frames."""
    new = np.asarray(new_place_frames, dtype=np.int64)
    new = new[new > 0]
    changes = np.asarray(changes, dtype=np.int64)
    if len(new) and len(changes):
        near = np.abs(new[:, None] - changes[None, :]) <= tolerance
        detected, spurious = int(near.any(axis=0).sum()), int((~near.any(axis=1)).sum())
    else:
        detected, spurious = 0, len(new)
    return {"changes": len(changes), "detected": detected, "places": len(new) + 1, "spurious": spurious,
            "spurious_per_100": 100.0 * spurious / n_frames}


def view_fractions(world: World, tour: Tour, size: tuple[int, int] = (80, 60)) -> np.ndarray:
    """``(N, n_areas)``: per frame, the fraction of the image showing each area's walls, floor and ceiling
    (rendered at a fixed small ``size``, so it does not depend on the output resolution)."""
    from simulator.render import render_view

    return np.array([render_view(world, tour.x[i], tour.y[i], tour.heading[i], size)[1] for i in range(len(tour))])
