"""The map query API over Zenoh: queryables under ``semslam/v1/map/**`` and ``semslam/v1/loop/lookup``.

Load: each queryable has a ``FifoChannel``; one pump thread per queryable empties it without ever blocking: it
takes an admission slot for the query (``MapQueries.admission``, shared with HTTP) and queues it for the workers
(``workers`` threads for the map keys, ``lookup_workers`` for lookups), or, with no slot free, answers it at once
with ``busy`` (503). So the channel never fills and never blocks the session's network thread (which would stall
every subscriber and queryable of the daemon's session, frames included), and every query gets exactly one
reply: at ``close()`` the queued ones are answered ``unavailable`` (shutting down). Nothing is done inside a
Zenoh callback. Arguments are
selector parameters (``;``-separated: ``semslam/v1/map/places?robot=r1;limit=10``), bodies are JSON (lookup: the
JPEG / PNG / WebP bytes); a mutation's bearer token is the query's attachment (``Bearer <token>``). Replies are JSON
(``application/json``), PNG or GraphML; errors are ``reply_err`` with an ``api.models.ErrorBody`` JSON body.

Keys (see ``ROUTES``)::

    semslam/v1/map/info                              counts, whether mutations / lookups are available
    semslam/v1/map/places                            ?robot ?label ?since ?until ?word ?limit ?offset ?newest_first
    semslam/v1/map/places/<id>                       detail: visits, first/last seen, neighbours, frames
    semslam/v1/map/places/<id>/thumbnail             PNG
    semslam/v1/map/places/<id>/reconstruction        PNG (from patch memory, thesis 5.2)
    semslam/v1/map/places/<id>/label                 mutation, body {"label": ...}
    semslam/v1/map/places/<id>/note                  mutation, body {"note": ...}
    semslam/v1/map/places/<id>/words                 mutation, body {"word": ..., "state": pinned|hidden|auto}
    semslam/v1/map/links/add                         mutation, body {"source", "target", "note"}
    semslam/v1/map/links/<id>/remove                 mutation
    semslam/v1/map/graph                             ?robot ?since ?until ?around ?hops ?kinds ?layout; node-link
    semslam/v1/map/graph/graphml                     same parameters; GraphML
    semslam/v1/map/path                              ?source ?target | ?target_word ?kinds
    semslam/v1/loop/lookup                           body: JPEG/PNG, or ?frame_id; ?k
"""

from __future__ import annotations

import json
import logging
import queue
import re
import threading
from collections.abc import Callable
from typing import Any

import zenoh
from pydantic import BaseModel

from .models import (
    GraphQuery,
    LabelUpdate,
    LinkCreate,
    LookupQuery,
    NoteUpdate,
    PathQuery,
    PlacesQuery,
    WordUpdate,
)
from .query import (
    ApiError,
    BadRequest,
    MapQueries,
    NotFound,
    PayloadTooLarge,
    Unavailable,
    bearer_token,
    check_id,
    parse_body,
    parse_params,
)

log = logging.getLogger(__name__)

MAP_KEY = "semslam/v1/map/**"
LOOKUP_KEY = "semslam/v1/loop/lookup"
PREFIX = "semslam/v1/"

JSON = zenoh.Encoding.APPLICATION_JSON
PNG = zenoh.Encoding.IMAGE_PNG
XML = zenoh.Encoding.APPLICATION_XML

_ID = r"(?P<id>[^/]+)"  # validated by api.query.check_id: the same 400 as the HTTP path parameter

