"""Live dashboard: page sessions over a WebSocket, exports, and the viser 3-D scene on the same port.

Routes
- ``WS /api/live/ws[?session=ID]``: one per tab. The server creates a session (or resumes ``ID``
  if it is alive and no other tab holds it) and sends ``hello``, ``run``, ``state`` and then
  ``steps`` messages; the page sends ``config`` / ``play`` / ``pause`` / ``step`` / ``reset``
  / ``end`` / ``speed`` / ``camera`` / ``theme``. See :mod:`app.sessions` and ``static/app.js``.
- ``GET /api/live/sessions``, ``GET /api/live/sessions/{id}``: what runs (for monitoring and tests).
- ``GET /api/live/sessions/{id}/config``: the session's :class:`~csfilter.params.RunConfig`
  as JSON, accepted unchanged by ``csfilter run`` and ``POST /api/runs``.
- ``GET /api/live/sessions/{id}/result.json`` / ``result.csv``: the current settings run to the
  end (``RunResult.to_json()`` / ``to_csv()``; same seed, so the same numbers as the page).
- ``GET /viser/``: viser's client page; ``WS /viser/ws/{id}``: its websocket, forwarded to the
  in-process viser server (:mod:`app.viser_proxy`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import APIRouter, FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, Response

from csfilter.runner import run as run_config

from ..sessions import LiveSession, SessionLimit, SessionManager
from ..viser_proxy import ViserHost

log = logging.getLogger("csfilter.live")
router = APIRouter(tags=["live"])


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Start and stop the viser server and the live sessions (with their reaper)."""
    manager = SessionManager()
    host = ViserHost(manager.attach_viser, manager.detach_viser)
    await asyncio.get_running_loop().run_in_executor(None, host.start)
    app.state.live = manager
    app.state.viser = host
    await manager.start()
    try:
        yield
    finally:
        await manager.stop()
        await asyncio.get_running_loop().run_in_executor(None, host.stop)


def _manager(request: Request | WebSocket) -> SessionManager:
    m: SessionManager = request.app.state.live
    return m


_NO_SESSION: dict[int | str, dict[str, Any]] = {404: {"description": "No such live session (closed tabs are dropped).",
                                                    "content": {"application/json": {"example": {"detail": "no live session 'x'"}}}}}


def _session(request: Request, sid: str) -> LiveSession:
    sess = _manager(request).get(sid)
    if sess is None:
        raise HTTPException(404, f"no live session {sid!r} (closed tabs are dropped after a while)")
    return sess


@router.websocket("/api/live/ws")
async def live_ws(ws: WebSocket) -> None:
    manager = _manager(ws)
    await ws.accept()
    want = ws.query_params.get("session")
    sess = manager.get(want)
    if sess is not None and sess.sender is not None:
        sess = None  # held by another tab (a duplicated tab): this one gets its own session
    if sess is None:
        try:
            sess = manager.create()
        except SessionLimit as e:
            await ws.send_json({"type": "fatal", "message": str(e)})
            await ws.close(code=1013)
            return

    async def sender(text: str) -> None:
        await ws.send_text(text)

    async def closer() -> None:
        with contextlib.suppress(Exception):
            await ws.send_json({"type": "fatal", "message": "this session was closed by the server (idle too long); reload the page"})
            await ws.close(code=1001)

    sess.closer = closer
    sess.connect(sender)
    try:
        while True:
            msg: Any = await ws.receive_json()
            sess.touch()
            if isinstance(msg, dict) and isinstance(msg.get("type"), str):
                sess.post(msg["type"], msg)
            else:
                await ws.send_json({"type": "error", "message": "expected an object with a 'type'"})
    except (WebSocketDisconnect, RuntimeError):
        pass
    except ValueError:  # not JSON
        with contextlib.suppress(RuntimeError, WebSocketDisconnect):
            await ws.close(code=1003)
    finally:
        sess.disconnect(sender)


@router.get("/api/live/sessions", summary="Live dashboard sessions")
def list_sessions(request: Request) -> dict[str, Any]:
    m = _manager(request)
    return {"count": len(m.sessions), "limit": m.settings.max_sessions,
            "sessions": [s.describe() for s in m.sessions.values()]}


@router.get("/api/live/sessions/{sid}", summary="One live session", responses=_NO_SESSION)
def get_session(request: Request, sid: str) -> dict[str, Any]:
    return _session(request, sid).describe()


@router.get("/api/live/sessions/{sid}/config", summary="The session's run config (for csfilter run / POST /api/runs)", responses=_NO_SESSION)
def session_config(request: Request, sid: str) -> JSONResponse:
    cfg = _session(request, sid).config
    return JSONResponse(cfg.to_dict(), headers={"Content-Disposition": f'inline; filename="csfilter-config-seed{cfg.seed}.json"'})


@router.get("/api/live/sessions/{sid}/result.json", summary="The session's settings run to the end, as JSON", responses=_NO_SESSION)
async def session_result_json(request: Request, sid: str) -> JSONResponse:
    cfg = _session(request, sid).config
    result = await run_in_threadpool(run_config, cfg)
    return JSONResponse(result.to_json(), headers={"Content-Disposition": f'attachment; filename="csfilter-run-seed{cfg.seed}.json"'})


@router.get("/api/live/sessions/{sid}/result.csv", summary="The session's settings run to the end, per-step CSV", responses=_NO_SESSION)
async def session_result_csv(request: Request, sid: str) -> Response:
    cfg = _session(request, sid).config
    result = await run_in_threadpool(run_config, cfg)
    return Response(result.to_csv(), media_type="text/csv",
                    headers={"Content-Disposition": f'attachment; filename="csfilter-run-seed{cfg.seed}.csv"'})


@router.get("/viser/", include_in_schema=False)
def viser_client(request: Request) -> Response:
    host: ViserHost = request.app.state.viser
    headers = {"Cache-Control": "no-cache"}
    if "gzip" in request.headers.get("accept-encoding", ""):
        return Response(host.index_html_gz, media_type="text/html", headers={**headers, "Content-Encoding": "gzip"})
    return Response(host.index_html, media_type="text/html", headers=headers)


@router.websocket("/viser/ws/{sid}")
async def viser_ws(ws: WebSocket, sid: str) -> None:
    host: ViserHost = ws.app.state.viser
    await host.proxy(ws, sid)
