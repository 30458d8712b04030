"""The error bodies every router answers with, built in one place.

Two shapes, as FastAPI's own:

- a list of items, for a request whose content is wrong (``422``, and ``413`` for a body too
  large): ``{"detail": [{"loc": [...], "field": "params.mass", "msg": "...", "type": "...", ...}]}``;
- a sentence, for everything else (``404``, ``403``, ``409``, ``415``, ``429``, …):
  ``{"detail": "..."}``.

One ``loc`` convention: ``loc`` starts with ``"body"`` and follows the path of the value in the
run's document as ``POST /api/runs`` takes it — ``["body", "params", "mass"]`` for a JSON body,
``["body", "config", "params", "mass"]`` and ``["body", "log"]`` for a multipart upload. The live
session's routes answer as that upload would (the session's settings are its ``config``, its CSV
its ``log``), so a client reads one shape whichever route it used. ``field`` is the same path
dotted (``filters[2]``), without ``"body"``. At most ``MAX_ERRORS`` items are listed, then one
``{"type": "too_many_errors", "count": N}``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from typing import Any

from fastapi.responses import JSONResponse

from csfilter.params import MAX_ERRORS, ConfigError

from ..jobs import LimitError, ServerBusy

__all__ = [
    "MAX_ERRORS",
    "ApiError",
    "ClientGone",
    "busy",
    "config_errors",
    "dotted",
    "error_response",
    "item",
    "limit_errors",
    "loc_of",
    "more",
    "too_large",
]


class ApiError(Exception):
    """An error answered as ``{"detail": ...}`` with ``status``."""

    def __init__(self, status: int, detail: Any, headers: dict[str, str] | None = None):
        self.status = status
        self.detail = detail
        self.headers = headers


class ClientGone(Exception):
    """The client went away before its body was read: there is no one to answer."""

    def __init__(self, received: int):
        self.received = received


def error_response(exc: ApiError) -> JSONResponse:
    return JSONResponse({"detail": exc.detail}, status_code=exc.status, headers=exc.headers)


def item(loc: list[str | int], msg: str, **extra: Any) -> dict[str, Any]:
    """One error item for the value at ``loc`` (its path in the body, without ``"body"``)."""
    loc = [_short(part) for part in loc]
    return {"loc": ["body", *loc], "field": dotted(loc), "msg": msg, **extra}


def _short(part: str | int, limit: int = 200) -> str | int:
    """A path part as shown: a key of a megabyte is named by its start, not echoed whole."""
    if isinstance(part, str) and len(part) > limit:
        return f"{part[: limit // 2]}…({len(part)} characters)"
    return part


def dotted(loc: list[str | int]) -> str:
    """``["filters", 2, "name"]`` → ``filters[2].name``."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def loc_of(path: str) -> list[str | int]:
    """``params.mass`` → ["params", "mass"]; ``filters[2]`` → ["filters", 2]; "" → []."""
    out: list[str | int] = []
    for name, index in re.findall(r"([^.\[\]]+)|\[(\d+)\]", path):
        out.append(int(index) if index else name)
    return out


def more(prefix: list[str | int], omitted: int) -> dict[str, Any]:
    """The last item of a list cut at ``MAX_ERRORS``: how many more there were."""
    return item(
        prefix,
        f"{omitted} more problem(s) not listed (only the first {MAX_ERRORS} are)",
        type="too_many_errors",
        count=omitted,
    )


def config_errors(e: ConfigError, prefix: list[str | int], type: str = "config") -> ApiError:
    """A 422 naming every field the one validation (``RunConfig.from_dict``) refused, under ``prefix``."""
    items = [item([*prefix, *loc_of(path)], msg, type=type) for path, msg in e.errors]  # at most MAX_ERRORS
    if e.omitted:
        items.append(more(prefix, e.omitted))
    return ApiError(422, items)


def limit_errors(over: Iterable[LimitError], prefix: list[str | int]) -> ApiError:
    """A 422 for a run over a per-request limit (its ``limit`` and ``value`` included)."""
    return ApiError(422, [dict(e.to_dict(), **item([*prefix, *e.loc], e.msg)) for e in over])


def busy(e: ServerBusy) -> ApiError:
    """A 429 for a server whose budget or queue is full, with ``Retry-After``."""
    return ApiError(429, str(e), headers={"Retry-After": str(math.ceil(e.retry_after))})


def too_large(what: str, limit: int, value: int) -> ApiError:
    """A 413 for a body over ``limit`` bytes (``what``: ``upload`` or ``json``)."""
    var = "CSFILTER_MAX_UPLOAD_BYTES" if what == "upload" else "CSFILTER_MAX_BODY_BYTES"
    kind = "a multipart upload" if what == "upload" else "a JSON body"
    return ApiError(
        413,
        [
            {
                "loc": ["body"],
                "field": "",
                "type": "body_too_large",
                "msg": f"the request body is {value} bytes; the limit for {kind} is {limit} bytes ({var})",
                "limit": limit,
                "value": value,
            }
        ],
    )