# (pattern after "semslam/v1/", handler name, reply kind)
ROUTES: list[tuple[re.Pattern[str], str]] = [
    (re.compile(r"map/info"), "info"),
    (re.compile(r"map/places"), "places"),
    (re.compile(rf"map/places/{_ID}"), "place"),
    (re.compile(rf"map/places/{_ID}/thumbnail"), "thumbnail"),
    (re.compile(rf"map/places/{_ID}/reconstruction"), "reconstruction"),
    (re.compile(rf"map/places/{_ID}/label"), "label"),
    (re.compile(rf"map/places/{_ID}/note"), "note"),
    (re.compile(rf"map/places/{_ID}/words"), "words"),
    (re.compile(r"map/links/add"), "link_add"),
    (re.compile(rf"map/links/{_ID}/remove"), "link_remove"),
    (re.compile(r"map/graph"), "graph"),
    (re.compile(r"map/graph/graphml"), "graphml"),
    (re.compile(r"map/path"), "path"),
    (re.compile(r"loop/lookup"), "lookup"),
]
MUTATIONS = frozenset({"label", "note", "words", "link_add", "link_remove"})
#: key expressions of the read-only keys and of the mutations (access control rules are built from these)
READ_KEYS = tuple(f"{PREFIX}{k}" for k in (
    "map/info", "map/places", "map/places/*", "map/places/*/thumbnail", "map/places/*/reconstruction", "map/graph",
    "map/graph/graphml", "map/path", "loop/lookup"))
MUTATION_KEYS = tuple(f"{PREFIX}{k}" for k in (
    "map/places/*/label", "map/places/*/note", "map/places/*/words", "map/links/add", "map/links/*/remove"))
KEYS_HELP = ("map/info, map/places, map/places/<id>[/thumbnail|/reconstruction|/label|/note|/words], map/links/add, "
             "map/links/<id>/remove, map/graph[/graphml], map/path, loop/lookup")


class Reply:
    """What a handler returns: payload bytes + encoding."""

    __slots__ = ("payload", "encoding")

    def __init__(self, payload: bytes, encoding: zenoh.Encoding) -> None:
        self.payload, self.encoding = payload, encoding


def _json(model: BaseModel) -> Reply:
    return Reply(model.model_dump_json().encode(), JSON)


