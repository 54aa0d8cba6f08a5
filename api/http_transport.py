"""The map query API over HTTP for operators: FastAPI routes under ``/api/v1``, OpenAPI at ``/docs``, the web
viewer at ``/`` (static files in ``api/static``, no CDN). Every error is an ``api.models.ErrorBody`` JSON body
with the matching status (parameter problems are 400, not FastAPI's 422, and say which parameter was wrong).

Every route is a ``LimitedRoute``: before FastAPI reads and parses a body (it does so before any dependency runs)
the route takes an admission slot (``api.limits``; none free: 503 busy with ``Retry-After``), checks a mutation's
token (401 / 403), and reads the body itself against the route's cap (lookup image or ``api.max_body_bytes``),
refusing a too large ``Content-Length`` before reading anything and a chunked body as soon as it passes the cap.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Annotated, Any

from fastapi import Depends, FastAPI, Query, Request
from fastapi import Path as PathParam
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.routing import APIRoute
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

from .models import (
    API_VERSION,
    MAX_ID,
    ApiInfo,
    ErrorBody,
    GraphQuery,
    LabelUpdate,
    Link,
    LinkCreate,
    LookupQuery,
    LookupResult,
    NodeLinkGraph,
    NoteUpdate,
    PathQuery,
    PathResult,
    PlaceDetail,
    PlaceList,
    PlacesQuery,
    WordUpdate,
)
from .query import (
    ApiError,
    BadRequest,
    Busy,
    MapQueries,
    PayloadTooLarge,
    RequestTimeout,
    accepted_parameters,
    bearer_token,
    validation_message,
)

log = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"
MAX_HEAD = 64 * 1024  # request line + headers
PREFIX = f"/api/{API_VERSION}"
_ERRORS: dict[int | str, dict[str, Any]] = {
    s: {"model": ErrorBody} for s in (400, 401, 403, 404, 408, 413, 415, 503)
}
_PNG = {200: {"content": {"image/png": {}}, "description": "PNG image"}}
_bearer = HTTPBearer(auto_error=False, description="the api token of the configuration (http.api_token)")


def _token(request: Request,
           creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> str | None:
    """Mutations: checked before the body is validated, so a missing token is 401/403 whatever the body."""
    value = creds.credentials if creds is not None else None
    request.app.state.queries.authorize(value)
    return value


Token = Annotated[str | None, Depends(_token)]
PlaceId = Annotated[int, PathParam(ge=1, le=MAX_ID, description="place id")]
LinkId = Annotated[int, PathParam(ge=1, le=MAX_ID, description="operator link (edge) id")]


def limits(*, kind: str = "query", body: str = "json", mutation: bool = False) -> Callable[[Callable], Callable]:
    """Mark an endpoint for ``LimitedRoute``: its admission class (``query`` / ``lookup``), its body cap (``json``:
    ``max_body_bytes``, ``image``: ``max_lookup_image_bytes``) and whether it is a mutation (token first)."""
    def mark(fn: Callable) -> Callable:
        fn.__semslam_limits__ = (kind, body, mutation)
        return fn
    return mark


async def read_capped(request: Request, cap: int, what: str, timeout_s: float = 10.0) -> bytes:
    """The request body, refused with 413 as soon as it is known to pass ``cap`` bytes: from ``Content-Length``
    before reading anything, else while streaming (chunked transfer); 408 when it has not all arrived within
    ``timeout_s`` (a client trickling its body would hold its admission slot)."""
    declared = request.headers.get("content-length")
    if declared is not None:
        if not declared.strip().isdigit():
            raise BadRequest(f"Content-Length {declared[:40]!r} is not a byte count")
        if int(declared) > cap:
            raise PayloadTooLarge(f"{what} is {int(declared)} bytes; the limit is {cap} bytes")
    chunks, n = [], 0
    try:
        async with asyncio.timeout(timeout_s):
            async for chunk in request.stream():
                n += len(chunk)
                if n > cap:
                    raise PayloadTooLarge(f"{what} is over {cap} bytes; the limit is {cap} bytes")
                chunks.append(chunk)
    except TimeoutError:
        raise RequestTimeout(f"{what} did not arrive within {timeout_s:g} s ({n} bytes received)") from None
    return b"".join(chunks)


class LimitedRoute(APIRoute):
    """An ``APIRoute`` whose handler admits, authorises and size-checks the request before FastAPI touches the
    body (FastAPI parses bodies before dependencies run, so a dependency could not do it)."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        inner = super().get_route_handler()
        kind, body, mutation = getattr(self.endpoint, "__semslam_limits__", ("query", "json", False))

        async def handler(request: Request) -> Response:
            queries: MapQueries = request.app.state.queries
            with queries.admission.slot(kind):
                if mutation:
                    queries.authorize(bearer_token(request.headers.get("authorization")))
                if body == "image":
                    cap, what = queries.max_image_bytes, "the lookup image"
                else:
                    cap, what = queries.max_body_bytes, "the request body"
                # FastAPI's body() reads it from here
                request._body = await read_capped(request, cap, what, queries.body_timeout_s)
                return await inner(request)

        return handler


