"""Wire models of the map query API, version 1 (pydantic v2). The same models go over Zenoh and HTTP.

Output models describe what a query returns; ``*Query`` models are the accepted parameters (selector parameters
over Zenoh, query string over HTTP); ``*Update`` / ``LinkCreate`` are mutation bodies. All input models forbid
unknown fields, so a misspelt parameter is an error instead of being silently ignored.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from semslam_core.place_words import BRIGHTNESS, COLOURS, REGIONS, TEXTURES, normalise_word

API_VERSION = "v1"

EdgeKind = Literal["traversal", "revisit", "operator"]
EDGE_KINDS: tuple[str, ...] = ("traversal", "revisit", "operator")

# ----------------------------------------------------------------------------------------------- input ranges
#: Largest id / offset accepted (2^53): exact as a JSON number in every client (JavaScript doubles) and inside the
#: databases' 64-bit integer columns, so an out-of-range value is a 400 naming the parameter, never an overflow.
MAX_ID = 2**53
#: Longest robot id / label / kinds filter in a query (robot ids are at most 64 characters, labels 200).
MAX_FILTER_CHARS = 200

Id = Annotated[int, Field(ge=1, le=MAX_ID)]
Offset = Annotated[int, Field(ge=0, le=MAX_ID)]
#: unix time in seconds: finite only (NaN / inf are refused)
UnixTime = Annotated[float, Field(allow_inf_nan=False)]
Filter = Annotated[str, Field(max_length=MAX_FILTER_CHARS)]
#: most words in one word search / path target (they must all match)
MAX_QUERY_WORDS = 8
WordState = Literal["auto", "pinned", "hidden"]
WORDS_HELP = (f"a colour ({', '.join(COLOURS)}), texture ({', '.join(TEXTURES)}) or {' / '.join(BRIGHTNESS)}, "
              f"optionally with a region ({', '.join(REGIONS)}): 'red', 'grey floor', 'striped walls'")


def _word_list(value: Any) -> Any:
    """``word`` / ``target_word`` parameters: comma-separated (and, over HTTP, repeated) words, normalised onto the
    vocabulary (``semslam_core.place_words.normalise_word``: case, spacing, 'gray' -> 'grey')."""
    if value is None:
        return None
    items = [value] if isinstance(value, str) else list(value)
    words = []
    for item in items:
        if not isinstance(item, str):
            raise ValueError(f"words are strings, got {type(item).__name__}")
        words += [w for w in (part.strip() for part in item.split(",")) if w]
    if not words:
        raise ValueError(f"give at least one word: {WORDS_HELP}")
    if len(words) > MAX_QUERY_WORDS:
        raise ValueError(f"at most {MAX_QUERY_WORDS} words, got {len(words)}")
    return list(dict.fromkeys(normalise_word(w) for w in words))


class _In(BaseModel):
    """Every input model: unknown fields refused, strings stripped, no NUL characters (PostgreSQL text cannot
    hold them), numbers in the ranges above."""

    model_config = ConfigDict(extra="forbid", str_strip_whitespace=True)

    @field_validator("*", mode="after")
    @classmethod
    def _no_nul(cls, value: Any) -> Any:
        if isinstance(value, str) and "\x00" in value:
            raise ValueError("must not contain NUL characters")
        return value


class _Out(BaseModel):
    model_config = ConfigDict(extra="forbid")


# ----------------------------------------------------------------------------------------------- errors
class ErrorBody(_Out):
    """Every error, on both transports: HTTP status + this body; Zenoh ``reply_err`` with this body."""

    api_version: str = API_VERSION
    status: int = Field(description="HTTP status code of the error (also given over Zenoh)")
    error: str = Field(description="machine-readable code, e.g. not_found, bad_request, unauthorized")
    message: str = Field(description="what was wrong, for a human")


# ----------------------------------------------------------------------------------------------- places
class PlaceSummary(_Out):
    id: int
    robots: list[str] = Field(description="robots that have been in this place")
    label: str | None = None
    note: str | None = None
    visits: int = Field(description="how many times a robot entered the place (1 + revisits)")
    first_seen: float = Field(description="unix time (s) of the first frame in this place")
    last_seen: float = Field(description="unix time (s) of the last frame in this place")
    reference_frame_id: int | None = Field(None, description="the place's reference frame (thesis 4.1.1)")
    words: list[str] = Field(default_factory=list, description="the place's words, best first (operator-pinned "
                             "first, hidden ones left out); see the place's word_scores")
    description: str | None = Field(None, description="layout phrase from the words, e.g. 'red above, grey floor'; "
                                    "the operator label, when set, names the place")
    score: float | None = Field(None, description="word searches only: how well the place matches the words "
                                "(the lowest of their scores; 1 for a pinned word or one in the label)")


class PlaceWord(_Out):
    """One word of a place (``semslam_core.place_words``)."""

    word: str
    score: float = Field(description="mean over the place's described frames of the word's frame score, in [0, 1]")
    kind: Literal["colour", "texture", "brightness"]
    region: Literal["ceiling", "walls", "floor"] | None = Field(None, description="None: the whole frame")
    state: WordState = Field(description="auto (from the frames), pinned or hidden (by an operator)")


class PlaceList(_Out):
    api_version: str = API_VERSION
    total: int = Field(description="places matching the filters (before limit/offset)")
    offset: int
    limit: int
    places: list[PlaceSummary]


class Neighbour(_Out):
    place_id: int
    edge_id: int
    kind: EdgeKind
    score: float | None = None
    count: int = 1
    note: str | None = None


class Pose(_Out):
    """The robot's pose when a frame was taken (its odometry / map frame), as the robot sent it."""

    x: float = Field(description="m")
    y: float = Field(description="m")
    z: float = Field(description="m")
    yaw: float = Field(description="rad")


