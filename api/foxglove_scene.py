"""The map as Foxglove messages (foxglove-sdk schemas): the place graph as a ``foxglove.SceneUpdate``, a frame as a
``foxglove.CompressedImage``, events and map counts as JSON; shared by the live WebSocket server
(``api.foxglove_transport``) and the MCAP export (``api.foxglove_mcap``).

Topics (one set per robot, ``<robot>`` is the robot id):

| topic | schema | what |
|---|---|---|
| ``/semslam/<robot>/image`` | foxglove.CompressedImage | latest frame (live), stored thumbnails (MCAP) |
| ``/semslam/<robot>/events`` | JSON | the daemon's event per processed frame (``docs/daemon.md``) |
| ``/semslam/map/scene`` | foxglove.SceneUpdate | places as spheres, edges as lines (frame ``map``) |
| ``/semslam/map/counts`` | JSON | places, frames, edges, robots |

Place positions: where a place's reference frame has a robot pose (version-2 attachment, ROS 2 odometry, a bag's
odometry topic), the pose's (x, y) in metres; places without one at the viewer's layout (``api.layout``, y
flipped so the picture reads as in the viewer from above), scaled to ``scale_m`` metres or, beside posed places, to
their extent and set to the right of them, so the two groups never mix coordinates.
"""

from __future__ import annotations

from typing import Any

import networkx as nx
import numpy as np

from .layout import layout_with_spacing

SCENE_TOPIC = "/semslam/map/scene"
COUNTS_TOPIC = "/semslam/map/counts"
MAP_FRAME = "map"

#: edge kind -> RGBA in [0, 1]; the web viewer uses the same colours (api/static/viewer.css)
EDGE_COLOURS = {"traversal": (0.48, 0.54, 0.65, 1.0), "revisit": (0.90, 0.45, 0.11, 1.0),
                "operator": (0.12, 0.62, 0.34, 1.0)}
#: robot colours (first robot of a place), in the order robots are first seen; the viewer's palette
ROBOT_COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22",
                 "#ff7f0e", "#393b79", "#637939", "#843c39", "#7b4173", "#3182bd", "#e6550d", "#31a354"]

COUNTS_SCHEMA = {"type": "object", "properties": {k: {"type": "integer"} for k in
                                                  ("places", "frames", "edges", "robots")}}
EVENT_SCHEMA = {"type": "object", "properties": {
    "type": {"type": "string"}, "robot_id": {"type": "string"}, "seq": {"type": "integer"},
    "stamp": {"type": "number"}, "place_id": {"type": ["integer", "null"]}, "new_place": {"type": "boolean"},
    "similarity": {"type": ["number", "null"]}, "frame_id": {"type": ["integer", "null"]}}}


def image_topic(robot_id: str) -> str:
    return f"/semslam/{robot_id}/image"


def events_topic(robot_id: str) -> str:
    return f"/semslam/{robot_id}/events"


def _rgba(hex_colour: str, a: float = 1.0) -> tuple[float, float, float, float]:
    h = hex_colour.lstrip("#")
    return int(h[0:2], 16) / 255, int(h[2:4], 16) / 255, int(h[4:6], 16) / 255, a


def robot_colour(robot_id: str, robots: list[str]) -> tuple[float, float, float, float]:
    i = robots.index(robot_id) if robot_id in robots else len(robots)
    return _rgba(ROBOT_COLOURS[i % len(ROBOT_COLOURS)])


def place_layout(graph: nx.Graph, scale_m: float = 50.0) -> tuple[dict[int, tuple[float, float]], float]:
    """(place id -> (x, y) in metres in the ``map`` frame, sphere diameter in metres). Places whose reference
    frame has a pose (node attributes ``pose_x`` / ``pose_y``) sit at it; the others at the viewer's layout with
    y pointing up (``scale_m`` wide, or as wide as the posed places and to their right when there are some).
    Spheres are 0.8 of the smallest distance between two places (at most 2 m, at least 5 cm)."""
    posed = {p: (float(d["pose_x"]), float(d["pose_y"])) for p, d in graph.nodes(data=True)
             if d.get("pose_x") is not None and d.get("pose_y") is not None}
    rest = graph.subgraph([p for p in graph.nodes if p not in posed])
    positions = dict(posed)
    if len(rest):
        pos, _spacing = layout_with_spacing(rest)
        if posed:
            xy = np.array(list(posed.values()))
            lo, hi = xy.min(axis=0), xy.max(axis=0)
            width = max(float((hi - lo).max()), 1.0)
            x0, y0 = float(hi[0]) + 0.2 * width, float(lo[1])
        else:
            width, x0, y0 = scale_m, 0.0, 0.0
        positions.update({p: (x0 + x * width, y0 + (1.0 - y) * width) for p, (x, y) in pos.items()})
    return positions, _sphere_diameter(positions)