class ZenohQueryServer:
    """Serves ``MapQueries`` on a Zenoh session (the caller owns the session and closes it after ``close()``).
    ``workers`` answer the map keys, ``lookup_workers`` (default: the queries' setting, 2) the lookups."""

    def __init__(self, session: zenoh.Session, queries: MapQueries, workers: int = 4, *,
                 lookup_workers: int | None = None, channel_size: int = 256) -> None:
        lookup_workers = int(lookup_workers or getattr(queries, "lookup_workers", 2))
        if workers < 1 or lookup_workers < 1:
            raise ValueError(f"workers and lookup_workers must be >= 1, got {workers}, {lookup_workers}")
        self.session = session
        self.queries = queries
        self.workers = {"query": int(workers), "lookup": lookup_workers}
        self.channel_size = int(channel_size)
        # unbounded queues, bounded by the admission: at most max_pending_* queries are ever in them
        self._work: dict[str, queue.SimpleQueue] = {k: queue.SimpleQueue() for k in self.workers}
        self._queryables: list[Any] = []
        self._pumps: list[threading.Thread] = []
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._closing = False
        self.served = 0
        self.errors = 0
        self.refused: dict[str, int] = {"busy": 0, "unavailable": 0}
        self._started = False

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> ZenohQueryServer:
        if self._started:
            return self
        self._started = True
        self._closing = False
        for key, kind in ((MAP_KEY, "query"), (LOOKUP_KEY, "lookup")):
            qbl = self.session.declare_queryable(key, zenoh.handlers.FifoChannel(self.channel_size))
            self._queryables.append(qbl)
            # recv on the handler (not the queryable) so that undeclare() can close the channel under it
            t = threading.Thread(target=self._pump, args=(qbl.handler, key, kind), name=f"zenoh-api-pump[{key}]",
                                 daemon=True)
            t.start()
            self._pumps.append(t)
        for kind, n in self.workers.items():
            for i in range(n):
                t = threading.Thread(target=self._worker, args=(kind,), name=f"zenoh-api-{kind}-{i}", daemon=True)
                t.start()
                self._threads.append(t)
        log.info("map query API on Zenoh: %s, %s (%d query / %d lookup workers)", MAP_KEY, LOOKUP_KEY,
                 self.workers["query"], self.workers["lookup"])
        return self

    def close(self, timeout: float = 5.0) -> None:
        """Stop taking queries and answer every one still waiting with 503 ``unavailable`` (shutting down); the
        queries in the workers' hands are finished. Then join the threads."""
        if not self._started:
            return
        self._started = False
        self._closing = True
        for qbl in self._queryables:
            try:
                qbl.undeclare()  # closes the channel: the pump answers what is left in it, then ends
            except Exception as exc:  # noqa: BLE001 - session already closed
                log.debug("undeclare: %s", exc)
        self._queryables.clear()
        for t in self._pumps:
            t.join(timeout)
        self._pumps.clear()
        for kind, work in self._work.items():
            while True:
                try:
                    q = work.get_nowait()
                except queue.Empty:
                    break
                if q is not None:
                    self._refuse(q, kind, self._shutting_down(), admitted=True)
            for _ in range(self.workers[kind]):
                work.put(None)
        for t in self._threads:
            t.join(timeout)
        self._threads.clear()

    def __enter__(self) -> ZenohQueryServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @staticmethod
    def _shutting_down() -> Unavailable:
        return Unavailable("the map API is shutting down; retry on another daemon or after the restart")

    def stats(self) -> dict[str, Any]:
        """Counters for the daemon's stats: answered, failed, refused (busy / shutting down), in progress."""
        with self._lock:
            out = {"served": self.served, "errors": self.errors, "refused": dict(self.refused)}
        return out | {"admission": self.queries.admission.snapshot()}

    # ------------------------------------------------------------------ threads
    def _pump(self, handler, key: str, kind: str) -> None:
        """Empty the channel as fast as queries arrive: admit and queue, or refuse at once. Never blocks."""
        while True:
            try:
                q = handler.recv()
            except zenoh.ZError:  # channel closed by undeclare / session close
                return
            except Exception:  # noqa: BLE001
                log.exception("zenoh query channel %s failed", key)
                return
            if self._closing:
                self._refuse(q, kind, self._shutting_down())
            elif self.queries.admission.try_enter(kind):
                self._work[kind].put(q)
            else:
                self._refuse(q, kind, self.queries.admission.busy(kind))

    def _refuse(self, q, kind: str, err: ApiError, *, admitted: bool = False) -> None:
        try:
            with q:
                q.reply_err(err.body().model_dump_json().encode(), encoding=JSON)
        except Exception as exc:  # noqa: BLE001 - the querier or the session is gone
            log.debug("refusing a %s query failed: %r", kind, exc)
        finally:
            if admitted:
                self.queries.admission.leave(kind)
        self.queries.count(err.code)
        with self._lock:
            self.refused[err.code] = self.refused.get(err.code, 0) + 1

    def _worker(self, kind: str) -> None:
        work = self._work[kind]
        while True:
            q = work.get()
            if q is None:
                return
            try:
                with q:
                    self.handle(q)
            except Exception:  # noqa: BLE001 - one bad query never stops the server
                log.exception("zenoh query failed")
            finally:
                self.queries.admission.leave(kind)

    # ------------------------------------------------------------------ one query
    def handle(self, q) -> None:
        key = str(q.key_expr)
        try:
            reply = self.dispatch(key, dict(q.parameters), _bytes(q.payload), _bytes(q.attachment))
        except ApiError as exc:
            self._count(ok=False)
            self.queries.count(exc.code)
            q.reply_err(exc.body().model_dump_json().encode(), encoding=JSON)
            return
        except Exception as exc:  # noqa: BLE001 - a bug: answer 500, keep serving
            log.exception("zenoh query %s failed", key)
            self._count(ok=False)
            self.queries.count("internal_error")
            err = ApiError(f"internal error: {type(exc).__name__}: {exc}")
            q.reply_err(err.body().model_dump_json().encode(), encoding=JSON)
            return
        self._count(ok=True)
        q.reply(key, reply.payload, encoding=reply.encoding)

    def _count(self, ok: bool) -> None:
        with self._lock:
            if ok:
                self.served += 1
            else:
                self.errors += 1

    def dispatch(self, key: str, params: dict[str, str], payload: bytes | None, attachment: bytes | None) -> Reply:
        """Route one query by its key; returns the reply or raises ``ApiError``."""
        if any(c in key for c in "*$"):
            raise BadRequest(f"wildcard key {key!r}: ask for one concrete key ({PREFIX}{KEYS_HELP})")
        if not key.startswith(PREFIX):
            raise NotFound(f"unknown key {key!r}")
        rest = key[len(PREFIX):]
        found = next(((p.fullmatch(rest), n) for p, n in ROUTES if p.fullmatch(rest)), None)
        if found is None:
            raise NotFound(f"unknown key {key!r}; the map API serves {PREFIX}{{{KEYS_HELP}}}")
        m, name = found
        for k, v in params.items():
            if "&" in v or "&" in k:
                raise BadRequest(f"malformed selector parameters {k}={v!r}: separate parameters with ';', not '&'")
        handler: Callable[..., Reply] = getattr(self, f"_h_{name}")
        token = bearer_token(attachment)
        if name in MUTATIONS:  # the token first, as over HTTP: a refused client learns nothing about its input
            self.queries.authorize(token)
        cap = self.queries.max_body_bytes
        if name != "lookup" and payload is not None and len(payload) > cap:
            raise PayloadTooLarge(f"the request body is {len(payload)} bytes; the limit is {cap} bytes")
        pid = None
        if "id" in m.groupdict():
            pid = check_id(m.group("id"), "link_id" if name.startswith("link") else "place_id")
        return handler(pid=pid, params=params, payload=payload, token=token)

    # ------------------------------------------------------------------ handlers
    def _no_params(self, params: dict[str, str]) -> None:
        if params:
            raise BadRequest(f"unknown parameter(s) {', '.join(sorted(params))}: this key takes none")

    def _h_info(self, *, pid, params, payload, token) -> Reply:
        self._no_params(params)
        return _json(self.queries.info())

    def _h_places(self, *, pid, params, payload, token) -> Reply:
        return _json(self.queries.list_places(parse_params(PlacesQuery, params)))

    def _h_place(self, *, pid, params, payload, token) -> Reply:
        self._no_params(params)
        return _json(self.queries.place(pid))

    def _h_thumbnail(self, *, pid, params, payload, token) -> Reply:
        self._no_params(params)
        return Reply(self.queries.thumbnail_png(pid), PNG)

    def _h_reconstruction(self, *, pid, params, payload, token) -> Reply:
        self._no_params(params)
        return Reply(self.queries.reconstruction_png(pid), PNG)

    def _h_label(self, *, pid, params, payload, token) -> Reply:
        self._no_params(params)
        self.queries.authorize(token)
        return _json(self.queries.set_label(pid, parse_body(LabelUpdate, payload), token))

    def _h_note(self, *, pid, params, payload, token) -> Reply:
        self._no_params(params)
        self.queries.authorize(token)
        return _json(self.queries.set_note(pid, parse_body(NoteUpdate, payload), token))

    def _h_words(self, *, pid, params, payload, token) -> Reply:
        self._no_params(params)
        self.queries.authorize(token)
        return _json(self.queries.set_word_state(pid, parse_body(WordUpdate, payload), token))

    def _h_link_add(self, *, pid, params, payload, token) -> Reply:
        self._no_params(params)
        self.queries.authorize(token)
        return _json(self.queries.add_link(parse_body(LinkCreate, payload), token))

    def _h_link_remove(self, *, pid, params, payload, token) -> Reply:
        self._no_params(params)
        return _json(self.queries.remove_link(pid, token))

    def _h_graph(self, *, pid, params, payload, token) -> Reply:
        return _json(self.queries.graph(parse_params(GraphQuery, params)))

    def _h_graphml(self, *, pid, params, payload, token) -> Reply:
        return Reply(self.queries.graphml(parse_params(GraphQuery, params)).encode(), XML)

    def _h_path(self, *, pid, params, payload, token) -> Reply:
        return _json(self.queries.path(parse_params(PathQuery, params)))

    def _h_lookup(self, *, pid, params, payload, token) -> Reply:
        return _json(self.queries.lookup(parse_params(LookupQuery, params), image=payload))


def _bytes(z) -> bytes | None:
    return None if z is None else z.to_bytes()


def error_of(reply) -> dict[str, Any]:
    """The ``ErrorBody`` dict of an error reply (for clients and tests)."""
    return json.loads(reply.err.payload.to_bytes())