class FrameRef(_Out):
    id: int
    robot_id: str
    seq: int
    stamp: float
    kind: str
    similarity: float | None = None
    source: str | None = None
    pose: Pose | None = None


class PlaceDetail(PlaceSummary):
    api_version: str = API_VERSION
    pose: Pose | None = Field(None, description="the pose of the place's reference frame, when the robot sent one")
    neighbours: list[Neighbour]
    frames: int = Field(description="stored frames of the place")
    recent_frames: list[FrameRef] = Field(description="newest stored frames, at most 10")
    has_thumbnail: bool
    word_frames: int = Field(0, description="frames the place's words were computed from")
    word_scores: list[PlaceWord] = Field(default_factory=list, description="the listed words with their scores, "
                                         "then the hidden ones")


# ----------------------------------------------------------------------------------------------- graph
class GraphNode(BaseModel):
    """A node of node-link JSON (``networkx.node_link_data``); ``x`` / ``y`` in [0, 1] when a layout was asked."""

    model_config = ConfigDict(extra="allow")
    id: int
    label: str | None = None
    visit_count: int = 1
    reference_frame_id: int | None = None
    robots: list[str] = Field(default_factory=list)
    first_seen: float | None = None
    last_seen: float | None = None
    words: list[str] | None = Field(None, description="the place's words, best first")
    description: str | None = None
    x: float | None = None
    y: float | None = None


class GraphLink(BaseModel):
    model_config = ConfigDict(extra="allow")
    source: int
    target: int
    key: int = Field(description="the edge id (also in `id`)")
    kind: EdgeKind
    score: float | None = None
    count: int = 1


class NodeLinkGraph(_Out):
    """``networkx.node_link_data(g, edges="edges")`` of the place graph (``nx.node_link_graph(d, edges="edges")``
    reads it back); ``graph`` holds the api version, the filters used and the counts."""

    directed: bool = False
    multigraph: bool = True
    graph: dict[str, Any]
    nodes: list[GraphNode]
    edges: list[GraphLink]


class PathStep(_Out):
    source: int
    target: int
    edge_id: int
    kind: EdgeKind


class PathResult(_Out):
    api_version: str = API_VERSION
    source: int
    target: int = Field(description="the target place (with target_word: the best-matching place reachable from "
                        "the source, else the best match overall and found false)")
    target_word: list[str] | None = Field(None, description="the words the target was chosen by")
    target_score: float | None = Field(None, description="with target_word: the target's match score")
    found: bool
    hops: int | None = Field(None, description="edges on the path; None when the places are not joined")
    places: list[int]
    steps: list[PathStep]
    kinds: list[EdgeKind]


# ----------------------------------------------------------------------------------------------- lookup
class LookupCandidate(_Out):
    place_id: int
    frame_id: int
    score: float
    verified: bool = Field(description="whether geometric / semantic verification of the match passed")
    label: str | None = None
    margin: float | None = Field(None, description="score minus the best score of a keyframe elsewhere on the map "
                                 "(more than revisit.lookup_margin_ranks keyframes away on the route): how distinct "
                                 "the match is; accept lookups by it (docs/revisits.md)")


class LookupResult(_Out):
    api_version: str = API_VERSION
    query: dict[str, Any] = Field(description='what was looked up: {"frame_id": ...} or {"width", "height", "bytes"}')
    candidates: list[LookupCandidate] = Field(description="best first, one per place (its best keyframe)")
    elapsed_ms: float


# ----------------------------------------------------------------------------------------------- mutations
class LabelUpdate(_In):
    label: str | None = Field(description="new label; null or empty clears it", max_length=200)


class NoteUpdate(_In):
    note: str | None = Field(description="new note; null or empty clears it", max_length=4000)


