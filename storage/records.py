"""Plain records that cross the storage boundary (no ORM objects leak out of ``storage``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


class StorageError(RuntimeError):
    """A map database problem the caller can act on (bad URL, missing map, invalid argument)."""


class SchemaVersionError(StorageError):
    """The database was made by an incompatible semslam version (or is not a semslam map at all); ``outdated``:
    an older schema revision that a writable open upgrades (a read-only open refuses it)."""

    def __init__(self, message: str, *, outdated: bool = False) -> None:
        super().__init__(message)
        self.outdated = outdated


class StoredStateError(StorageError, ValueError):
    """A stored state (Fuzzy ART network, vocabulary, patch memory) does not match its recorded shape or format;
    the message names the owner, the array and what was expected (instead of a numpy reshape error)."""


class NotFoundError(StorageError, KeyError):
    """A place / frame / edge id that is not in the map."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else "not found"


@dataclass
class FrameRecord:
    """A kept frame. ``id`` is None on the way in and set on the way out.

    ``category_grid``: (rows, cols) int array of Fuzzy ART categories (thesis 4.1.4); stored as int32.
    ``descriptor``: ``SemanticDescriptor.to_dict()`` (JSON). ``vectors``: retrieval vectors by channel name,
    opaque bytes (the revisit layer defines them). ``kind``: ``place`` (started a place), ``revisit`` (matched
    as a revisit) or ``sampled`` (kept by the sampling of the other frames). ``pose``: the robot's (x, y, z, yaw)
    when the frame was taken (m, rad; odometry / map frame), None when the robot sent none.
    """

    robot_id: str
    seq: int
    stamp: float
    place_id: int
    session_id: int | None = None
    kind: str = "sampled"
    category_grid: np.ndarray | None = None
    descriptor: dict[str, Any] | None = None
    vectors: dict[str, bytes] = field(default_factory=dict)
    thumbnail: bytes | None = None
    thumbnail_type: str | None = None
    similarity: float | None = None
    source: str | None = None
    pose: tuple[float, float, float, float] | None = None
    id: int | None = None


@dataclass(frozen=True, slots=True)
class PlaceRecord:
    """A place (graph node)."""

    id: int
    first_seen: float
    last_seen: float
    visit_count: int
    reference_frame_id: int | None
    robots: tuple[str, ...]
    label: str | None
    note: str | None
    created_by: str | None
    rev: int


@dataclass(frozen=True, slots=True)
class EdgeRecord:
    """An edge between two places. One row per unordered pair and kind: repeated additions bump ``count``,
    ``updated_at`` and ``score`` (the latest)."""

    id: int
    src: int
    dst: int
    kind: str
    score: float | None
    robot_id: str | None
    created_at: float
    updated_at: float
    count: int
    note: str | None
    removed: bool
    rev: int


@dataclass(frozen=True, slots=True)
class PatchEntry:
    """Long-term memory: the best-fit patch of one category (thesis 3.1.2)."""

    category: int
    signature: np.ndarray
    pixels: bytes
    pixels_type: str
    source_frame_id: int | None
    source: str | None
    distance: float
    updated_at: float


@dataclass(frozen=True, slots=True)
class RobotState:
    """Where a robot was when its last frame was committed: lets a restarted writer continue."""

    robot_id: str
    first_seen: float
    last_seen: float
    last_place_id: int | None
    last_frame_id: int | None
    last_seq: int | None
    last_session_id: int | None


@dataclass(frozen=True, slots=True)
class SessionRecord:
    id: int
    robot_id: str
    started: float
    ended: float | None


@dataclass(frozen=True, slots=True)
class PlaceWordsRecord:
    """A place's words as stored: ``totals`` (word -> sum of its frames' scores) over ``frames`` described
    frames, and the operator's ``states`` (word -> ``pinned`` / ``hidden``)."""

    place_id: int
    frames: int
    totals: dict[str, float]
    states: dict[str, str]

    def scores(self) -> dict[str, float]:
        """word -> mean frame score (``total / frames``); empty before the first described frame."""
        if self.frames <= 0:
            return {}
        return {w: t / self.frames for w, t in self.totals.items() if t > 0}
