"""What the Mapper hands out (service.mapper): the outcome of a processed frame, lookup candidates, and the
result of a frame in localization mode."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class RevisitMatch:
    place_id: int
    frame_id: int
    score: float


@dataclass
class Candidate:
    frame_id: int
    place_id: int
    score: float


@dataclass
class FrameOutcome:
    robot_id: str
    seq: int
    stamp: float
    place_id: int
    new_place: bool
    similarity: float
    frame_id: int | None
    revisit: RevisitMatch | None
    candidates: list[Candidate]
    timings_ms: dict[str, float]
    kind: str | None = None  # stored frame kind ("place" / "revisit" / "sampled"), None when not kept


@dataclass
class LookupCandidate:
    place_id: int
    frame_id: int
    score: float
    verified: bool
    margin: float | None = None  # score minus the best score elsewhere on the map (revisit.lookup_margin_ranks)


@dataclass
class Localization:
    """A robot's frame matched to the saved map (localization mode): nothing was added, learned or written.
    ``place_id`` / ``frame_id`` / ``score``: the best candidate (None when the map has none); ``verified``: its
    accumulated score reaches ``revisit.threshold``; ``revisit``: the match when verified (daemon events then
    have type ``revisit``)."""

    robot_id: str
    seq: int
    stamp: float
    place_id: int | None
    frame_id: int | None
    score: float | None
    verified: bool
    candidates: list[LookupCandidate]
    timings_ms: dict[str, float]
    revisit: RevisitMatch | None = None
    new_place: bool = False
    mode: str = "localize"


__all__ = ["Candidate", "FrameOutcome", "Localization", "LookupCandidate", "RevisitMatch"]
