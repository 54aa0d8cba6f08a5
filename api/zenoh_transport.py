"""The map query API over Zenoh: queryables under ``semslam/v1/map/**`` and ``semslam/v1/loop/lookup``.

Each queryable has a bounded ``FifoChannel``; one pump thread per queryable moves queries from its channel to a
shared bounded work queue served by ``workers`` threads (never work inside a Zenoh callback). Arguments are
selector parameters (``;``-separated: ``semslam/v1/map/places?robot=r1;limit=10``), bodies are JSON (lookup: the
JPEG / PNG bytes); a mutation's bearer token is the query's attachment (``Bearer <token>``). Replies are JSON
(``application/json``), PNG or GraphML; errors are ``reply_err`` with an ``api.models.ErrorBody`` JSON body.

Keys (see ``ROUTES``)::

    semslam/v1/map/info                              counts, whether mutations / lookups are available
    semslam/v1/map/places                            ?robot ?label ?since ?until ?limit ?offset ?newest_first
    semslam/v1/map/places/<id>                       detail: visits, first/last seen, neighbours, frames
    semslam/v1/map/places/<id>/thumbnail             PNG
    semslam/v1/map/places/<id>/reconstruction        PNG (from patch memory, thesis 5.2)
    semslam/v1/map/places/<id>/label                 mutation, body {"label": ...}
    semslam/v1/map/places/<id>/note                  mutation, body {"note": ...}
    semslam/v1/map/links/add                         mutation, body {"source", "target", "note"}
    semslam/v1/map/links/<id>/remove                 mutation
    semslam/v1/map/graph                             ?robot ?since ?until ?around ?hops ?kinds ?layout; node-link
    semslam/v1/map/graph/graphml                     same parameters; GraphML
    semslam/v1/map/path                              ?source ?target ?kinds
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

from .models import GraphQuery, LabelUpdate, LinkCreate, LookupQuery, NoteUpdate, PathQuery, PlacesQuery
from .query import ApiError, BadRequest, MapQueries, NotFound, bearer_token, check_id, parse_body, parse_params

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
    (re.compile(r"map/links/add"), "link_add"),
    (re.compile(rf"map/links/{_ID}/remove"), "link_remove"),
    (re.compile(r"map/graph"), "graph"),
    (re.compile(r"map/graph/graphml"), "graphml"),
    (re.compile(r"map/path"), "path"),
    (re.compile(r"loop/lookup"), "lookup"),
]
MUTATIONS = frozenset({"label", "note", "link_add", "link_remove"})
KEYS_HELP = ("map/info, map/places, map/places/<id>[/thumbnail|/reconstruction|/label|/note], map/links/add, "
             "map/links/<id>/remove, map/graph[/graphml], map/path, loop/lookup")


class Reply:
    """What a handler returns: payload bytes + encoding."""

    __slots__ = ("payload", "encoding")

    def __init__(self, payload: bytes, encoding: zenoh.Encoding) -> None:
        self.payload, self.encoding = payload, encoding


def _json(model: BaseModel) -> Reply:
    return Reply(model.model_dump_json().encode(), JSON)


class ZenohQueryServer:
    """Serves ``MapQueries`` on a Zenoh session (the caller owns the session and closes it after ``close()``)."""

    def __init__(self, session: zenoh.Session, queries: MapQueries, workers: int = 4, *,
                 channel_size: int = 64) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.session = session
        self.queries = queries
        self.workers = int(workers)
        self.channel_size = int(channel_size)
        self._work: queue.Queue = queue.Queue(maxsize=max(8, 4 * self.workers))
        self._queryables: list[Any] = []
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self.served = 0
        self.errors = 0
        self._started = False

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> ZenohQueryServer:
        if self._started:
            return self
        self._started = True
        for key in (MAP_KEY, LOOKUP_KEY):
            qbl = self.session.declare_queryable(key, zenoh.handlers.FifoChannel(self.channel_size))
            self._queryables.append(qbl)
            # recv on the handler (not the queryable) so that undeclare() can close the channel under it
            t = threading.Thread(target=self._pump, args=(qbl.handler, key), name=f"zenoh-api-pump[{key}]",
                                 daemon=True)
            t.start()
            self._threads.append(t)
        for i in range(self.workers):
            t = threading.Thread(target=self._worker, name=f"zenoh-api-worker-{i}", daemon=True)
            t.start()
            self._threads.append(t)
        log.info("map query API on Zenoh: %s, %s (%d workers)", MAP_KEY, LOOKUP_KEY, self.workers)
        return self

    def close(self, timeout: float = 5.0) -> None:
        """Undeclare the queryables (closing their channels), let the workers finish, join the threads."""
        if not self._started:
            return
        self._started = False
        for qbl in self._queryables:
            try:
                qbl.undeclare()
            except Exception as exc:  # noqa: BLE001 - session already closed
                log.debug("undeclare: %s", exc)
        self._queryables.clear()
        for _ in range(self.workers):
            self._work.put(None)
        for t in self._threads:
            t.join(timeout)
        self._threads.clear()

    def __enter__(self) -> ZenohQueryServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ threads
    def _pump(self, handler, key: str) -> None:
        while True:
            try:
                q = handler.recv()
            except zenoh.ZError:  # channel closed by undeclare / session close
                return
            except Exception:  # noqa: BLE001
                log.exception("zenoh query channel %s failed", key)
                return
            self._work.put(q)  # bounded: back-pressure into the FifoChannel

    def _worker(self) -> None:
        while True:
            q = self._work.get()
            if q is None:
                return
            try:
                with q:
                    self.handle(q)
            except Exception:  # noqa: BLE001 - one bad query never stops the server
                log.exception("zenoh query failed")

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
