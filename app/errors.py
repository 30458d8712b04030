"""Answers of last resort: every error gets the documented JSON shape, and a request the shutdown
cuts off gets a 503 instead of a traceback."""

from __future__ import annotations

import asyncio

from fastapi import Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match, Mount
from starlette.types import ASGIApp, Message, Receive, Scope, Send

__all__ = ["AnswerAtShutdown", "http_error", "internal_error"]


class AnswerAtShutdown:
    """A request still open when the graceful shutdown ends (``SHUTDOWN_GRACE_S``) is cancelled by
    uvicorn; answer it ``503`` with ``Connection: close`` if nothing was sent yet, rather than let
    the cancellation escape as an "Exception in ASGI application" traceback. Only the server
    cancels a request task, so a cancellation here always means the server is stopping."""

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def tracked(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, receive, tracked)
        except asyncio.CancelledError:
            task = asyncio.current_task()
            if task is not None:
                task.uncancel()
            if not started:
                answer = JSONResponse(
                    {"detail": "the server is shutting down; retry in a moment"},
                    503,
                    headers={"Connection": "close", "Retry-After": "5"},
                )
                await answer(scope, receive, send)


async def http_error(request: Request, exc: Exception) -> Response:
    """FastAPI's answer, except that a 405 lists every method of the path in ``Allow`` (Starlette
    names only those of the first route that matched it: GET and POST /api/runs are two routes)."""
    assert isinstance(exc, StarletteHTTPException)
    if exc.status_code != 405:
        return await http_exception_handler(request, exc)
    allow = ", ".join(
        m
        for m in _METHODS
        if any(
            not isinstance(route, Mount) and route.matches({**request.scope, "method": m})[0] == Match.FULL
            for route in request.app.router.routes
        )
    ) or (exc.headers or {}).get("Allow", "")
    return JSONResponse(
        {"detail": f"method {request.method} is not allowed on {request.url.path}; allowed: {allow}"},
        405,
        headers={"Allow": allow},
    )


_METHODS = ("DELETE", "GET", "HEAD", "OPTIONS", "PATCH", "POST", "PUT")


async def internal_error(request: Request, exc: Exception) -> Response:
    """A bug is still a bug (uvicorn logs its traceback), but the client gets the documented JSON
    shape and ``Connection: close``, so a pooled connection is not reused after a failed answer."""
    return JSONResponse(
        {"detail": "internal server error (the server logged the details)"}, 500, headers={"Connection": "close"}
    )
