"""Live dashboard: page sessions over a WebSocket, exports, and the viser 3-D scene on the same port.

Routes
- ``WS /api/live/ws[?session=ID&control=TOKEN&instance=I]``: one per tab. The server creates a
  session and sends its owner, in ``hello``, the session's control token; a tab that reconnects
  presents it to resume ``ID`` if the session is alive and no other tab holds it (the same page
  instance ``I`` takes it back even before the server noticed its old connection drop). An id
  without its token is never handed over: the tab gets a session of its own. Then ``run``,
  ``state`` and then ``steps``, ``metrics`` and ``stages`` messages; the page sends ``config`` /
  ``play`` / ``pause`` / ``step`` / ``seek`` / ``reset`` / ``end`` / ``speed`` / ``teach`` /
  ``stage`` / ``ui`` / ``camera`` / ``theme``. A tab refused for capacity gets ``busy`` with the
  reason and ``retry_s``. See :mod:`app.live` and ``static/messages.js``.
- ``WS /api/live/ws?follow=TOKEN``: a read-only viewer of the session with that follow token
  (the page's "follow link"): the same messages as its owner, from one shared stream, and
  ``owner`` when the lecturer's tab leaves or comes back; what it sends is ignored. A viewer that
  cannot keep up is dropped rather than waited for (:mod:`app.live.follower`).
- ``GET /api/live/sessions``: how many sessions and viewers there are (no ids: the list is not
  public). ``GET /api/live/sessions/{id}``: one session (its owner only).

Every ``/api/live/sessions/{id}/…`` route needs the session's control token, in the
``X-Owner-Token`` header or as ``?token=`` (the page's download links): ``403`` without it
(:mod:`app.api.owner`).
- ``GET /api/live/sessions/{id}/config``: the session's :class:`~csfilter.params.RunConfig`
  as JSON, accepted unchanged by ``csfilter run`` and ``POST /api/runs``.
- ``POST /api/live/sessions/{id}/log``: a recorded CSV log (the request body) for the session to
  run on, through the REST upload limit and parser.
- ``GET /api/live/sessions/{id}/result.json`` / ``result.csv``: the current settings run to the
  end (``RunResult.to_json()`` / ``to_csv()``; same seed, so the same numbers as the page), as
  a job of the job system: the same limits, queue and worker processes as ``POST /api/runs``.
- ``GET /viser/``: viser's client page; ``WS /viser/ws/{id}``: its websocket, forwarded to the
  in-process viser server (:mod:`app.viser_proxy`).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import io
import logging
import secrets
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import APIRouter, FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse, Response

from csfilter.params import ConfigError
from csfilter.scenario import LogFormatError, describe_wall_prior, load_log

from ..jobs import JobManager, OverLimit, ServerBusy
from ..jobs import submit_run as submit_job
from ..live import LiveSession, SessionLimit, SessionManager, log_page_config
from ..settings import Settings
from ..viser_proxy import ViserHost
from . import owner
from .body import safe_name
from .errors import ApiError, busy, config_errors, error_response, item, limit_errors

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


_NO_SESSION: dict[int | str, dict[str, Any]] = {
    403: {
        "description": "The request does not present the session's control token (X-Owner-Token or ?token=).",
        "content": {"application/json": {"example": {"detail": "this live session's routes need its control token …"}}},
    },
    404: {
        "description": "No such live session (closed tabs are dropped).",
        "content": {"application/json": {"example": {"detail": "no live session 'x'"}}},
    },
}


def _session(request: Request, sid: str) -> LiveSession:
    """The session ``sid`` if the request presents its control token (404 / 403 otherwise)."""
    sess = _manager(request).get(sid)
    if sess is None:
        raise HTTPException(404, f"no live session {sid!r} (closed tabs are dropped after a while)")
    token = owner.presented(request, query=True)
    if token is None or not secrets.compare_digest(token, sess.control_token):
        raise HTTPException(
            403,
            f"this live session's routes need its control token (the {owner.HEADER} header or ?token=), which "
            "only the tab that opened the session holds; a follow link watches, read-only, over the websocket",
        )
    return sess


async def _refuse(ws: WebSocket, message: str, retry_s: float, code: int = 1013) -> None:
    """Tell the page why it gets no session, and when it should try again, then close."""
    with contextlib.suppress(RuntimeError, WebSocketDisconnect):
        await ws.send_json({"type": "busy", "message": message, "retry_s": retry_s})
        await ws.close(code=code)


@router.websocket("/api/live/ws")
async def live_ws(ws: WebSocket) -> None:
    manager = _manager(ws)
    await ws.accept()
    if "follow" in ws.query_params:
        await _follow(ws, manager, ws.query_params.get("follow", ""))
        return
    want = ws.query_params.get("session") or None
    instance = ws.query_params.get("instance") or None
    control = ws.query_params.get("control") or ""
    sess = manager.get(want)
    reason = ""
    if sess is not None and not secrets.compare_digest(control, sess.control_token):
        sess, reason = None, "denied"  # its id is not enough: only the tab that holds its token resumes it
    elif sess is not None and sess.sender is not None:
        if instance is not None and sess.instance == instance and sess.drop_connection is not None:
            # The same page again, before the server noticed its old connection drop (a network
            # blip, a laptop waking up): it takes its session back; the old socket is closed.
            old = sess.drop_connection
            sess.sender = None
            await old()
        else:
            sess, reason = None, "held"  # held by another tab (a duplicated tab): this one gets its own
    elif want is not None and sess is None:
        reason = "expired"
    resumed = sess is not None
    if sess is None:
        try:
            sess = manager.create()
        except SessionLimit as e:
            await _refuse(ws, str(e), manager.settings.retry_s)
            return

    async def sender(text: str | bytes) -> None:
        await (ws.send_bytes(text) if isinstance(text, bytes) else ws.send_text(text))

    async def closer() -> None:
        with contextlib.suppress(Exception):
            await ws.send_json(
                {"type": "fatal", "message": "this session was closed by the server (idle too long); reload the page"}
            )
            await ws.close(code=1001)

    async def drop() -> None:
        with contextlib.suppress(Exception):
            await ws.close(code=4000, reason="replaced by a new connection of the same page")

    sess.closer = closer
    sess.drop_connection = drop
    sess.connect(sender, instance, resumed=resumed, asked=want, reason=reason)
    try:
        while True:
            msg: Any = await ws.receive_json()
            sess.touch()
            if isinstance(msg, dict) and isinstance(msg.get("type"), str) and msg["type"] not in _INTERNAL:
                if msg["type"] == "config":
                    msg["received_at"] = time.time() * 1e3  # for the page's latency breakdown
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


# Commands the server posts to a session itself; a page may not send them.
_INTERNAL = frozenset({"hello", "follower_sync", "owner", "viser_attach", "viser_detach", "viser_aspect", "log"})
FOLLOWER_CLOSE = 4002  # the close code of a viewer dropped for falling behind


async def _follow(ws: WebSocket, manager: SessionManager, token: str) -> None:
    """A read-only viewer of the session whose follow token is ``token``."""
    sess = manager.by_follow(token)
    s = manager.settings
    if sess is None:
        await _refuse(
            ws,
            "there is no live session for this follow link: the lecturer's tab is closed, or the "
            "link is mistyped; it will be found as soon as that tab is open again",
            s.retry_s,
        )
        return
    if manager.follower_count() >= s.max_followers:
        await _refuse(
            ws,
            f"the server already serves {manager.follower_count()} viewers, its limit (CSFILTER_LIVE_MAX_FOLLOWERS)",
            s.retry_s,
        )
        return
    f = sess.add_follower()

    async def send(text: str | bytes) -> None:
        await (ws.send_bytes(text) if isinstance(text, bytes) else ws.send_text(text))

    pump = asyncio.create_task(f.pump(send))

    async def reader() -> None:  # what a viewer sends is read (so its socket closes cleanly) and ignored
        while True:
            m = await ws.receive()
            if m["type"] == "websocket.disconnect":
                return

    async def overdue() -> str:  # a viewer that stays behind is dropped, not waited for
        while True:
            await asyncio.sleep(0.5)
            why = f.overdue()
            if why is not None:
                return why

    read = asyncio.create_task(reader())
    watch = asyncio.create_task(overdue())
    why: str | None = None
    try:
        await asyncio.wait([pump, read, watch], return_when=asyncio.FIRST_COMPLETED)
        if watch.done():
            why = watch.result()
    finally:
        sess.remove_follower(f)
        for t in (pump, read, watch):
            t.cancel()
        for t in (pump, read, watch):
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, RuntimeError, Exception):
                await t
        if why is not None:
            log.info("dropping a viewer of session %s: %s", sess.sid, why)
        with contextlib.suppress(RuntimeError, WebSocketDisconnect, Exception):
            # a viewer that never reads cannot take a close frame either: do not wait for it
            await asyncio.wait_for(ws.close(code=FOLLOWER_CLOSE if why else 1000, reason=(why or "")[:120]), 1.0)


@router.get("/api/live/sessions", summary="How many live sessions and viewers (no ids: not public)")
def list_sessions(request: Request) -> dict[str, Any]:
    m = _manager(request)
    return {
        "count": len(m.sessions),
        "limit": m.settings.max_sessions,
        "followers": m.follower_count(),
        "max_followers": m.settings.max_followers,
    }


@router.get("/api/live/sessions/{sid}", summary="One live session (its owner only)", responses=_NO_SESSION)
def get_session(request: Request, sid: str) -> dict[str, Any]:
    return _session(request, sid).describe()


@router.get(
    "/api/live/sessions/{sid}/config",
    summary="The session's run config (for csfilter run / POST /api/runs)",
    responses=_NO_SESSION,
)
def session_config(request: Request, sid: str, download: bool = False) -> JSONResponse:
    cfg = _session(request, sid).config
    how = "attachment" if download else "inline"
    return JSONResponse(
        cfg.to_dict(), headers={"Content-Disposition": f'{how}; filename="csfilter-config-seed{cfg.seed}.json"'}
    )


def _log_error(status: int, msg: str, type_: str, **extra: Any) -> JSONResponse:
    """An error of the uploaded log, named as the ``log`` of a multipart run (:mod:`app.api.errors`)."""
    return error_response(ApiError(status, [item(["log"], msg, type=type_, **extra)]))


_LOG_ANSWERS: dict[int | str, dict[str, Any]] = {
    **_NO_SESSION,
    413: {"description": "The log is larger than CSFILTER_MAX_UPLOAD_BYTES."},
    415: {"description": "The body is not text/csv."},
    422: {"description": "The log is malformed (the line and column are named) or longer than the live limit."},
}


@router.post(
    "/api/live/sessions/{sid}/log",
    summary="Run the session on a recorded CSV log (the page's upload)",
    responses=_LOG_ANSWERS,
)
async def session_log(request: Request, sid: str, name: str = "upload") -> JSONResponse:
    """The body is the CSV itself (``time,position,force[,contact]``), read with the REST upload
    limit (``CSFILTER_MAX_UPLOAD_BYTES``) and :func:`csfilter.scenario.load_log`, the parser of
    ``POST /api/runs`` and ``csfilter run --log``. Errors answer as REST does (422 naming the line
    and column, 413 over the limit). The log gives no wall: the page's settings take the wall
    defaults of ``csfilter run --log`` (:func:`app.live.log_page_config`; a wall set by the
    user stays known, else it is estimated), said in ``wall`` and ``note``."""
    sess = _session(request, sid)
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype != "text/csv":
        return error_response(ApiError(415, f"send the log as text/csv, not {ctype or 'no Content-Type'}"))
    limit = Settings.from_env().max_upload_bytes
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > limit:
        return _log_error(
            413,
            f"the log is {declared} bytes; the limit for an upload is {limit} bytes (CSFILTER_MAX_UPLOAD_BYTES)",
            "body_too_large",
            limit=limit,
            value=int(declared),
        )
    buf = bytearray()
    async for chunk in request.stream():
        buf += chunk
        if len(buf) > limit:
            return _log_error(
                413,
                f"the log is more than {limit} bytes, the limit for an upload (CSFILTER_MAX_UPLOAD_BYTES)",
                "body_too_large",
                limit=limit,
                value=len(buf),
            )
    try:
        text = bytes(buf).decode("utf-8-sig")
    except UnicodeDecodeError as e:
        return _log_error(422, f"the log is not UTF-8 text ({e.reason} at byte {e.start})", "log_format")
    try:
        traj = await asyncio.to_thread(load_log, io.StringIO(text))
    except LogFormatError as e:
        return _log_error(422, str(e), "log_format", line=e.line, column=e.column)
    m = _manager(request).settings
    if traj.steps > m.max_steps:
        return _log_error(
            422,
            f"the log has {traj.steps + 1} rows; the live dashboard runs at most {m.max_steps} "
            f"steps (use `csfilter run --log` or POST /api/runs for longer logs)",
            "limit",
            limit=m.max_steps,
            value=traj.steps,
        )
    traj = dataclasses.replace(traj, source=f"log: {safe_name(name)}")
    try:
        cfg, note = log_page_config(sess.config, traj)
    except ConfigError as e:  # the page's settings cannot take the log (e.g. its time step)
        return error_response(config_errors(e, ["config"]))
    sess.post("log", (traj, cfg))
    return JSONResponse(
        {
            "source": traj.source,
            "steps": traj.steps,
            "dt": traj.dt,
            "has_contact": traj.true_contact is not None,
            "wall": cfg.wall,
            "wall_prior": [cfg.params.wall_prior_lo, cfg.params.wall_prior_hi]
            if cfg.wall == "estimated" and cfg.params.wall_prior in ("uniform", "soft-uniform")
            else None,
            "wall_prior_text": describe_wall_prior(cfg.params) if cfg.wall == "estimated" else None,
            "note": note,
        }
    )


@router.get(
    "/api/live/sessions/{sid}/result.json",
    summary="The session's settings run to the end, as JSON",
    responses=_NO_SESSION,
)
async def session_result_json(request: Request, sid: str) -> Response:
    return await _export(request, sid, _session(request, sid), "json")


@router.get(
    "/api/live/sessions/{sid}/result.csv",
    summary="The session's settings run to the end, per-step CSV",
    responses=_NO_SESSION,
)
async def session_result_csv(request: Request, sid: str) -> Response:
    return await _export(request, sid, _session(request, sid), "csv")


async def _export(request: Request, sid: str, sess: LiveSession, fmt: str) -> Response:
    """Run the session's config to the end — on its uploaded log when it runs on one, as
    ``csfilter run --log`` does — as a job of the job system: the same work budget, limits, queue
    and worker processes as ``POST /api/runs``; and answer its result. A client that goes away
    cancels the job."""
    manager: JobManager = request.app.state.jobs
    run = sess.run_  # the config and the log of one run (the page may change either meanwhile)
    cfg, traj = run.cfg, run.log_traj
    source = f"live session {sid} export" + (f" ({traj.source})" if traj is not None else "")
    try:
        job = submit_job(manager, cfg, traj, source=source, owner=owner.digest(sess.control_token)).job
    except ConfigError as e:
        return error_response(config_errors(e, ["config"]))
    except OverLimit as e:
        return error_response(limit_errors(e.errors, ["config"]))
    except ServerBusy as e:
        return error_response(busy(e))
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
        return Response(
            body,
            media_type="application/json",
            headers={**links, "Content-Disposition": f'attachment; filename="{name}.json"'},
        )
    if csv is None:
        return JSONResponse(
            {
                "detail": job.csv_error
                or "this session records no traces (traces='none'), so there is no CSV; export JSON",
                "id": job.id,
            },
            409,
            headers=links,
        )
    return Response(
        csv, media_type="text/csv", headers={**links, "Content-Disposition": f'attachment; filename="{name}.csv"'}
    )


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
