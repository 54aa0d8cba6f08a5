"""The error model of the map API and the validation of transport input, shared by both transports.

Every refusal is an ``ApiError`` subclass with an HTTP status and a machine-readable code; ``body()`` is the
``ErrorBody`` that goes on the wire (HTTP body, Zenoh ``reply_err`` payload), so the same error is the same status
and body on HTTP and Zenoh. Parameters and bodies are validated by the ``api.models`` input models; the messages
name the parameter and quote at most a short piece of the offending input.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, TypeVar

from pydantic import BaseModel, TypeAdapter, ValidationError

from .models import MAX_ID, ErrorBody, Id

M = TypeVar("M", bound=BaseModel)


class ApiError(Exception):
    """An error with an HTTP status and a machine-readable code; ``body()`` is what goes on the wire."""

    status = 500
    code = "internal_error"

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def body(self) -> ErrorBody:
        return ErrorBody(status=self.status, error=self.code, message=self.message)


class BadRequest(ApiError):  # noqa: N818 - HTTP status names
    status, code = 400, "bad_request"


class InvalidImage(BadRequest):
    code = "invalid_image"


class Unauthorized(ApiError):  # noqa: N818 - HTTP status names
    status, code = 401, "unauthorized"


class MutationsDisabled(ApiError):  # noqa: N818 - HTTP status names
    status, code = 403, "mutations_disabled"


class NotFound(ApiError):  # noqa: N818 - HTTP status names
    status, code = 404, "not_found"


class PayloadTooLarge(ApiError):  # noqa: N818 - HTTP status names
    status, code = 413, "payload_too_large"


class UnsupportedMediaType(ApiError):  # noqa: N818 - HTTP status names
    status, code = 415, "unsupported_media_type"


class RequestTimeout(ApiError):  # noqa: N818 - HTTP status names
    status, code = 408, "request_timeout"


class Unavailable(ApiError):  # noqa: N818 - HTTP status names
    status, code = 503, "unavailable"


class Busy(Unavailable):
    """Too many queries waiting: answered at once, before any work (HTTP: 503 with ``Retry-After``)."""

    code = "busy"

    def __init__(self, message: str, retry_after_s: float = 1.0) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


_ECHO_CHARS = 60  # an error message quotes at most this much of the offending input


def _echo(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= _ECHO_CHARS else f"{len(str(value))} characters: {text[:_ECHO_CHARS]}..."


def validation_message(exc: ValidationError, default_where: str = "query") -> str:
    """One line per problem, naming the parameter: ``limit: Input should be ... (got 'abc')``."""
    parts = []
    for err in exc.errors():
        raw = list(err.get("loc", ()))
        where = raw.pop(0) if raw and raw[0] in ("query", "path", "body", "header") else default_where
        loc = [str(x) for x in raw]
        name = ".".join(loc) or where
        if err.get("type") == "json_invalid":
            parts.append(f"the body is not valid JSON ({err.get('msg', 'invalid')})")
            continue
        if err.get("type") == "extra_forbidden":
            parts.append(f"unknown {'field' if where == 'body' else 'parameter'} {name!r}")
            continue
        msg = err.get("msg", "invalid")
        if err.get("type") == "value_error":  # a model validator's own message
            msg = msg.removeprefix("Value error, ")
        elif "input" in err and err.get("type") != "missing" and not isinstance(err["input"], dict):
            msg += f" (got {_echo(err['input'])})"
        parts.append(f"{name}: {msg}" if loc else msg)
    return "; ".join(parts)


def parse_params(model: type[M], params: Mapping[str, Any], what: str = "") -> M:
    """Validate transport parameters (strings) into a ``*Query`` model; ``BadRequest`` naming the bad field."""
    try:
        return model.model_validate(dict(params))
    except ValidationError as exc:
        raise BadRequest(f"{what}{validation_message(exc)}{accepted_parameters(model)}") from None


def accepted_parameters(model: type[BaseModel]) -> str:
    """The tail of a parameter error (both transports): `` (accepted parameters: a, b, c)``."""
    return f" (accepted parameters: {', '.join(model.model_fields)})"


def parse_body(model: type[M], body: bytes | str | None) -> M:
    """Validate a JSON request body into a mutation model; ``BadRequest`` naming the bad field."""
    if body is None or (isinstance(body, bytes | str) and not body.strip()):
        raise BadRequest(f"a JSON body is required: {_example(model)}")
    try:
        return model.model_validate_json(body)
    except ValidationError as exc:
        raise BadRequest(f"{validation_message(exc, 'body')}; expected {_example(model)}") from None


def _example(model: type[BaseModel]) -> str:
    return "{" + ", ".join(f'"{k}": ...' for k in model.model_fields) + "}"


_ID = TypeAdapter(Id)


def check_id(value: Any, name: str) -> int:
    """An id (place, frame, link) from a transport (a path chunk, an int): 1..2^53 or ``BadRequest`` naming
    ``name``, with the same message FastAPI's path validation gives (one error model for both transports)."""
    if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= MAX_ID:
        return value
    try:
        return _ID.validate_python(value, strict=False)
    except ValidationError as exc:
        raise BadRequest(f"{name}: {validation_message(exc)}") from None


def bearer_token(header: str | bytes | None) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` value (also the Zenoh query attachment)."""
    if header is None:
        return None
    if isinstance(header, bytes):
        header = header.decode("utf-8", "replace")
    scheme, _, token = header.strip().partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        return None
    return token.strip()