def _j(model: BaseModel, status: int = 200, exclude_none: bool = False) -> Response:
    """The model as JSON (already validated by the query layer: FastAPI's response_model is kept for the
    OpenAPI schema only, not run a second time)."""
    return Response(model.model_dump_json(exclude_none=exclude_none), status_code=status,
                    media_type="application/json")


def _error(status: int, code: str, message: str) -> JSONResponse:
    return JSONResponse(ErrorBody(status=status, error=code, message=message).model_dump(), status_code=status)


_HTTP_CODES = {404: "not_found", 405: "method_not_allowed", 400: "bad_request", 401: "unauthorized",
               403: "forbidden", 413: "payload_too_large", 415: "unsupported_media_type"}


def _query_model(request: Request) -> type[BaseModel] | None:
    """The ``*Query`` model of the route that was asked, if it takes one."""
    dependant = getattr(request.scope.get("route"), "dependant", None)
    for f in getattr(dependant, "query_params", ()):
        ann = getattr(f.field_info, "annotation", None)
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            return ann
    return None


def _refuse_unknown_parameters(request: Request) -> None:
    """An API route refuses query parameters it does not take, as the Zenoh keys do (``unknown parameter(s)``):
    a misspelt parameter on a mutation or a detail route is an error, never silently ignored. Routes with a
    ``*Query`` model are left to the model (``extra="forbid"``)."""
    if not request.query_params or not request.url.path.startswith(PREFIX) or _query_model(request) is not None:
        return
    dependant = getattr(request.scope.get("route"), "dependant", None)
    declared = {f.alias for f in getattr(dependant, "query_params", ())}
    unknown = sorted(set(request.query_params) - declared)
    if unknown:
        takes = f"it takes {', '.join(sorted(declared))}" if declared else "this route takes none"
        raise BadRequest(f"unknown parameter(s) {', '.join(unknown)}: {takes}")