class LinkCreate(_In):
    """An operator link. Posting a link that exists already is idempotent: the link is returned unchanged (HTTP
    200 instead of 201, ``created: false``) unless the body gives a different ``note`` ("" clears it)."""

    source: Id
    target: Id
    note: str | None = Field(None, max_length=4000, description="omitted or null on a re-post: keep the note")

    @model_validator(mode="after")
    def _distinct(self) -> LinkCreate:
        if self.source == self.target:
            raise ValueError("source and target must be different places")
        return self


class WordUpdate(_In):
    """An operator's decision on one word of a place: ``pinned`` (always listed, matches with score 1),
    ``hidden`` (never listed, never matches) or ``auto`` (from the frames again)."""

    word: str = Field(max_length=64, description=WORDS_HELP)
    state: WordState

    @field_validator("word", mode="after")
    @classmethod
    def _known(cls, value: str) -> str:
        return normalise_word(value)


class Link(_Out):
    api_version: str = API_VERSION
    id: int
    source: int
    target: int
    kind: EdgeKind
    note: str | None = None
    removed: bool = False
    created: bool | None = Field(None, description="links/add only: true when this request created (or restored) "
                                 "the link, false when it existed already")


class ApiInfo(_Out):
    api_version: str = API_VERSION
    places: int
    frames: int
    edges: int
    robots: int
    art_categories: int = Field(0, description="Fuzzy ART categories of the map's short-term memory (thesis 4.1.4)")
    core_profile: str | None = Field(None, description="[core] profile the categories were learned with "
                                     "(service / thesis; null: none recorded)")
    mutations_enabled: bool = Field(description="whether an api token is configured")
    lookup_available: bool
    max_lookup_image_bytes: int
    max_body_bytes: int = Field(description="largest request body of the other keys / routes (mutations)")
    errors: dict[str, int] = Field(default_factory=dict,
                                   description="refused / failed requests since start, by error code "
                                   "(busy: refused because too many were in progress)")
    pending: dict[str, int] = Field(default_factory=dict,
                                    description="queries in progress or waiting now, by class (query, lookup)")
    daemon: dict[str, Any] | None = Field(None, description="this daemon's own counts (owner, places, keyframes, "
                                          "revisits, frames, vocabulary, indexed) and its catch-up on other "
                                          "daemons' writes (places / frames / edges / robots above: the map's)")


# ----------------------------------------------------------------------------------------------- parameters
class PlacesQuery(_In):
    robot: Filter | None = Field(None, description="only places this robot has been in")
    label: Filter | None = Field(None, description="only places with exactly this label")
    since: UnixTime | None = Field(None, description="seen at or after this unix time (s)")
    until: UnixTime | None = Field(None, description="seen at or before this unix time (s)")
    word: list[Filter] | None = Field(None, description="only places with all these words (comma-separated or "
                                      "repeated), ranked by score: " + WORDS_HELP)
    limit: int = Field(100, ge=1, le=10000)
    offset: Offset = 0
    newest_first: bool = Field(False, description="order by last_seen, newest first (default: by id; with word: "
                               "by score)")

    @field_validator("word", mode="before")
    @classmethod
    def _words(cls, value: Any) -> Any:
        return _word_list(value)

    @model_validator(mode="after")
    def _order(self) -> PlacesQuery:
        if self.word and self.newest_first:
            raise ValueError("newest_first and word exclude each other: a word search is ranked by score")
        return self


class GraphQuery(_In):
    robot: Filter | None = Field(None, description="only places this robot has been in")
    since: UnixTime | None = None
    until: UnixTime | None = None
    around: Id | None = Field(None, description="only places within `hops` edges of this place")
    hops: int = Field(2, ge=0, le=100, description="radius for `around`")
    kinds: Filter | None = Field(None, description="comma-separated edge kinds to keep (default: all)")
    layout: bool = Field(False, description="add x/y in [0, 1] to each node (networkx layout, server side)")


class PathQuery(_In):
    source: Id
    target: Id | None = Field(None, description="the target place (or give target_word)")
    target_word: list[Filter] | None = Field(None, description="instead of target: the best-matching place with "
                                             "all these words that the source can reach (" + WORDS_HELP + ")")
    kinds: Filter | None = Field(None, description="comma-separated edge kinds to walk (default: traversal,revisit)")

    @field_validator("target_word", mode="before")
    @classmethod
    def _words(cls, value: Any) -> Any:
        return _word_list(value)

    @model_validator(mode="after")
    def _one_target(self) -> PathQuery:
        if (self.target is None) == (self.target_word is None):
            raise ValueError("give exactly one of target (a place id) and target_word")
        return self


class LookupQuery(_In):
    frame_id: Id | None = Field(None, description="a stored frame to look up instead of an image body")
    k: int = Field(5, ge=1, le=100, description="how many candidate places")


class ExportQuery(_In):
    format: Literal["graphml", "node-link"] = "node-link"
