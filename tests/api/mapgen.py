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