def create_app(queries: MapQueries, settings: Any = None) -> FastAPI:
    """The FastAPI application serving ``queries`` (``settings`` is accepted for symmetry with ``HttpServer``;
    limits and the token are the query layer's)."""
    app = FastAPI(title="semslam map API", version=API_VERSION, docs_url=None, redoc_url=None,
                  description="Places, place graph, paths, loop-closure lookup and operator edits of a semslam map. "
                              "The same queries are served over Zenoh under semslam/v1/map/**.",
                  dependencies=[Depends(_refuse_unknown_parameters)])
    app.state.queries = queries
    app.router.route_class = LimitedRoute

    @app.exception_handler(ApiError)
    async def _api_error(_request: Request, exc: ApiError) -> JSONResponse:
        queries.count(exc.code)
        headers = {"Retry-After": str(max(1, math.ceil(exc.retry_after_s)))} if isinstance(exc, Busy) else None
        return JSONResponse(exc.body().model_dump(), status_code=exc.status, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        queries.count("bad_request")
        message = validation_message(exc)
        model = _query_model(request)
        if model is not None and all(e.get("loc", ("",))[0] == "query" for e in exc.errors()):
            message += accepted_parameters(model)  # the same message as over Zenoh (api.query.parse_params)
        return _error(400, "bad_request", message)

    @app.exception_handler(StarletteHTTPException)
    async def _http(_request: Request, exc: StarletteHTTPException) -> JSONResponse:
        queries.count(_HTTP_CODES.get(exc.status_code, "error"))
        message = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        if exc.status_code == 404 and message == "Not Found":
            message = f"no such route: {_request.method} {_request.url.path} (see /docs)"
        return _error(exc.status_code, _HTTP_CODES.get(exc.status_code, "error"), message)

    @app.exception_handler(Exception)
    async def _internal(_request: Request, exc: Exception) -> JSONResponse:  # pragma: no cover - bugs only
        log.exception("HTTP request failed")
        queries.count("internal_error")
        return _error(500, "internal_error", f"internal error: {type(exc).__name__}: {exc}")

    # ------------------------------------------------------------------ reads
    @app.get(f"{PREFIX}/info", response_model=ApiInfo, tags=["map"])
    def info() -> Response:
        return _j(queries.info())

    @app.get(f"{PREFIX}/places", response_model=PlaceList, responses=_ERRORS, tags=["places"])
    def list_places(q: Annotated[PlacesQuery, Query()]) -> Response:
        return _j(queries.list_places(q))

    @app.get(f"{PREFIX}/places/{{place_id}}", response_model=PlaceDetail, responses=_ERRORS, tags=["places"])
    def place(place_id: PlaceId) -> Response:
        return _j(queries.place(place_id))

    @app.get(f"{PREFIX}/places/{{place_id}}/thumbnail.png", response_class=Response,
             responses={**_ERRORS, **_PNG}, tags=["places"])
    def thumbnail(place_id: PlaceId) -> Response:
        return Response(queries.thumbnail_png(place_id), media_type="image/png",
                        headers={"Cache-Control": "max-age=60"})

    @app.get(f"{PREFIX}/places/{{place_id}}/reconstruction.png", response_class=Response,
             responses={**_ERRORS, **_PNG}, tags=["places"])
    def reconstruction(place_id: PlaceId) -> Response:
        """The reference frame rebuilt from long-term (patch) memory: how the model sees it (thesis 5.2)."""
        return Response(queries.reconstruction_png(place_id), media_type="image/png")

    @app.get(f"{PREFIX}/graph", response_model=NodeLinkGraph, response_model_exclude_none=True,
             responses=_ERRORS, tags=["graph"])
    def graph(q: Annotated[GraphQuery, Query()]) -> Response:
        return _j(queries.graph(q), exclude_none=True)

    @app.get(f"{PREFIX}/graph.json", response_class=Response, responses=_ERRORS, tags=["graph"])
    def graph_download(q: Annotated[GraphQuery, Query()]) -> Response:
        """Node-link JSON as a file download (networkx ``node_link_graph(data, edges="edges")`` reads it)."""
        body = queries.graph(q).model_dump_json(exclude_none=True)
        return Response(body, media_type="application/json",
                        headers={"Content-Disposition": 'attachment; filename="semslam-map.json"'})

    @app.get(f"{PREFIX}/graph.graphml", response_class=Response, responses=_ERRORS, tags=["graph"])
    def graphml(q: Annotated[GraphQuery, Query()]) -> Response:
        """GraphML as a file download (``networkx.read_graphml`` reads it)."""
        return Response(queries.graphml(q), media_type="application/graphml+xml",
                        headers={"Content-Disposition": 'attachment; filename="semslam-map.graphml"'})

    @app.get(f"{PREFIX}/path", response_model=PathResult, responses=_ERRORS, tags=["graph"])
    def path(q: Annotated[PathQuery, Query()]) -> Response:
        return _j(queries.path(q))

    # ------------------------------------------------------------------ lookup
    @app.get(f"{PREFIX}/lookup", response_model=LookupResult, responses=_ERRORS, tags=["lookup"])
    @limits(kind="lookup")
    def lookup_frame(q: Annotated[LookupQuery, Query()]) -> Response:
        """Loop-closure lookup of a stored frame (``frame_id``)."""
        return _j(queries.lookup(q))

    @app.post(f"{PREFIX}/lookup", response_model=LookupResult, responses=_ERRORS, tags=["lookup"],
              openapi_extra={"requestBody": {"required": True, "content": {
                  "image/jpeg": {"schema": {"type": "string", "format": "binary"}},
                  "image/png": {"schema": {"type": "string", "format": "binary"}}}}})
    @limits(kind="lookup", body="image")
    async def lookup_image(request: Request, q: Annotated[LookupQuery, Query()]) -> Response:
        """Loop-closure lookup of an image: the raw JPEG / PNG / WebP bytes as the body. Read-only."""
        return _j(await run_in_threadpool(queries.lookup, q, await request.body()))

    # ------------------------------------------------------------------ mutations
    @app.put(f"{PREFIX}/places/{{place_id}}/label", response_model=PlaceDetail, responses=_ERRORS,
             tags=["operator"])
    @limits(mutation=True)
    def set_label(place_id: PlaceId, update: LabelUpdate, tok: Token) -> Response:
        return _j(queries.set_label(place_id, update, tok))

    @app.put(f"{PREFIX}/places/{{place_id}}/note", response_model=PlaceDetail, responses=_ERRORS,
             tags=["operator"])
    @limits(mutation=True)
    def set_note(place_id: PlaceId, update: NoteUpdate, tok: Token) -> Response:
        return _j(queries.set_note(place_id, update, tok))

    @app.put(f"{PREFIX}/places/{{place_id}}/words", response_model=PlaceDetail, responses=_ERRORS,
             tags=["operator"])
    @limits(mutation=True)
    def set_word(place_id: PlaceId, update: WordUpdate, tok: Token) -> Response:
        """Pin (always listed, matches with score 1), hide (never listed, never matches) or give back to the
        frames (``auto``) one word of a place."""
        return _j(queries.set_word_state(place_id, update, tok))

    @app.post(f"{PREFIX}/links", response_model=Link, status_code=201, responses={
        **_ERRORS, 200: {"model": Link, "description": "the link existed already (idempotent re-post)"}},
        tags=["operator"])
    @limits(mutation=True)
    def add_link(link: LinkCreate, tok: Token) -> Response:
        """Create an operator link (201). Re-posting an existing link is idempotent: 200 with the link unchanged,
        unless the body gives a different note."""
        result = queries.add_link(link, tok)
        return _j(result, status=201 if result.created else 200)

    @app.delete(f"{PREFIX}/links/{{link_id}}", response_model=Link, responses=_ERRORS, tags=["operator"])
    @limits(mutation=True)
    def remove_link(link_id: LinkId, tok: Token) -> Response:
        return _j(queries.remove_link(link_id, tok))

    # ------------------------------------------------------------------ viewer
    from .viewer_routes import ViewerQueries, add_routes  # the viewer's robots, tracks, frame pages, thumbnails

    add_routes(app, ViewerQueries(queries.store), _ERRORS)

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC / "index.html", media_type="text/html")

    @app.get("/docs", include_in_schema=False)
    def docs_page() -> FileResponse:
        """The API reference, rendered from /openapi.json by a local page (FastAPI's Swagger UI loads its
        scripts from a CDN, which operators without internet access cannot reach)."""
        return FileResponse(STATIC / "docs.html", media_type="text/html")

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    return app


