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
  end (``RunResult.to_json()`` / ``to_csv()``; same seed, so the same numbers as the page), as
  a job of the job system: the same limits, queue and worker processes as ``POST /api/runs``.
- ``GET /viser/``: viser's client page; ``WS /viser/ws/{id}``: its websocket, forwarded to the
  in-process viser server (:mod:`app.viser_proxy`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import APIRouter, FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse, Response

from csfilter.params import RunConfig

from ..jobs import JobManager, ServerBusy, check_limits, estimate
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


@router.get("/api/live/sessions/{sid}", summary="One live session")
def get_session(request: Request, sid: str) -> dict[str, Any]:
    return _session(request, sid).describe()


@router.get("/api/live/sessions/{sid}/config", summary="The session's run config (for csfilter run / POST /api/runs)")
def session_config(request: Request, sid: str) -> JSONResponse:
    cfg = _session(request, sid).config
    return JSONResponse(cfg.to_dict(), headers={"Content-Disposition": f'inline; filename="csfilter-config-seed{cfg.seed}.json"'})


@router.get("/api/live/sessions/{sid}/result.json", summary="The session's settings run to the end, as JSON")
async def session_result_json(request: Request, sid: str) -> Response:
    cfg = _session(request, sid).config
    return await _export(request, sid, cfg, "json")


@router.get("/api/live/sessions/{sid}/result.csv", summary="The session's settings run to the end, per-step CSV")
async def session_result_csv(request: Request, sid: str) -> Response:
    cfg = _session(request, sid).config
    return await _export(request, sid, cfg, "csv")


async def _export(request: Request, sid: str, cfg: RunConfig, fmt: str) -> Response:
    """Run the session's config to the end as a job of the job system — the same work budget,
    limits, queue and worker processes as ``POST /api/runs`` — and answer its result. A client
    that goes away cancels the job."""
    manager: JobManager = request.app.state.jobs
    settings = manager.settings
    est = estimate(cfg)
    over = check_limits(est, settings)
    if over:
        return JSONResponse({"detail": [{**e.to_dict(), "field": ".".join(e.loc)} for e in over]}, 422)
    try:
        job = manager.submit(cfg, est, source=f"live session {sid} export", priority=est.work <= settings.sync_work)
    except ServerBusy as e:
        return JSONResponse({"detail": str(e)}, 429, headers={"Retry-After": str(math.ceil(e.retry_after))})
    links = {"X-Run-Id": job.id, "Content-Location": f"/api/runs/{job.id}/result"}
    while not await manager.wait(job, 1.0):
        if await request.is_disconnected():
            manager.cancel(job)
            return Response(status_code=499)
    if job.status != "done":
        code = 503 if job.status == "cancelled" else 500
        return JSONResponse({"detail": f"the export {job.status}: {job.reason}", "id": job.id}, code, headers=links)
    if fmt == "csv" and job.csv_pending:
        await manager.wait_csv(job, 60.0)  # the worker writes the CSV just after the JSON
    body, csv = manager.result(job)
    if body is None:
        return JSONResponse({"detail": job.reason or "the result expired", "id": job.id}, 410, headers=links)
    name = f"csfilter-run-seed{cfg.seed}"
    if fmt == "json":
        return Response(body, media_type="application/json",
                        headers={**links, "Content-Disposition": f'attachment; filename="{name}.json"'})
    if csv is None:
        return JSONResponse({"detail": job.csv_error or "this session records no traces (traces='none'), so there "
                             "is no CSV; export JSON", "id": job.id}, 409, headers=links)
    return Response(csv, media_type="text/csv",
                    headers={**links, "Content-Disposition": f'attachment; filename="{name}.csv"'})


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