def _sphere_diameter(positions: dict[int, tuple[float, float]]) -> float:
    """0.8 of the smallest distance between two distinct positions (scipy's k-d tree), within [0.05, 2.0] m."""
    from scipy.spatial import cKDTree

    xy = np.unique(np.array(list(positions.values()), dtype=np.float64).reshape(-1, 2), axis=0)
    if len(xy) < 2:
        return 1.0
    dist, _ = cKDTree(xy).query(xy, k=2)
    return max(0.05, min(2.0, float(dist[:, 1].min()) * 0.8))


def timestamp(stamp: float):
    from foxglove.messages import Timestamp

    return Timestamp.from_epoch_secs(max(0.0, float(stamp)))


def scene_update(graph: nx.MultiGraph, positions: dict[int, tuple[float, float]], stamp: float,
                 robots: list[str] | None = None, edges: bool = True, sphere_m: float = 1.0):
    """``foxglove.SceneUpdate``: an entity ``place/<id>`` per node (a sphere coloured by its first robot, text with
    its id / label) and an entity ``edges/<kind>`` per edge kind (line list); the whole scene replaces the last.
    ``sphere_m``: the spheres' diameter (``place_layout``'s)."""
    from foxglove.messages import (
        Color,
        KeyValuePair,
        LinePrimitive,
        LinePrimitiveLineType,
        Point3,
        Pose,
        Quaternion,
        SceneEntity,
        SceneUpdate,
        SpherePrimitive,
        TextPrimitive,
        Vector3,
    )

    robots = robots if robots is not None else sorted({r for _, d in graph.nodes(data=True)
                                                       for r in d.get("robots", ())})
    size = sphere_m
    ts = timestamp(stamp)
    identity = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
    entities = []
    for p, d in graph.nodes(data=True):
        if p not in positions:
            continue
        x, y = positions[p]
        place_robots = sorted(d.get("robots", ()))
        colour = robot_colour(place_robots[0], robots) if place_robots else (0.4, 0.4, 0.4, 1.0)
        visits = int(d.get("visit_count") or 1)
        r = size * (1 + 0.15 * min(visits - 1, 10))
        label = d.get("label") or ""
        entities.append(SceneEntity(
            timestamp=ts, frame_id=MAP_FRAME, id=f"place/{p}",
            metadata=[KeyValuePair(key="place_id", value=str(p)), KeyValuePair(key="label", value=label),
                      KeyValuePair(key="visits", value=str(visits)),
                      KeyValuePair(key="robots", value=",".join(place_robots))],
            spheres=[SpherePrimitive(pose=Pose(position=Vector3(x=x, y=y, z=0.0), orientation=identity),
                                     size=Vector3(x=r, y=r, z=r), color=Color(r=colour[0], g=colour[1],
                                                                             b=colour[2], a=colour[3]))],
            texts=[TextPrimitive(pose=Pose(position=Vector3(x=x, y=y, z=r), orientation=identity), billboard=True,
                                 font_size=12.0, scale_invariant=True, color=Color(r=0.1, g=0.1, b=0.1, a=1.0),
                                 text=label or str(p))],
        ))
    if edges:
        by_kind: dict[str, list] = {}
        for u, v, d in graph.edges(data=True):
            if u in positions and v in positions and u != v:
                by_kind.setdefault(d.get("kind", "traversal"), []).extend(
                    [Point3(x=positions[u][0], y=positions[u][1], z=0.0),
                     Point3(x=positions[v][0], y=positions[v][1], z=0.0)])
        for kind, points in sorted(by_kind.items()):
            c = EDGE_COLOURS.get(kind, (0.5, 0.5, 0.5, 1.0))
            entities.append(SceneEntity(
                timestamp=ts, frame_id=MAP_FRAME, id=f"edges/{kind}",
                metadata=[KeyValuePair(key="kind", value=kind), KeyValuePair(key="edges", value=str(len(points) // 2))],
                lines=[LinePrimitive(type=LinePrimitiveLineType.LineList, pose=Pose(
                    position=Vector3(x=0.0, y=0.0, z=0.0), orientation=identity), thickness=2.0 if kind == "traversal"
                    else 3.0, scale_invariant=True, points=points, color=Color(r=c[0], g=c[1], b=c[2], a=c[3]))],
            ))
    return SceneUpdate(entities=entities)


def compressed_image(data: bytes, fmt: str, stamp: float, robot_id: str):
    """``foxglove.CompressedImage`` of a JPEG / PNG (``fmt`` "jpeg" / "png"), frame id = the robot's camera."""
    from foxglove.messages import CompressedImage

    return CompressedImage(timestamp=timestamp(stamp), frame_id=f"{robot_id}/camera", data=bytes(data), format=fmt)


def counts_of(graph: nx.MultiGraph, frames: int) -> dict[str, Any]:
    robots = {r for _, d in graph.nodes(data=True) for r in d.get("robots", ())}
    return {"places": graph.number_of_nodes(), "frames": int(frames), "edges": graph.number_of_edges(),
            "robots": len(robots)}