class HttpServer:
    """uvicorn serving ``create_app(queries, settings)`` in a background thread. ``settings``: ``HttpSettings``
    or the whole ``Settings`` (``host`` default 127.0.0.1, ``port``; 0 picks a free port, see ``.port``;
    ``tls_certificate`` + ``tls_private_key``: HTTPS, ``tls_client_ca``: client certificates required)."""

    def __init__(self, queries: MapQueries, settings: Any = None) -> None:
        import ssl

        import uvicorn

        section = getattr(settings, "http", settings)
        self.host = str(getattr(section, "host", None) or "127.0.0.1")
        self.port = int(getattr(section, "port", 8080) if section is not None else 8080)
        self.app = create_app(queries, settings)
        cert, key, client_ca = (getattr(section, f, None) for f in ("tls_certificate", "tls_private_key",
                                                                   "tls_client_ca"))
        tls: dict[str, Any] = {}
        if cert:
            tls = {"ssl_certfile": cert, "ssl_keyfile": key}
            if client_ca:
                tls |= {"ssl_ca_certs": client_ca, "ssl_cert_reqs": ssl.CERT_REQUIRED}
        self.scheme = "https" if cert else "http"
        # h11_max_incomplete_event_size: a request head (request line + headers) that has not arrived complete
        # within this many bytes is refused by uvicorn (plain-text 400) before the application sees it
        config = uvicorn.Config(self.app, host=self.host, port=self.port, log_level="warning", access_log=False,
                                lifespan="off", timeout_graceful_shutdown=2, h11_max_incomplete_event_size=MAX_HEAD,
                                **tls)
        self._server = uvicorn.Server(config)
        self._thread: threading.Thread | None = None
        self._failed = "it stopped"

    @property
    def url(self) -> str:
        return f"{self.scheme}://{self.host}:{self.port}"

    def _run(self) -> None:
        try:
            self._server.run()
        except SystemExit as exc:  # uvicorn exits when it cannot bind; start() reports it
            self._failed = f"uvicorn exited with {exc.code}"

    def start(self, timeout: float = 10.0) -> HttpServer:
        if self._thread is not None:
            return self
        self._thread = threading.Thread(target=self._run, name="http-api", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout
        while not self._server.started:
            if not self._thread.is_alive():
                self._thread = None
                raise RuntimeError(f"the HTTP server did not start on {self.host}:{self.port} (port in use?): "
                                   f"{self._failed}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the HTTP server did not start within {timeout} s")
            time.sleep(0.02)
        if self.port == 0:
            self.port = self._server.servers[0].sockets[0].getsockname()[1]
        log.info("map HTTP API and viewer on %s", self.url)
        return self

    def stop(self, timeout: float = 5.0) -> None:
        if self._thread is None:
            return
        self._server.should_exit = True
        self._thread.join(timeout)
        self._thread = None

    def __enter__(self) -> HttpServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
