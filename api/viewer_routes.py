"""The reads the web viewer needs beyond the map API proper: the robots (selector, colours), a robot's track (its
places in the order it visited them), a place's frames page by page, and a stored frame's thumbnail.

HTTP only (``add_routes`` is called by ``api.http_transport.create_app``); the work is in ``ViewerQueries`` so a
transport never touches the store itself. Routes:

    GET /api/v1/robots                          robots with their place / frame counts, first and last seen
    GET /api/v1/robots/{robot}/track            ?since ?until: [{place_id, first_seen, last_seen, frames}] in time
    GET /api/v1/places/{id}/frames              ?limit (1..200, 24) ?offset: the place's frames, oldest first
    GET /api/v1/frames/{id}/thumbnail           the stored JPEG / PNG thumbnail of a frame
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import FastAPI, Query, Response
from fastapi import Path as PathParam
from pydantic import BaseModel, ConfigDict, Field

from storage import NotFoundError as StoreNotFound

from .errors import NotFound
from .models import API_VERSION, MAX_ID, FrameRef

PREFIX = "/api/v1"
ROBOT_ID = r"^[A-Za-z0-9_.\-]{1,64}$"


class _Out(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RobotInfo(_Out):
    id: str
    places: int = Field(description="places the robot has been in")
    first_seen: float
    last_seen: float


class RobotList(_Out):
    api_version: str = API_VERSION
    robots: list[RobotInfo]


class TrackStep(_Out):
    place_id: int
    first_seen: float = Field(description="the robot's first frame in the place on this visit")
    last_seen: float = Field(description="its last frame there before it moved on")
    frames: int = Field(description="the robot's stored frames of this visit")


class RobotTrack(_Out):
    api_version: str = API_VERSION
    robot_id: str
    steps: list[TrackStep] = Field(description="consecutive stored frames in one place make one step")


class FramePage(_Out):
    api_version: str = API_VERSION
    place_id: int
    total: int
    offset: int
    limit: int
    frames: list[FrameRef]


class TrackQuery(BaseModel):
    model_config = ConfigDict(extra="forbid")
    since: float | None = Field(None, allow_inf_nan=False)
    until: float | None = Field(None, allow_inf_nan=False)


class FramesQuery(BaseModel):
    model_config = ConfigDict(extra="forbid")
    limit: int = Field(24, ge=1, le=200)
    offset: int = Field(0, ge=0, le=MAX_ID)


class ViewerQueries:
    """Over a ``storage.MapStore`` (the daemon's, or a read-only one)."""

    def __init__(self, store: Any) -> None:
        self.store = store

    def robots(self) -> RobotList:
        counts = self.store.robot_place_counts()
        return RobotList(robots=[RobotInfo(id=r.robot_id, places=counts.get(r.robot_id, 0), first_seen=r.first_seen,
                                           last_seen=r.last_seen) for r in self.store.list_robots()])

    def track(self, robot_id: str, q: TrackQuery | None = None) -> RobotTrack:
        q = q or TrackQuery()
        if self.store.robot_state(robot_id) is None:
            raise NotFound(f"no robot {robot_id!r}")
        steps = self.store.robot_track(robot_id, since=q.since, until=q.until)
        return RobotTrack(robot_id=robot_id, steps=[TrackStep(place_id=p, first_seen=a, last_seen=b, frames=n)
                                                    for p, a, b, n in steps])

    def frames(self, place_id: int, q: FramesQuery | None = None) -> FramePage:
        q = q or FramesQuery()
        try:
            self.store.get_place(place_id)
        except StoreNotFound:
            raise NotFound(f"no place {place_id}") from None
        total = self.store.count_frames(place_id=place_id)
        rows = self.store.frames_of_place(place_id, limit=q.limit, offset=q.offset, newest_first=False)
        return FramePage(place_id=place_id, total=total, offset=q.offset, limit=q.limit, frames=[
            FrameRef(id=f.id, robot_id=f.robot_id, seq=f.seq, stamp=f.stamp, kind=f.kind, similarity=f.similarity,
                     source=f.source) for f in rows])

    def frame_thumbnail(self, frame_id: int) -> tuple[bytes, str]:
        try:
            thumb = self.store.get_thumbnail(frame_id)
        except StoreNotFound:
            raise NotFound(f"no frame {frame_id}") from None
        if thumb is None:
            raise NotFound(f"frame {frame_id} has no stored thumbnail")
        return thumb


RobotPath = Annotated[str, PathParam(pattern=ROBOT_ID, description="robot id")]
PlacePath = Annotated[int, PathParam(ge=1, le=MAX_ID, description="place id")]
FramePath = Annotated[int, PathParam(ge=1, le=MAX_ID, description="frame id")]


def _j(model: BaseModel) -> Response:
    return Response(model.model_dump_json(), media_type="application/json")


def add_routes(app: FastAPI, views: ViewerQueries, errors: dict) -> None:
    """The routes above on ``app`` (errors: the OpenAPI error responses of the other routes)."""
    @app.get(f"{PREFIX}/robots", response_model=RobotList, responses=errors, tags=["robots"])
    def robots() -> Response:
        return _j(views.robots())

    @app.get(f"{PREFIX}/robots/{{robot_id}}/track", response_model=RobotTrack, responses=errors, tags=["robots"])
    def track(robot_id: RobotPath, q: Annotated[TrackQuery, Query()]) -> Response:
        """The robot's places in the order it visited them (its stored frames, run-length by place)."""
        return _j(views.track(robot_id, q))

    @app.get(f"{PREFIX}/places/{{place_id}}/frames", response_model=FramePage, responses=errors, tags=["places"])
    def frames(place_id: PlacePath, q: Annotated[FramesQuery, Query()]) -> Response:
        return _j(views.frames(place_id, q))

    @app.get(f"{PREFIX}/frames/{{frame_id}}/thumbnail", response_class=Response, responses=errors,
             tags=["places"])
    def frame_thumbnail(frame_id: FramePath) -> Response:
        data, media = views.frame_thumbnail(frame_id)
        return Response(data, media_type=media, headers={"Cache-Control": "max-age=3600"})
