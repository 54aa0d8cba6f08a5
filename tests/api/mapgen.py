"""A generated map for the API tests: simulator frames through the real thesis pipeline into the real store.

Frames of the simulated indoor tour (``simulator.writer.iter_frames``) go through ``SemanticPipeline.step``
(patch signatures -> Fuzzy ART -> clusters -> descriptor -> resolver -> patch memory); every frame is stored with
its category grid, descriptor and a JPEG thumbnail. A place starts where the location resolver says "new place" or
where the simulated camera moves into another area (the simulator's ground truth, so that a short tour gives several
places); consecutive places are joined by a traversal edge and every frame's place words are added to its place.
One revisit edge (last place -> first place, the tour loops) and one operator link are added, and the patch
memory is saved as long-term memory.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from semslam_core.pipeline import SemanticPipeline
from semslam_core.place_words import as_dict, frame_words
from storage import FrameRecord, MapStore


@dataclass
class GeneratedMap:
    store: MapStore
    places: list[int]
    frames: list[int]
    edges: dict[str, list[int]]
    images: list[np.ndarray]  # the BGR frames, in order
    frame_places: list[int]


def _jpeg(img: np.ndarray, quality: int = 80) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buf.tobytes()


def build_map(store: MapStore, frames: int = 24, seed: int = 0, robot: str = "r1", t0: float = 1_700_000_000.0,
              min_place_frames: int = 2) -> GeneratedMap:
    from simulator.writer import iter_frames

    pipe = SemanticPipeline()
    places: list[int] = []
    frame_ids: list[int] = []
    edges: dict[str, list[int]] = {"traversal": [], "revisit": [], "operator": []}
    images: list[np.ndarray] = []
    frame_places: list[int] = []
    since_new = 0
    with store.write() as w:
        sid = w.begin_session(robot, started=t0)
    prev_area = None
    for i, img, tour, _world in iter_frames(seed, frames=frames):
        stamp = t0 + i * 0.5
        step = pipe.step(img, source=i)
        images.append(img)
        with store.write() as w:
            area = int(tour.area[i])
            new = not places or ((step.decision.new_place or area != prev_area) and since_new >= min_place_frames)
            prev_area = area
            if new:
                pid = w.add_place(robot, stamp)
                if places:
                    edges["traversal"].append(w.add_edge(places[-1], pid, "traversal", robot_id=robot, stamp=stamp))
                places.append(pid)
                since_new = 0
            else:
                pid = places[-1]
                w.touch_place(pid, stamp, robot_id=robot)
            since_new += 1
            thumb = cv2.resize(img, (160, 120), interpolation=cv2.INTER_AREA)
            fid = w.add_frame(FrameRecord(robot_id=robot, seq=i, stamp=stamp, place_id=pid, session_id=sid,
                                          kind="place" if new else "sampled",
                                          category_grid=step.description.category_grid,
                                          descriptor=step.description.descriptor.to_dict(),
                                          thumbnail=_jpeg(thumb), thumbnail_type="image/jpeg",
                                          similarity=float(step.decision.similarity), source=f"frame{i:04d}"))
            if new:
                w.set_reference_frame(pid, fid)
            w.add_place_words(pid, as_dict(frame_words(img)))  # as the mapper does (semslam_core.place_words)
            for c in step.memory_changed:
                rec = pipe.memory.best(c)
                ok, png = cv2.imencode(".png", rec.pixels)
                w.upsert_patch(c, rec.signature, png.tobytes(), distance=rec.distance, source_frame_id=fid)
            w.save_art_state(pipe.art.to_state())
        frame_ids.append(fid)
        frame_places.append(pid)
    assert len(places) >= 4, f"the generated tour made only {len(places)} places"
    with store.write() as w:
        edges["revisit"].append(w.add_edge(places[-1], places[0], "revisit", score=7.5, robot_id=robot,
                                           stamp=t0 + frames * 0.5))
        w.set_label(places[0], "kitchen")
        w.set_note(places[0], "start of the tour")
        w.end_session(sid, ended=t0 + frames * 0.5)
    edges["operator"].append(store.add_operator_edge(places[1], places[3], note="door"))
    return GeneratedMap(store, places, frame_ids, edges, images, frame_places)


@dataclass
class FleetMap:
    places: list[int]
    robots: list[str]
    tracks: dict[str, list[int]]  # robot -> its places in visit order (consecutive frames merged)
    edges: int
    parallel: list[tuple[int, int]]  # place pairs joined by edges of two kinds


def build_fleet_map(store: MapStore, n_places: int = 2000, n_robots: int = 14, seed: int = 3,
                    t0: float = 1_700_000_000.0) -> FleetMap:
    """A large map of several robots in one transaction (no pipeline: synthetic places, one small JPEG frame per
    step): the building is a 50 x 40 grid of cells, each cell a place; the robots take turns stepping to a
    neighbouring cell (an unexplored one when there is one, else a random one) until every cell is a place. A
    step into a new cell adds a place and a traversal edge; a step into a known cell is a revisit (visit count,
    a revisit edge beside the traversal edge: two kinds between the same two places). A few places carry labels
    and notes."""
    rng = np.random.default_rng(seed)
    cols = 50
    rows = int(np.ceil(n_places / cols))
    robots = [f"bot{i:02d}" for i in range(n_robots)]
    thumb = _jpeg(cv2.resize(rng.integers(0, 255, (6, 8, 3), dtype=np.uint8), (160, 120)), 60)
    place_of: dict[tuple[int, int], int] = {}
    places: list[int] = []
    tracks: dict[str, list[int]] = {r: [] for r in robots}
    pairs: dict[tuple[int, int], set[str]] = {}
    at = {r: (int(rng.integers(0, cols)), int(rng.integers(0, rows))) for r in robots}
    seq = dict.fromkeys(robots, 0)
    t = t0
    n_edges = 0

    def cells_near(c):
        x, y = c
        return [(x + dx, y + dy) for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= x + dx < cols and 0 <= y + dy < rows and (y + dy) * cols + x + dx < n_places]

    def path_to_unexplored(start):
        back = {start: None}
        queue = deque([start])
        while queue:
            c = queue.popleft()
            if c not in place_of:
                path = []
                while c != start:
                    path.append(c)
                    c = back[c]
                return path[::-1]
            for nb in cells_near(c):
                if nb not in back:
                    back[nb] = c
                    queue.append(nb)
        return []

    plan: dict[str, list] = {r: [] for r in robots}
    with store.write() as w:
        sessions = {r: w.begin_session(r, started=t0) for r in robots}
        prev: dict[str, int | None] = dict.fromkeys(robots)
        while len(places) < n_places:
            for r in robots:
                if len(places) >= n_places:
                    break
                here = at[r]
                if prev[r] is not None:
                    near = cells_near(here)
                    new = [c for c in near if c not in place_of]
                    if new:
                        here = new[int(rng.integers(0, len(new)))]
                        plan[r] = []
                    else:  # over known places towards the nearest unexplored cell (breadth-first)
                        if not plan[r] or plan[r][-1] in place_of:
                            plan[r] = path_to_unexplored(here)
                        here = plan[r].pop(0) if plan[r] else near[int(rng.integers(0, len(near)))]
                at[r] = here
                t += 2.0
                known = here in place_of
                if known:
                    pid = place_of[here]
                    w.touch_place(pid, t, robot_id=r, visit=prev[r] != pid)
                else:
                    pid = place_of[here] = w.add_place(r, t)
                    places.append(pid)
                fid = w.add_frame(FrameRecord(robot_id=r, seq=seq[r], stamp=t, place_id=pid, session_id=sessions[r],
                                              kind="revisit" if known else "place", thumbnail=thumb,
                                              thumbnail_type="image/jpeg"))
                seq[r] += 1
                if not known:
                    w.set_reference_frame(pid, fid)
                tracks[r].append(pid)
                if prev[r] is not None and prev[r] != pid:
                    kinds = pairs.setdefault((min(prev[r], pid), max(prev[r], pid)), set())
                    for kind in ("traversal", "revisit") if known else ("traversal",):
                        if kind not in kinds:
                            w.add_edge(prev[r], pid, kind, score=15.0 if kind == "revisit" else None, robot_id=r,
                                       stamp=t)
                            kinds.add(kind)
                            n_edges += 1
                prev[r] = pid
        for r in robots:
            w.end_session(sessions[r], ended=t)
        for i, pid in enumerate(places[:: max(1, n_places // 12)]):
            w.set_label(pid, f"dock {i}")
            if i % 2 == 0:
                w.set_note(pid, f"charging station {i}")
    parallel = [k for k, v in pairs.items() if len(v) > 1]
    return FleetMap(places, robots, {r: _runs(v) for r, v in tracks.items()}, n_edges, parallel)


def _runs(seq: list[int]) -> list[int]:
    out: list[int] = []
    for p in seq:
        if not out or out[-1] != p:
            out.append(p)
    return out


def loop_tour(n: int, loops: int, seed: int = 0):
    """A place graph for layout tests and benchmarks: a path of ``n`` places with ``loops`` random extra edges."""
    import random

    import networkx as nx

    g = nx.MultiGraph()
    nx.add_path(g, range(1, n + 1))
    r = random.Random(seed)
    for _ in range(loops):
        g.add_edge(r.randrange(1, n + 1), r.randrange(1, n + 1))
    return g
