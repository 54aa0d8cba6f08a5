"""The place graph database: places, frames, edges, short-term (Fuzzy ART) and long-term (patch) memory.

SQLAlchemy 2.x; SQLite by default, PostgreSQL by URL, one interface for both (see docs/contracts.md, "storage").
Imports only numpy, SQLAlchemy, networkx (never the api / service / network layers).
"""

from .graph import PlaceGraph
from .records import (
    EdgeRecord,
    FrameRecord,
    NotFoundError,
    PatchEntry,
    PlaceRecord,
    PlaceWordsRecord,
    RobotState,
    SchemaVersionError,
    SessionRecord,
    StorageError,
    StoredStateError,
)
from .schema import EDGE_KINDS, FRAME_KINDS, SCHEMA_VERSION, WORD_STATES
from .store import MapStore, open_map_store, open_map_store_from
from .writer import Writer

__all__ = [
    "EDGE_KINDS",
    "FRAME_KINDS",
    "SCHEMA_VERSION",
    "WORD_STATES",
    "EdgeRecord",
    "FrameRecord",
    "MapStore",
    "NotFoundError",
    "PatchEntry",
    "PlaceGraph",
    "PlaceRecord",
    "PlaceWordsRecord",
    "RobotState",
    "SchemaVersionError",
    "SessionRecord",
    "StorageError",
    "StoredStateError",
    "Writer",
    "open_map_store",
    "open_map_store_from",
]
