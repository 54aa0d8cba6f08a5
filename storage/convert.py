"""Rows -> records: the plain records of ``storage.records`` from ORM rows (no ORM object leaves ``storage``)."""

from __future__ import annotations

import numpy as np

from . import schema as S  # noqa: N812
from .records import EdgeRecord, FrameRecord, PatchEntry, PlaceRecord, RobotState


def as_place(p: S.Place, robots: tuple[str, ...]) -> PlaceRecord:
    return PlaceRecord(id=p.id, first_seen=p.first_seen, last_seen=p.last_seen, visit_count=p.visit_count,
                       reference_frame_id=p.reference_frame_id, robots=tuple(robots), label=p.label, note=p.note,
                       created_by=p.created_by, rev=p.rev)


def as_edge(e: S.Edge) -> EdgeRecord:
    return EdgeRecord(id=e.id, src=e.src, dst=e.dst, kind=e.kind, score=e.score, robot_id=e.robot_id,
                      created_at=e.created_at, updated_at=e.updated_at, count=e.count, note=e.note,
                      removed=bool(e.removed), rev=e.rev)


def as_frame(f: S.Frame, vectors: dict[str, bytes], thumbnail: bool) -> FrameRecord:
    grid = None
    if f.category_grid is not None:
        grid = np.frombuffer(f.category_grid, dtype="<i4").reshape(f.grid_rows, f.grid_cols).astype(np.int64)
    return FrameRecord(robot_id=f.robot_id, seq=f.seq, stamp=f.stamp, place_id=f.place_id, session_id=f.session_id,
                       kind=f.kind, category_grid=grid, descriptor=f.descriptor, vectors=vectors,
                       thumbnail=(None if f.thumbnail is None else bytes(f.thumbnail)) if thumbnail else None,
                       thumbnail_type=f.thumbnail_type, similarity=f.similarity, source=f.source, id=f.id,
                       pose=None if f.pose_x is None else (f.pose_x, f.pose_y, f.pose_z, f.pose_yaw))


def as_patch(r: S.PatchMemoryRow) -> PatchEntry:
    return PatchEntry(category=r.category, signature=np.frombuffer(r.signature, dtype="<f8").copy(),
                      pixels=bytes(r.pixels), pixels_type=r.pixels_type, source_frame_id=r.source_frame_id,
                      source=r.source, distance=r.distance, updated_at=r.updated_at)


def as_robot_state(r: S.Robot) -> RobotState:
    return RobotState(robot_id=r.id, first_seen=r.first_seen, last_seen=r.last_seen, last_place_id=r.last_place_id,
                      last_frame_id=r.last_frame_id, last_seq=r.last_seq, last_session_id=r.last_session_id)
