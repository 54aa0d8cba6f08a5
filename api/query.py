"""The query layer of the map API: one implementation, called by both transports (Zenoh and HTTP).

``MapQueries`` reads the map through ``storage.MapStore`` (and its networkx ``PlaceGraph`` view), asks the mapper
for loop-closure lookups (read-only), returns pydantic models from ``api.models`` and raises ``ApiError``
subclasses (``api.errors``), which the transports turn into an HTTP status or a Zenoh ``reply_err``, both with an
``ErrorBody``. Its ``admission`` (``api.limits``) bounds the queries in progress on both transports together.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from typing import Any

import cv2
import networkx as nx
import numpy as np

from semslam_core.place_words import LISTED_SCORE
from storage import NotFoundError as StoreNotFound
from storage import StorageError
from storage.graph import add_words, word_attributes

from .errors import (
    ApiError,
    BadRequest,
    Busy,
    InvalidImage,
    MutationsDisabled,
    NotFound,
    PayloadTooLarge,
    RequestTimeout,
    Unauthorized,
    Unavailable,
    UnsupportedMediaType,
    accepted_parameters,
    bearer_token,
    check_id,
    parse_body,
    parse_params,
    validation_message,
)
from .image_header import HeaderError, dimensions, sniff
from .layout import layout_with_spacing
from .limits import Admission
from .models import (
    EDGE_KINDS,
    ApiInfo,
    FrameRef,
    GraphQuery,
    LabelUpdate,
    Link,
    LinkCreate,
    LookupCandidate,
    LookupQuery,
    LookupResult,
    Neighbour,
    NodeLinkGraph,
    NoteUpdate,
    PathQuery,
    PathResult,
    PathStep,
    PlaceDetail,
    PlaceList,
    PlacesQuery,
    PlaceSummary,
    Pose,
    WordUpdate,
)
from .place_words import summary_words, word_scores, word_target

__all__ = [  # the error model is api.errors; re-exported here for the transports and older imports
    "ApiError", "BadRequest", "Busy", "InvalidImage", "MutationsDisabled", "NotFound", "PayloadTooLarge",
    "RequestTimeout", "Unauthorized", "Unavailable", "UnsupportedMediaType", "accepted_parameters", "bearer_token",
    "check_id", "parse_body", "parse_params", "validation_message", "MapQueries", "decode_image", "to_png",
]

log = logging.getLogger(__name__)

DEFAULT_MAX_IMAGE_BYTES = 8 * 1024 * 1024
DEFAULT_MAX_BODY_BYTES = 64 * 1024
DEFAULT_MAX_PENDING = {"query": 64, "lookup": 8}
DEFAULT_MAX_IMAGE_PIXELS = 4096 * 4096
DEFAULT_PATH_KINDS = ("traversal", "revisit")
GRAPH_REFRESH_S = 0.5  # other processes' writes show up in graph / path / neighbour answers within this time


# ----------------------------------------------------------------------------------------------- images
def decode_image(data: bytes, *, max_bytes: int, max_pixels: int) -> np.ndarray:
    """JPEG / PNG / WebP bytes -> BGR uint8 image. Refuses empty, oversized, non-image and corrupt input; the
    width x height comes from the header (``api.image_header``, no pixel decoding), so a decompression bomb is a
    413 before the codec allocates anything."""
    n = len(data)
    if n == 0:
        raise BadRequest("the lookup image is empty: send JPEG, PNG or WebP bytes (or use frame_id)")
    if n > max_bytes:
        raise PayloadTooLarge(f"the lookup image is {n} bytes; the limit is {max_bytes} bytes")
    kind = sniff(data)
    if kind is None:
        raise UnsupportedMediaType(f"the lookup image must be JPEG, PNG or WebP; the body starts with "
                                   f"0x{bytes(data[:8]).hex()}")
    try:
        _, w, h = dimensions(data, kind)
    except HeaderError as exc:
        raise InvalidImage(f"the lookup image is not a valid {kind.upper()}: {exc}") from None
    if w * h > max_pixels:
        raise PayloadTooLarge(f"the lookup image is {w}x{h} pixels; the limit is {max_pixels} pixels")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None or img.size == 0:
        raise InvalidImage(f"the lookup image could not be decoded (corrupt or truncated {kind.upper()})")
    if img.shape[0] * img.shape[1] > max_pixels:  # a header the parser and the codec read differently
        raise PayloadTooLarge(f"the lookup image is {img.shape[1]}x{img.shape[0]} pixels; "
                              f"the limit is {max_pixels} pixels")
    return img


def to_png(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", image)
    if not ok:  # pragma: no cover - cv2 encodes any uint8 image
        raise ApiError("could not encode PNG")
    return buf.tobytes()


# ----------------------------------------------------------------------------------------------- settings
def _setting(settings: Any, name: str, default: Any) -> Any:
    """``settings`` may be the whole ``Settings`` (``.api`` then ``.http`` are searched), one section
    (``ApiSettings`` / ``HttpSettings``) or None (duck-typed: the api layer does not import the service layer)."""
    if settings is None:
        return default
    value = None
    for section in (getattr(settings, "api", None), getattr(settings, "http", None), settings):
        if section is not None and getattr(section, name, None) is not None:
            value = getattr(section, name)
            break
    if value is not None and hasattr(value, "get_secret_value"):
        value = value.get_secret_value()
    return default if value is None else value


def _kinds(text: str | None, default: tuple[str, ...] | None) -> tuple[str, ...] | None:
    if text is None or not text.strip():
        return default
    kinds = tuple(k.strip() for k in text.split(",") if k.strip())
    bad = [k for k in kinds if k not in EDGE_KINDS]
    if bad:
        raise BadRequest(f"kinds: unknown edge kind(s) {', '.join(bad)} (known: {', '.join(EDGE_KINDS)})")
    return kinds


def _pose(pose) -> Pose | None:
    return None if pose is None else Pose(x=pose[0], y=pose[1], z=pose[2], yaw=pose[3])


def _summary(p, words=None) -> dict[str, Any]:
    """PlaceSummary fields of a place record and its ``storage.PlaceWordsRecord`` (None: no words yet)."""
    out = {"id": p.id, "robots": list(p.robots), "label": p.label, "note": p.note, "visits": p.visit_count,
           "first_seen": p.first_seen, "last_seen": p.last_seen, "reference_frame_id": p.reference_frame_id}
    return out if words is None else {**out, **summary_words(words)}


# ----------------------------------------------------------------------------------------------- queries
class MapQueries:
    """Every query and mutation of the map API (thread-safe: transports call it from worker threads).

    ``store``: a ``storage.MapStore``; ``mapper``: ``service.mapper.Mapper`` (or anything with its read-only
    ``lookup(image=, frame_id=, k=)``), None: lookups answer 503; ``settings``: ``Settings`` / ``HttpSettings`` /
    ``ApiSettings`` (``api_token``, ``max_lookup_image_bytes``, ``max_lookup_image_pixels``, ``max_body_bytes``,
    ``max_pending_queries``, ``max_pending_lookups``, ``busy_retry_after_s``, ``refusal_log_interval_s``),
    None: defaults, mutations disabled.
    """

    def __init__(self, store, mapper=None, settings=None) -> None:
        self.store = store
        self.mapper = mapper
        self._lookup = getattr(mapper, "lookup", None)  # a frame processor without lookup: lookups answer 503
        self.api_token: str | None = _setting(settings, "api_token", None) or None
        self.max_image_bytes = int(_setting(settings, "max_lookup_image_bytes", DEFAULT_MAX_IMAGE_BYTES))
        self.max_image_pixels = int(_setting(settings, "max_lookup_image_pixels", DEFAULT_MAX_IMAGE_PIXELS))
        self.max_body_bytes = int(_setting(settings, "max_body_bytes", DEFAULT_MAX_BODY_BYTES))
        self.body_timeout_s = float(_setting(settings, "body_timeout_s", 10.0))
        self.lookup_workers = int(_setting(settings, "lookup_workers", 2))
        self.admission = Admission(
            {"query": int(_setting(settings, "max_pending_queries", DEFAULT_MAX_PENDING["query"])),
             "lookup": int(_setting(settings, "max_pending_lookups", DEFAULT_MAX_PENDING["lookup"]))},
            retry_after_s=float(_setting(settings, "busy_retry_after_s", 1.0)),
            log_interval_s=float(_setting(settings, "refusal_log_interval_s", 5.0)))
        self.patch_owner = str(getattr(mapper, "owner", None) or _setting(settings, "patch_owner", "default"))
        self._map_info = getattr(mapper, "map_info", None)  # this daemon's own counts (service.mapper)
        self._lock = threading.Lock()
        self._refreshed = -1e9
        self._layout_cache: tuple[Any, tuple[dict[int, tuple[float, float]], float]] | None = None
        self._patches: tuple[int, Any, tuple[int, ...]] | None = None
        self._art: tuple[int, int, str | None] | None = None
        self.counts: dict[str, int] = {}

    def count(self, what: str) -> None:
        """Count a refused / failed request by error code (both transports; shown in ``info().errors``)."""
        with self._lock:
            self.counts[what] = self.counts.get(what, 0) + 1

    # ------------------------------------------------------------------ helpers
    def _graph(self):
        g = self.store.graph()
        now = time.monotonic()
        if now - self._refreshed > GRAPH_REFRESH_S:
            # other processes' commits (this store's own commits are followed by the view already)
            self._refreshed = now
            if self.store.current_rev() != g.rev:
                g.refresh()
        return g

    def _place(self, place_id: int, name: str = "place_id"):
        place_id = check_id(place_id, name)
        try:
            return self.store.get_place(place_id)
        except StoreNotFound:
            raise NotFound(f"no place {place_id}") from None

    def authorize(self, token: str | None) -> None:
        """Mutations need the configured bearer token; refused when none is configured."""
        if not self.api_token:
            raise MutationsDisabled("mutations are disabled: no api token is configured "
                                    "(set http.api_token or SEMSLAM_HTTP__API_TOKEN)")
        if not token:
            raise Unauthorized("this mutation needs a bearer token (Authorization: Bearer <token>)")
        if not secrets.compare_digest(token.encode(), self.api_token.encode()):
            raise Unauthorized("invalid bearer token")

    # ------------------------------------------------------------------ reads
    def info(self) -> ApiInfo:
        s = self.store.stats()
        art_categories, core_profile = self._art_summary()
        return ApiInfo(places=s["places"], frames=s["frames"], edges=s["edges"], robots=s["robots"],
                       art_categories=art_categories, core_profile=core_profile,
                       mutations_enabled=bool(self.api_token), lookup_available=callable(self._lookup),
                       max_lookup_image_bytes=self.max_image_bytes, max_body_bytes=self.max_body_bytes,
                       errors=dict(sorted(self.counts.items())), pending=self.admission.pending_all(),
                       daemon=self._daemon_info())

    def _daemon_info(self) -> dict | None:
        """This daemon's own counts and catch-up figures beside the map's (None without a mapper)."""
        if not callable(self._map_info):
            return None
        try:
            info = self._map_info()
        except Exception:  # never fail map/info over it
            return None
        return {**info.get("own", {}), "catch_up": info.get("catch_up")}

    def _art_summary(self) -> tuple[int, str | None]:
        """(categories, ``[core] profile``) of the stored Fuzzy ART network of ``patch_owner`` (read once per
        change of the map)."""
        rev = self.store.current_rev()
        with self._lock:
            if self._art is not None and self._art[0] == rev:
                return self._art[1], self._art[2]
        state = self.store.load_art_state(self.patch_owner) or {}
        n, profile = len(state.get("counts", ())), state.get("core_profile")
        with self._lock:
            self._art = (rev, n, profile)
        return n, profile

    def list_places(self, q: PlacesQuery | None = None) -> PlaceList:
        q = q or PlacesQuery()
        if q.since is not None and q.until is not None and q.since > q.until:
            raise BadRequest(f"since ({q.since}) is after until ({q.until})")
        filters = {"robot": q.robot, "label": q.label, "since": q.since, "until": q.until}
        scores: dict[int, float] = {}
        if q.word:
            found, total = self.store.search_places_by_words(q.word, min_score=LISTED_SCORE, **filters,
                                                             limit=q.limit, offset=q.offset)
            scores = dict(found)
            places = self.store.get_places([pid for pid, _s in found])
        else:
            places = self.store.list_places(**filters, limit=q.limit, offset=q.offset, newest_first=q.newest_first)
            total = self.store.count_places(**filters)
        words = self.store.place_words_of([p.id for p in places], min_score=LISTED_SCORE) if places else {}
        return PlaceList(total=total, offset=q.offset, limit=q.limit,
                         places=[PlaceSummary(**_summary(p, words.get(p.id)), score=scores.get(p.id))
                                 for p in places])

    def place(self, place_id: int) -> PlaceDetail:
        p = self._place(place_id)
        g = self._graph()
        try:
            edges = g.edges_of(p.id)
        except StoreNotFound:  # committed after the graph's last refresh
            edges = []
        neighbours = sorted(
            (Neighbour(place_id=e["dst"] if e["src"] == p.id else e["src"], edge_id=e["id"], kind=e["kind"],
                       score=e["score"], count=e["count"], note=e["note"] or None) for e in edges),
            key=lambda n: (n.place_id, n.edge_id))
        frames = self.store.frames_of_place(p.id, newest_first=True)
        recent = [FrameRef(id=f.id, robot_id=f.robot_id, seq=f.seq, stamp=f.stamp, kind=f.kind,
                           similarity=f.similarity, source=f.source, pose=_pose(f.pose)) for f in frames[:10]]
        ref = next((f for f in frames if f.id == p.reference_frame_id), None)
        words = self.store.place_words(p.id)
        return PlaceDetail(**_summary(p, words), pose=_pose(ref.pose if ref is not None else None),
                           neighbours=neighbours, frames=len(frames), recent_frames=recent,
                           has_thumbnail=self._thumbnail_frame(p) is not None, word_frames=words.frames,
                           word_scores=word_scores(words))

    def _subgraph(self, q: GraphQuery) -> nx.MultiGraph:
        kinds = _kinds(q.kinds, None)
        g = self._graph()
        if q.around is not None:
            if q.around not in g:
                self._place(q.around)  # NotFound when it is not in the map at all
            try:
                sub = g.ego(q.around, radius=q.hops, kinds=kinds)
            except StoreNotFound:
                raise NotFound(f"no place {q.around}") from None
            if q.robot is not None or q.since is not None or q.until is not None:
                keep = [n for n, d in sub.nodes(data=True)
                        if (q.robot is None or q.robot in d["robots"])
                        and (q.since is None or d["last_seen"] >= q.since)
                        and (q.until is None or d["first_seen"] <= q.until)]
                sub = sub.subgraph(keep).copy()
            return sub
        if q.robot is None and q.since is None and q.until is None and kinds is None:
            return g.to_networkx()
        return g.subgraph(robot=q.robot, since=q.since, until=q.until, kinds=kinds)

    def graph(self, q: GraphQuery | None = None) -> NodeLinkGraph:
        """Node-link JSON (``networkx.node_link_data``, edges under ``"edges"``) of the map or a subgraph."""
        q = q or GraphQuery()
        sub = self._subgraph(q)
        data = self._node_link(sub)
        spacing = None
        if q.layout:
            pos, spacing = self._layout(sub)
            for n in data["nodes"]:
                n["x"], n["y"] = pos.get(n["id"], (0.5, 0.5))
        data["graph"] = {"api_version": "v1",
                         "filters": q.model_dump(exclude_none=True, exclude_defaults=True, exclude={"layout"}),
                         "places": sub.number_of_nodes(), "edges": sub.number_of_edges()}
        if spacing is not None:  # no two nodes closer than this (the viewer sizes its circles by it)
            data["graph"]["layout"] = {"min_distance": spacing}
        return NodeLinkGraph.model_validate(data)

    def _node_link(self, sub: nx.MultiGraph) -> dict[str, Any]:
        data = nx.node_link_data(sub, edges="edges")
        whole = sub.number_of_nodes() == len(self.store.graph())
        add_words(data["nodes"], word_attributes(self.store, None if whole else list(sub.nodes)))
        return data

    def graphml(self, q: GraphQuery | None = None) -> str:
        q = q or GraphQuery()
        return self.store.graph().graphml(self._subgraph(q))

    def layout(self, sub: nx.MultiGraph) -> dict[int, tuple[float, float]]:
        """Node positions in [0, 1]^2 (``api.layout``: PivotMDS + collision resolution, deterministic: the same
        map gives the same picture); cached for the last graph asked."""
        return self._layout(sub)[0]

    def _layout(self, sub: nx.MultiGraph) -> tuple[dict[int, tuple[float, float]], float]:
        key = (frozenset(sub.nodes), frozenset(sub.edges(keys=True)))
        with self._lock:
            if self._layout_cache is not None and self._layout_cache[0] == key:
                return self._layout_cache[1]
        result = layout_with_spacing(sub)
        with self._lock:
            self._layout_cache = (key, result)
        return result

    def path(self, q: PathQuery) -> PathResult:
        """Fewest-edges path (networkx BFS over the place graph) over traversal and revisit edges by default, to
        ``target`` or to the best-matching place of ``target_word`` (``_word_target``)."""
        kinds = _kinds(q.kinds, DEFAULT_PATH_KINDS)
        self._place(q.source, "source")
        g = self._graph()
        extra: dict[str, Any] = {}
        if q.target_word:
            try:
                target, score = word_target(self.store, g, q.source, q.target_word, kinds)
            except LookupError as exc:
                raise NotFound(str(exc)) from None
            extra = {"target_word": q.target_word, "target_score": score}
        else:
            target = self._place(q.target, "target").id
        try:
            nodes = g.shortest_path(q.source, target, kinds=kinds)
        except StoreNotFound as exc:
            raise NotFound(str(exc)) from None
        if nodes is None:
            return PathResult(source=q.source, target=target, found=False, hops=None, places=[], steps=[],
                              kinds=list(kinds), **extra)
        steps = []
        for u, v in zip(nodes, nodes[1:], strict=False):
            cands = [e for e in g.edges_of(u) if {e["src"], e["dst"]} == {u, v} and e["kind"] in kinds]
            cands.sort(key=lambda e: (kinds.index(e["kind"]), e["id"]))
            steps.append(PathStep(source=u, target=v, edge_id=cands[0]["id"], kind=cands[0]["kind"]))
        return PathResult(source=q.source, target=target, found=True, hops=len(nodes) - 1, places=nodes,
                          steps=steps, kinds=list(kinds), **extra)

    # ------------------------------------------------------------------ images
    def _thumbnail_frame(self, p) -> int | None:
        ids = [p.reference_frame_id] if p.reference_frame_id is not None else []
        for fid in ids:
            try:
                if self.store.get_thumbnail(fid) is not None:
                    return fid
            except StoreNotFound:
                pass
        for f in self.store.frames_of_place(p.id, newest_first=False, thumbnail=True):
            if f.thumbnail:
                return f.id
        return None

    def thumbnail_png(self, place_id: int) -> bytes:
        """The place's reference frame thumbnail (or its oldest kept frame's) as PNG."""
        p = self._place(place_id)
        fid = self._thumbnail_frame(p)
        if fid is None:
            raise NotFound(f"place {p.id} has no stored thumbnail")
        data, media = self.store.get_thumbnail(fid)
        if media == "image/png":
            return data
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ApiError(f"the stored thumbnail of frame {fid} ({media}) could not be decoded")
        return to_png(img)

    def _patch_memory(self):
        """The long-term memory as a ``semslam_core.patch_memory.PatchMemory`` (decoded once per change)."""
        from semslam_core.patch_memory import PatchMemory, PatchRecord

        rev = self.store.current_rev()
        with self._lock:
            if self._patches is not None and self._patches[0] == rev:
                return self._patches[1], self._patches[2]
        entries = self.store.load_patch_memory(owner=self.patch_owner)
        mem = PatchMemory()
        shapes: dict[tuple[int, ...], int] = {}
        for e in entries.values():
            px = cv2.imdecode(np.frombuffer(e.pixels, np.uint8), cv2.IMREAD_UNCHANGED)
            if px is None:
                log.warning("patch of category %d: stored pixels (%s) do not decode", e.category, e.pixels_type)
                continue
            mem.put(PatchRecord(e.category, e.signature, px, e.distance, e.source_frame_id))
            shapes[px.shape] = shapes.get(px.shape, 0) + 1
        shape = max(shapes, key=shapes.get) if shapes else ()
        with self._lock:
            self._patches = (rev, mem, shape)
        return mem, shape

    def reconstruction_png(self, place_id: int) -> bytes:
        """The place's reference frame "as the model sees it" (thesis 5.2): each patch of its category grid
        replaced by its category's best-fit patch from long-term memory, as PNG."""
        p = self._place(place_id)
        if p.reference_frame_id is None:
            raise NotFound(f"place {p.id} has no reference frame")
        try:
            frame = self.store.get_frame(p.reference_frame_id, vectors=False, thumbnail=False)
        except StoreNotFound:
            raise NotFound(f"the reference frame {p.reference_frame_id} of place {p.id} is not stored") from None
        if frame.category_grid is None:
            raise NotFound(f"the reference frame {frame.id} of place {p.id} has no category grid")
        mem, shape = self._patch_memory()
        if len(mem) == 0:
            raise NotFound("the long-term (patch) memory is empty")
        return to_png(mem.reconstruct(frame.category_grid, shape))

    # ------------------------------------------------------------------ lookup
    def lookup(self, q: LookupQuery | None = None, image: bytes | None = None) -> LookupResult:
        """Loop-closure lookup of an image (JPEG / PNG bytes) or a stored frame: up to ``k`` candidate places,
        best first, each with its best-matching keyframe. Read-only (``Mapper.lookup``)."""
        q = q or LookupQuery()
        t0 = time.perf_counter()
        has_image = image is not None and len(image) > 0
        if has_image and q.frame_id is not None:
            raise BadRequest("give either an image body or frame_id, not both")
        if not has_image and q.frame_id is None:
            raise BadRequest("a lookup needs an image body (JPEG, PNG or WebP) or a frame_id parameter")
        if has_image:
            img = decode_image(image, max_bytes=self.max_image_bytes, max_pixels=self.max_image_pixels)
            query = {"width": int(img.shape[1]), "height": int(img.shape[0]), "bytes": len(image)}
        else:
            img = None
            if not callable(self._lookup):  # (the mapper reads the frame itself and raises NotFoundError)
                try:
                    self.store.get_frame(q.frame_id, vectors=False, thumbnail=False)
                except StoreNotFound:
                    raise NotFound(f"no frame {q.frame_id}") from None
            query = {"frame_id": q.frame_id}
        if not callable(self._lookup):
            raise Unavailable("loop-closure lookup needs the mapper: it is served by the daemon (semslam serve)")
        try:
            # the mapper ranks keyframes; ask for more and keep each place's best one
            found = self._lookup(image=img, frame_id=q.frame_id, k=min(3 * q.k, 300))
        except (KeyError, StoreNotFound) as exc:
            raise NotFound(str(exc.args[0]) if exc.args else "not found") from None
        except ValueError as exc:
            raise BadRequest(str(exc)) from None
        best: dict[int, Any] = {}
        for c in sorted(found, key=lambda c: -float(c.score)):
            if c.place_id not in best and c.place_id >= 0:
                best[c.place_id] = c
        found = list(best.values())[: q.k]
        labels: dict[int, str | None] = {}
        g = self._graph()
        for c in found:  # labels from the in-memory graph view (no database round trip per candidate)
            try:
                labels[c.place_id] = g.place(c.place_id).get("label")
            except StoreNotFound:
                labels[c.place_id] = None
        cands = [LookupCandidate(place_id=c.place_id, frame_id=c.frame_id, score=float(c.score),
                                 verified=bool(c.verified), label=labels[c.place_id],
                                 margin=None if getattr(c, "margin", None) is None else float(c.margin))
                 for c in found]
        return LookupResult(query=query, candidates=cands, elapsed_ms=(time.perf_counter() - t0) * 1000.0)

    # ------------------------------------------------------------------ mutations
    def set_label(self, place_id: int, update: LabelUpdate, token: str | None) -> PlaceDetail:
        self.authorize(token)
        self._place(place_id)
        self.store.set_label(int(place_id), update.label or None)
        return self.place(place_id)

    def set_word_state(self, place_id: int, update: WordUpdate, token: str | None) -> PlaceDetail:
        """An operator pins or hides a word of a place (``auto``: from the frames again)."""
        self.authorize(token)
        self._place(place_id)
        self.store.set_word_state(int(place_id), update.word, None if update.state == "auto" else update.state)
        return self.place(place_id)

    def set_note(self, place_id: int, update: NoteUpdate, token: str | None) -> PlaceDetail:
        self.authorize(token)
        self._place(place_id)
        self.store.set_note(int(place_id), update.note or None)
        return self.place(place_id)

    def add_link(self, link: LinkCreate, token: str | None) -> Link:
        """An operator link between two places (edge kind ``operator``). Idempotent: posting a link that exists
        returns it unchanged (``created`` false) unless the body gives a different ``note`` ("" clears it);
        posting a removed one restores it with the body's note (``created`` true)."""
        self.authorize(token)
        self._place(link.source, "source")
        self._place(link.target, "target")
        existing = self._operator_link(link.source, link.target)
        note_given = "note" in link.model_fields_set and link.note is not None
        if existing is not None and not existing.removed:
            if not note_given or (link.note or None) == (existing.note or None):
                return self._link(existing.id, created=False)
            note: str | None = link.note  # "" clears (stored as "", read back as None)
        else:
            note = link.note if note_given else ("" if existing is not None else None)
        try:
            eid = self.store.add_operator_edge(link.source, link.target, note=note)
        except StorageError as exc:
            raise BadRequest(str(exc)) from None
        return self._link(eid, created=existing is None or existing.removed)

    def _operator_link(self, a: int, b: int):
        """The operator edge between places a and b (either direction), removed ones included, or None."""
        for e in self.store.list_edges(place_id=a, kind="operator", include_removed=True):
            if {e.src, e.dst} == {a, b}:
                return e
        return None

    def remove_link(self, link_id: int, token: str | None) -> Link:
        """Remove an operator link (traversal and revisit edges are the robot's record and stay)."""
        self.authorize(token)
        link_id = check_id(link_id, "link_id")
        e = self._edge(link_id)
        if e.kind != "operator":
            raise BadRequest(f"edge {link_id} is a {e.kind} edge; only operator links can be removed")
        if e.removed:
            raise NotFound(f"operator link {link_id} was already removed")
        self.store.remove_edge(int(link_id))
        return self._link(link_id)

    def _edge(self, edge_id: int):
        try:
            return self.store.get_edge(int(edge_id))
        except StoreNotFound:
            raise NotFound(f"no link {edge_id}") from None

    def _link(self, edge_id: int, created: bool | None = None) -> Link:
        e = self._edge(edge_id)
        return Link(id=e.id, source=e.src, target=e.dst, kind=e.kind, note=e.note or None, removed=e.removed,
                    created=created)
