"""``semslam export --mcap FILE``: a map as an MCAP recording that Foxglove opens (foxglove-sdk writer).

In time order, for every stored frame: its thumbnail on ``/semslam/<robot>/image`` (``foxglove.CompressedImage``)
and an event on ``/semslam/<robot>/events`` (``new_place`` for a place's first frame, ``revisit`` for a revisit
keyframe, else ``frame``); whenever a place is first seen, the scene so far on ``/semslam/map/scene``
(``foxglove.SceneUpdate``: places as spheres at the viewer's layout positions, edges as lines) and the counts on
``/semslam/map/counts``. Topics and schemas: ``api.foxglove_scene``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import networkx as nx

from . import foxglove_scene as fs

KIND_TO_EVENT = {"place": "new_place", "revisit": "revisit", "sampled": "frame"}


def write_mcap(store: Any, path: str | Path, graph: nx.MultiGraph, scale_m: float = 50.0,
               overwrite: bool = False) -> dict[str, int]:
    """Write ``graph`` (a subgraph of ``store``'s place graph) and the frames of its places to ``path``.
    Returns the counts written: frames, images, events, scenes."""
    import foxglove
    from foxglove.channels import CompressedImageChannel, SceneUpdateChannel

    positions, sphere = fs.place_layout(graph, scale_m)
    robots = sorted({r for _, d in graph.nodes(data=True) for r in d.get("robots", ())})
    frames = []
    for p in graph.nodes:
        for f in store.frames_of_place(p, newest_first=False):
            frames.append((f.stamp, f.id, f))
    frames.sort(key=lambda t: (t[0], t[1]))
    first_seen = sorted((float(d.get("first_seen") or 0.0), p) for p, d in graph.nodes(data=True))
    out = {"frames": len(frames), "images": 0, "events": 0, "scenes": 0}
    ctx = foxglove.Context()
    writer = foxglove.open_mcap(str(path), allow_overwrite=overwrite, context=ctx)
    try:
        scene = SceneUpdateChannel(fs.SCENE_TOPIC, context=ctx)
        counts = foxglove.Channel(fs.COUNTS_TOPIC, schema=fs.COUNTS_SCHEMA, context=ctx)
        channels: dict[str, tuple[Any, Any]] = {}
        shown: set[int] = set()
        i_place = 0
        n_frames = 0

        def emit_scene(stamp: float) -> None:
            sub = graph.subgraph(shown)
            t = int(max(stamp, 0.0) * 1e9)
            scene.log(fs.scene_update(sub, positions, stamp, robots, sphere_m=sphere), log_time=t)
            counts.log(fs.counts_of(sub, n_frames), log_time=t)
            out["scenes"] += 1

        for stamp, fid, f in frames:
            new = False
            while i_place < len(first_seen) and first_seen[i_place][0] <= stamp:
                shown.add(first_seen[i_place][1])
                i_place += 1
                new = True
            if f.place_id not in shown:
                shown.add(f.place_id)
                new = True
            n_frames += 1
            if new:
                emit_scene(stamp)
            ch = channels.get(f.robot_id)
            if ch is None:
                ch = channels[f.robot_id] = (
                    CompressedImageChannel(fs.image_topic(f.robot_id), context=ctx),
                    foxglove.Channel(fs.events_topic(f.robot_id), schema=fs.EVENT_SCHEMA, context=ctx))
            t = int(max(stamp, 0.0) * 1e9)
            thumb = store.get_thumbnail(fid)
            if thumb is not None:
                data, media = thumb
                ch[0].log(fs.compressed_image(data, "png" if media.endswith("png") else "jpeg", stamp, f.robot_id),
                          log_time=t)
                out["images"] += 1
            ch[1].log({"type": KIND_TO_EVENT.get(f.kind, "frame"), "robot_id": f.robot_id, "seq": int(f.seq),
                       "stamp": float(stamp), "place_id": int(f.place_id), "new_place": f.kind == "place",
                       "similarity": None if f.similarity is None else float(f.similarity), "frame_id": int(fid)},
                      log_time=t)
            out["events"] += 1
        end = max([float(d.get("last_seen") or 0.0) for _, d in graph.nodes(data=True)] + [f[0] for f in frames[-1:]]
                  or [0.0])
        if len(shown) < graph.number_of_nodes() or not out["scenes"]:  # places without frames, or no frame at all
            shown.update(graph.nodes)
            emit_scene(end)
        else:  # the final counts, at the last frame
            counts.log(fs.counts_of(graph.subgraph(shown), n_frames), log_time=int(max(end, 0.0) * 1e9))
    finally:
        writer.close()
    return out
