"""Capabilities: who may cancel a run or a sweep, and who controls a live session.

Whoever creates something holds its *owner token*, an unguessable secret (192 random bits)
answered once, when it is created; the server keeps only its SHA-256. Knowing an id is enough
to read (a run's status and result, a sweep's table: ids are themselves random), never to act:

- ``POST /api/runs`` and ``POST /api/sweeps`` answer the token in the ``X-Owner-Token`` header
  (and as ``owner_token`` in a JSON status body). A client may send its own token in that header
  instead (22–128 characters of ``A–Z a–z 0–9 _ -``), to use one for all its runs.
- ``DELETE`` (cancel, or drop a result) needs the header with the token: without it ``403``.
  ``GET /api/runs`` and ``GET /api/sweeps`` list only the runs and sweeps of the token presented.
- A live session's token (its *control token*) is sent to the tab that opened it, in its
  ``hello``; the session's routes (``/api/live/sessions/{id}/…``) need it, in the header or as
  ``?token=`` (a download link cannot send a header), and a reconnecting tab presents it to take
  its session back. A follow link carries another token, which only watches.
"""

from __future__ import annotations

import hashlib
import re
import secrets
from typing import Any

from fastapi import Request

from .errors import ApiError

__all__ = ["HEADER", "check", "digest", "new_token", "openapi_header", "presented", "refusal", "token_for"]

HEADER = "X-Owner-Token"
_VALID = re.compile(r"^[A-Za-z0-9_-]{22,128}$")


def new_token() -> str:
    return secrets.token_urlsafe(24)


def digest(token: str) -> str:
    """What the server keeps of a token."""
    return hashlib.sha256(token.encode()).hexdigest()


def presented(request: Request, *, query: bool = False) -> str | None:
    """The token the request presents: the header, or (``query``) the ``token`` query parameter."""
    token = request.headers.get(HEADER)
    if token is None and query:
        token = request.query_params.get("token")
    return token


def token_for(request: Request) -> str:
    """The token a new run or sweep gets: the client's own (checked), else a fresh one."""
    token = request.headers.get(HEADER)
    if token is None:
        return new_token()
    if not _VALID.match(token):
        raise ApiError(
            422,
            f"the {HEADER} header must be 22–128 characters of A–Z, a–z, 0–9, '_' and '-' (an unguessable secret); "
            "leave it out and the server makes one",
        )
    return token


def check(request: Request, owner: str | None, what: str, *, query: bool = False) -> None:
    """Raise a 403 unless the request presents the token whose digest is ``owner``."""
    token = presented(request, query=query)
    if owner is not None and token is not None and secrets.compare_digest(digest(token), owner):
        return
    where = f"the {HEADER} header" + (" (or ?token=)" if query else "")
    raise ApiError(
        403,
        f"{what} needs its owner token: send {where} with the token answered when it was created"
        + ("" if token is None else "; the token sent is not this one's"),
    )


def refusal(what: str) -> str:
    """The 403's message, as the OpenAPI examples show it."""
    return f"{what} needs its owner token: send the {HEADER} header with the token answered when it was created"


def openapi_header(description: str, *, required: bool = True) -> dict[str, Any]:
    """The ``X-Owner-Token`` header as an OpenAPI parameter."""
    return {
        "name": HEADER,
        "in": "header",
        "required": required,
        "description": description,
        "schema": {"type": "string", "pattern": _VALID.pattern},
        "example": "mJ0V8y3eQ2pWkq1s7Rr4nXo5bHc9tLzA",
    }
