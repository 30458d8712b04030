"""REST batch runs: ``POST/GET/DELETE /api/runs`` on the same engine and schema as the CLI.

- ``POST /api/runs`` takes exactly the config format of ``csfilter run CONFIG.json`` (validated by
  ``RunConfig.from_dict``, the one validation) as ``application/json``, or a recorded log as
  ``multipart/form-data`` with a ``log`` file (CSV: time, position, force[, contact]) and an
  optional ``config`` field holding the same JSON. A run whose work (particles × steps ×
  trials × pairs) is at most ``CSFILTER_SYNC_WORK`` answers ``200`` with the result; a larger
  one (or any with ``?background=true``) answers ``202`` with its id and a ``Location``.
- ``GET /api/runs/{id}`` status: queued | running (progress, ETA) | done | failed (reason) |
  cancelled | expired. ``GET /api/runs/{id}/result`` the result as JSON, or as CSV of the
  per-step traces of trial 0 (``Accept: text/csv`` or ``?format=csv``). ``DELETE
  /api/runs/{id}`` cancels (answers once the job has stopped, within ``CSFILTER_CANCEL_GRACE_S``);
  ``DELETE /api/runs/{id}/result`` drops a finished run's result. ``GET /api/runs`` lists your
  recent runs, the workers and the limits.
- Capabilities (:mod:`app.api.owner`): a run is created with an owner token, answered once (the
  ``X-Owner-Token`` header, and ``owner_token`` in a status body). Reading by id stays open;
  cancelling, deleting and listing need the token.

Errors: ``422`` (invalid body or a per-request limit) and ``413`` (body too large) carry
``{"detail": [{"loc": [...], "field": "params.mass", "msg": "...", ...}]}`` — ``loc`` is the path in
the body, ``field`` the same path dotted, and limit errors add ``limit`` and ``value``; a log error
adds ``line`` and ``column``. At most ``MAX_ERRORS`` (50) items are listed, then one
``{"type": "too_many_errors", "count": N}``. Other errors (404, 406, 409, 410, 415, 429, and the
400/403 of :mod:`app.security`) carry ``{"detail": "..."}`` (the shapes: :mod:`app.api.errors`).
Bodies are parsed and validated on a thread (large ones on one dedicated thread), never on the
event loop (:mod:`app.api.body`).

The route handlers are thin: body parsing in :mod:`app.api.body`, the one submission in
:func:`app.jobs.submit_run`, limits in :mod:`app.settings`. The request schema the OpenAPI document shows is generated from the
parameter schema (:mod:`app.api.schema`), never written here.

One job: this file is the REST batch-run routes; it is long because each route states its OpenAPI
examples and error answers beside its handler (the errors and bodies themselves are
:mod:`app.api.errors` and :mod:`app.api.body`).
"""

from __future__ import annotations

import logging
import re
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Annotated, Any

from fastapi import APIRouter, Depends, FastAPI, Path, Query, Request
from fastapi.responses import JSONResponse, Response

from csfilter.params import ConfigError, RunConfig
from csfilter.scenario import Trajectory

from ..jobs import JobManager, OverLimit, ServerBusy, estimate
from ..jobs import submit_run as submit_job
from ..security import unsupported_media_type
from ..settings import Settings
from . import owner
from .body import VALIDATOR, config_from_json, off_loop, parse_upload, read_body
from .body import configure as configure_bodies
from .errors import ApiError, ClientGone, busy, config_errors, error_response, limit_errors
from .schema import run_config_schema

__all__ = ["lifespan", "request_schema_now", "router", "run_config_schema"]

router = APIRouter(tags=["runs"])
log = logging.getLogger("csfilter.api")


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Start the job system (settings from ``CSFILTER_*``: an embedded Dask cluster, or the
    scheduler of ``CSFILTER_SCHEDULER``) and stop it at shutdown."""
    settings = Settings.from_env()
    configure_bodies(settings)
    manager = JobManager(settings)
    manager.announce = _announce
    await manager.start()
    app.state.jobs = manager
    try:
        yield
    finally:
        await manager.stop()
        VALIDATOR.close()


def _announce(cluster: Any) -> None:
    kind = "embedded cluster" if cluster.embedded else "cluster"
    print(
        f"csfilter: jobs run on the Dask {kind} at {cluster.scheduler_address}; Dask dashboard: "
        f"{cluster.dashboard_link or 'none (pip install bokeh)'}",
        flush=True,
    )


def get_manager(request: Request) -> JobManager:
    manager: JobManager = request.app.state.jobs
    return manager


Manager = Annotated[JobManager, Depends(get_manager)]
RunId = Annotated[
    str, Path(description="run id returned by POST /api/runs", examples=["4f9c0e2a7b1d4c3e9a8b6d5f4e3c2b1a"])
]


# --------------------------------------------------------------------------- OpenAPI
_SMALL = {"filters": ["nipf", "sir"], "models": ["rigid"], "trials": 5, "seed": 1, "params": {"steps": 300}}
_LARGE = {
    "preset": "physical-like",
    "filters": ["nipf", "fspf"],
    "trials": 200,
    "seed": 7,
    "params": {"steps": 2000, "particles": 300},
    "traces": "summary",
}
_LOG_CSV = "time,position,force,contact\n0.000,0.0000,2.0,0\n0.002,0.0000,2.0,0\n0.004,0.0001,2.1,0\n…"


def _echoed(config: dict[str, Any]) -> dict[str, Any]:
    """``config`` as a result echoes it: every field, its params shortened to the first three."""
    doc = RunConfig.from_dict(config).to_dict()
    doc["params"] = {**dict(list(doc["params"].items())[:3]), "…": "…"}
    return doc


_EXAMPLE_STATUS = {
    "id": "4f9c0e2a7b1d4c3e9a8b6d5f4e3c2b1a",
    "status": "running",
    "progress": 0.42,
    "eta_s": 3.1,
    "elapsed_s": 2.25,
    "queue_position": None,
    "reason": None,
    "created_at": "2025-01-01T12:00:00.000Z",
    "started_at": "2025-01-01T12:00:00.020Z",
    "finished_at": None,
    "expires_at": None,
    "source": "simulated",
    "work": estimate(RunConfig.from_dict(_LARGE)).to_dict(),
    "result_bytes": None,
    "links": {
        "self": "/api/runs/4f9c0e2a7b1d4c3e9a8b6d5f4e3c2b1a",
        "result": "/api/runs/4f9c0e2a7b1d4c3e9a8b6d5f4e3c2b1a/result",
    },
}
_EXAMPLE_RESULT = {
    "csfilter_version": "0.1.0",
    "config": _echoed(_SMALL),
    "scenario": {
        "source": "simulated",
        "dt": 0.002,
        "steps": 300,
        "trials": 5,
        "onset_time": 0.318,
        "has_truth": True,
        "has_contact": True,
    },
    "metrics": {
        "nipf/rigid": {
            "rmse_pos_pre": {"mean": 1.6e-4, "std": 2e-5, "p10": 1.3e-4, "p50": 1.6e-4, "p90": 1.8e-4, "n": 5},
            "…": "…",
        },
        "kalman": {"…": "…"},
    },
    "per_trial": {"nipf/rigid": {"rmse_pos_pre": [1.6e-4, 1.5e-4, 1.7e-4, 1.3e-4, 1.8e-4], "…": "…"}},
    "traces": {
        "time": [0.002, 0.004, "…"],
        "fields": {"filters": ["mean_x", "…"], "kalman": ["mean_x", "…"]},
        "truth": {"…": "…"},
        "single": {"…": "…"},
        "summary": {"…": "…"},
    },
    "elapsed_s": 0.012,
}


def _err_example(status: int, detail: Any, summary: str) -> dict[str, Any]:
    return {"summary": summary, "value": {"detail": detail}}


_ERR_422 = {
    "missing or wrong type": _err_example(
        422,
        [
            {
                "loc": ["body", "params", "mass"],
                "field": "params.mass",
                "msg": "expected a number, got str 'heavy'",
                "type": "config",
            }
        ],
        "",
    ),
    "NaN": _err_example(
        422,
        [
            {
                "loc": ["body", "params", "force"],
                "field": "params.force",
                "msg": "NaN is not allowed: JSON numbers must be finite",
                "type": "finite_number",
            }
        ],
        "",
    ),
    "over budget": _err_example(
        422,
        [
            {
                "loc": ["body", "params", "particles"],
                "field": "params.particles",
                "msg": "work budget exceeded: … = 1e+12 particle-steps; the limit per request "
                "is 5e+09 (CSFILTER_MAX_WORK)",
                "type": "limit",
                "limit": 5e9,
                "value": 1e12,
            }
        ],
        "",
    ),
    "malformed CSV line": _err_example(
        422,
        [
            {
                "loc": ["body", "log"],
                "field": "log",
                "type": "log_format",
                "msg": "line 7, column 'position': 'abc' is not a number",
                "line": 7,
                "column": "position",
            }
        ],
        "",
    ),
}
for _k, _v in _ERR_422.items():
    _v["summary"] = _k


def request_schema_now() -> None:
    """The POST body's JSON Schema in the OpenAPI document, from :class:`RunConfig` as it is now
    (called by ``create_app``: the document is made from the routes when first asked for)."""
    _POST_OPENAPI["requestBody"]["content"]["application/json"]["schema"] = run_config_schema()


def _json(example: Any, description: str) -> dict[str, Any]:
    return {"description": description, "content": {"application/json": {"example": example}}}


_POST_OPENAPI: dict[str, Any] = {
    "parameters": [
        owner.openapi_header(
            "optional: your own owner token for this run (to use one token for all your runs); without it the "
            "server makes one and answers it",
            required=False,
        )
    ],
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {
                "schema": {},  # filled by request_schema_now(), when an app is made
                "examples": {
                    "small": {"summary": "small run: answered at once (200)", "value": _SMALL},
                    "large": {"summary": "large run: queued (202), poll it", "value": _LARGE},
                    "defaults": {"summary": "all defaults: every filter and model, one trial", "value": {}},
                },
            },
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["log"],
                    "properties": {
                        "log": {
                            "type": "string",
                            "format": "binary",
                            "description": "CSV log with a header: time (s, evenly spaced), position (m; empty "
                            "= no observation), force (N, the F/T reading), optional contact (0/1).",
                        },
                        "config": {
                            "type": "string",
                            "description": "optional RunConfig JSON (as for "
                            "application/json); trials must be 1, steps and dt come from the log",
                            "example": '{"filters": ["nipf", "fspf"], "models": ["rigid"], "params": {"wall": 0.05}}',
                        },
                    },
                },
                "encoding": {"config": {"contentType": "application/json"}, "log": {"contentType": "text/csv"}},
                "examples": {
                    "log upload": {
                        "summary": "filters on a recorded log",
                        "value": {"config": '{"filters": ["nipf"], "models": ["rigid"]}', "log": _LOG_CSV},
                    }
                },
            },
        },
    },
}


_TOKEN = owner.openapi_header(
    "the owner token answered (header X-Owner-Token, body owner_token) when the run was created"
)


# --------------------------------------------------------------------------- routes
@router.post(
    "/runs",
    summary="Submit a run (JSON config, or a CSV log upload)",
    status_code=200,
    openapi_extra=_POST_OPENAPI,
    responses={
        200: _json(
            _EXAMPLE_RESULT,
            "Small run: the result (as GET /api/runs/{id}/result), with Location, X-Run-Id and X-Owner-Token "
            "headers. The owner token is answered once, here: keep it to cancel the run or delete its result.",
        ),
        202: _json(
            {
                "id": _EXAMPLE_STATUS["id"],
                "status": "queued",
                "links": _EXAMPLE_STATUS["links"],
                "owner_token": "mJ0V8y3eQ2pWkq1s7Rr4nXo5bHc9tLzA",
            },
            "Large run accepted: poll the Location. `owner_token` (also the X-Owner-Token header) is answered "
            "once, here: cancelling the run (DELETE) needs it.",
        ),
        413: _json(
            [
                {
                    "loc": ["body"],
                    "field": "",
                    "msg": "the request body is 20971520 bytes; the limit for a "
                    "multipart upload is 16777216 bytes (CSFILTER_MAX_UPLOAD_BYTES)",
                    "type": "body_too_large",
                    "limit": 16777216,
                    "value": 20971520,
                }
            ],
            "Body or upload too large.",
        ),
        403: _json(
            "cross-origin POST request refused: Origin 'https://elsewhere.example' is not this server's own; …",
            "Sent by a page of another site (see app.security); scripts send no Origin.",
        ),
        409: _json(
            {**_EXAMPLE_STATUS, "status": "cancelled", "reason": "cancelled at step 120 of 300"},
            "Small run cancelled (DELETE) while the request waited for it: its final status.",
        ),
        415: _json("unsupported Content-Type 'text/plain': …", "Neither JSON nor multipart."),
        422: {
            "description": "Invalid config, log or over a per-request limit; each item names the field "
            "(loc/field) or the log line.",
            "content": {"application/json": {"examples": _ERR_422}},
        },
        429: _json(
            "the server's work budget is 2e+10 particle-steps …; retry later",
            "Server-wide budget or queue full (Retry-After header).",
        ),
        500: _json(
            {"detail": "the run failed: the worker process exited with code -9", "id": _EXAMPLE_STATUS["id"]},
            "Small run that failed in its worker (the reason; its status stays at GET /api/runs/{id}).",
        ),
    },
)
async def submit_run(
    request: Request,
    manager: Manager,
    background: Annotated[bool, Query(description="always answer 202, even for a small run")] = False,
) -> Response:
    """Run the filters on a simulated scenario (JSON body: the `csfilter run` config) or on a recorded
    log (multipart: `log` file + optional `config`). Same config and seed → the same result as the CLI
    and `csfilter.run`. Small runs (work ≤ `sync_work` particle-steps) answer 200 with the result;
    larger ones 202 with the run id."""
    settings = manager.settings
    try:
        ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
        trajectory: Trajectory | None = None
        if ctype == "multipart/form-data":
            raw = await read_body(request, settings.max_upload_bytes, "upload")
            text, trajectory = await parse_upload(request, raw, settings)
            prefix: list[str | int] = ["config"]
            cfg = await off_loop(len(text), config_from_json, text, prefix, trajectory)
        elif ctype == "application/json":
            raw = await read_body(request, settings.max_body_bytes, "json")
            prefix = []
            cfg = await off_loop(len(raw), config_from_json, raw, prefix)
        else:
            raise ApiError(415, unsupported_media_type(ctype))
        token = owner.token_for(request)
        try:
            sub = submit_job(manager, cfg, trajectory, background=background, owner=owner.digest(token))
        except ConfigError as e:  # the log's time step or length is one the parameters cannot take
            raise config_errors(e, ["config"]) from None
        except OverLimit as e:
            raise limit_errors(e.errors, prefix) from None
        except ServerBusy as e:
            raise busy(e) from None
    except ApiError as e:
        return error_response(e)
    except ClientGone as e:
        log.info("POST /api/runs: the client disconnected after sending %d bytes of its body", e.received)
        return Response(status_code=400)  # nobody reads it
    job = sub.job
    # the owner token, answered once: in a header always, and in the body when it is a status
    links = {"Location": f"/api/runs/{job.id}", "X-Run-Id": job.id, owner.HEADER: token}
    mine = {"owner_token": token}
    if sub.small and await manager.wait(job, settings.sync_timeout_s):
        body, _ = manager.result(job)
        if job.status == "done" and body is not None:  # the result file itself, as csfilter run writes it
            return Response(
                body,
                200,
                media_type="application/json",
                headers={**links, "Content-Location": f"/api/runs/{job.id}/result"},
            )
        if job.status == "failed":
            return JSONResponse({"detail": f"the run failed: {job.reason}", "id": job.id, **mine}, 500, headers=links)
        return JSONResponse({**manager.status(job), **mine}, 409, headers=links)
    return JSONResponse({**manager.status(job), **mine}, 202, headers=links)


@router.get(
    "/runs",
    summary="List recent runs, the workers and the limits",
    responses={
        200: _json(
            {
                "runs": [_EXAMPLE_STATUS],
                "workers": {"total": 2, "idle": 1, "busy": 1, "starting": 0, "restarts": 0, "small_lane": 1},
                "queued": 0,
                "running": 1,
                "pending_work": estimate(RunConfig.from_dict(_LARGE)).work,
                "store": {"bytes": 1500000, "limit": 268435456},
                "runs_kept": 12,
                "limits": Settings().to_dict(),
            },
            "Newest first: only the runs of the X-Owner-Token sent (none without one).",
        )
    },
    openapi_extra={"parameters": [owner.openapi_header("list the runs created with this token", required=False)]},
)
def list_runs(
    request: Request,
    manager: Manager,
    limit: Annotated[int, Query(ge=1, le=1000, description="at most this many runs, newest first")] = 50,
) -> dict[str, Any]:
    """Your recent runs newest first — those created with the owner token you send in
    `X-Owner-Token` (none without one: the list is not public) — each as GET /api/runs/{id}
    without its config; the worker pool, the result store and every limit in force."""
    token = owner.presented(request)
    mine = manager.recent(limit, owner=owner.digest(token)) if token else []
    return {
        "runs": [manager.status(j) for j in mine],
        **manager.info(),
        "limits": manager.settings.to_dict(),
    }


@router.get(
    "/runs/{run_id}",
    summary="Status of a run: queued, running (progress, ETA), done, failed, cancelled, expired",
    responses={
        200: _json({**_EXAMPLE_STATUS, "config": _SMALL}, "The run's status and its validated config."),
        404: _json("unknown run id '…'", "No such run."),
    },
)
def get_run(run_id: RunId, manager: Manager) -> Response:
    """`progress` is the fraction of steps done (0–1); `eta_s` the estimated seconds left while running;
    `reason` says why a run failed, was cancelled or expired; `expires_at` when a done result is dropped."""
    job = manager.get(run_id)
    if job is None:
        return error_response(_unknown(run_id))
    return JSONResponse(manager.status(job, detail=True))


@router.get(
    "/runs/{run_id}/result",
    summary="The result of a finished run, as JSON or CSV",
    responses={
        200: {
            "description": "JSON (the `csfilter run` result file) or CSV (per-step traces of trial 0).",
            "content": {
                "application/json": {"example": _EXAMPLE_RESULT},
                "text/csv": {"example": "time,obs,reading,true_x,…,nipf/rigid:mean_x,…\n0.002,…\n"},
            },
        },
        404: _json("unknown run id '…'", "No such run."),
        406: _json(
            "this run recorded no traces (traces='none'), so there is no CSV; ask for JSON",
            "CSV asked of a run without traces, or an Accept that allows neither JSON nor CSV.",
        ),
        409: _json(
            "the run is running (progress 0.42); poll GET /api/runs/{id} until it is done",
            "Not finished, failed or cancelled.",
        ),
        410: _json("the result expired 3600 s after the run finished (CSFILTER_RESULT_TTL_S)", "Expired."),
    },
)
async def get_result(
    run_id: RunId,
    request: Request,
    manager: Manager,
    format: Annotated[str | None, Query(pattern="^(json|csv)$", description="json or csv (overrides Accept)")] = None,
) -> Response:
    """The result document (config, scenario, metrics, per-trial metrics, traces) exactly as
    `csfilter run` writes it; or with `Accept: text/csv` / `?format=csv` the per-step traces as CSV."""
    job = manager.get(run_id)
    if job is None:
        return error_response(_unknown(run_id))
    if job.status == "expired":
        return error_response(ApiError(410, job.reason or "the result expired"))
    if job.status != "done":
        what = {
            "queued": "is queued",
            "running": f"is running (progress {job.progress:.2f})",
            "failed": f"failed: {job.reason}",
            "cancelled": f"was cancelled: {job.reason}",
        }[job.status]
        hint = "; poll GET /api/runs/{id} until it is done" if job.status in ("queued", "running") else ""
        return error_response(ApiError(409, f"the run {what}{hint}"))
    fmt = format or _negotiate(request.headers.get("accept"))
    if fmt is None:
        return error_response(ApiError(406, "this resource is available as application/json or text/csv"))
    if fmt == "csv" and job.csv_pending:
        await manager.wait_csv(job, 60.0)  # the worker sends the CSV just after the JSON
    body, csv = manager.result(job)
    if fmt == "csv":
        if csv is None and job.csv_error is not None:
            return error_response(ApiError(500, job.csv_error))
        if csv is None:
            return error_response(
                ApiError(406, "this run recorded no traces (traces='none'), so there is no CSV; ask for JSON")
            )
        return Response(
            csv,
            media_type="text/csv; charset=utf-8",
            headers={"Content-Disposition": f'attachment; filename="csfilter-{job.id}.csv"'},
        )
    if body is None:  # expired between the two looks
        return error_response(ApiError(410, job.reason or "the result expired"))
    return Response(body, media_type="application/json")


@router.delete(
    "/runs/{run_id}",
    summary="Cancel a queued or running run",
    responses={
        200: _json(
            {
                **_EXAMPLE_STATUS,
                "status": "cancelled",
                "progress": 0.42,
                "eta_s": None,
                "reason": "cancelled at step 840 of 2000",
            },
            "Stopped: its final status.",
        ),
        403: _json(owner.refusal("cancelling a run"), "The X-Owner-Token header is missing or is not this run's."),
        404: _json("unknown run id '…'", "No such run."),
        409: _json("the run is already done; there is nothing to cancel", "Already finished."),
    },
    openapi_extra={"parameters": [_TOKEN]},
)
async def cancel_run(run_id: RunId, request: Request, manager: Manager) -> Response:
    """Needs the run's owner token (`X-Owner-Token`). Answers once the job has stopped: a running
    job stops at its next block (tens of ms), and a worker that does not stop within
    `cancel_grace_s` is killed and replaced. Cancelling a cancelled run again answers 200
    (idempotent)."""
    job = manager.get(run_id)
    if job is None:
        return error_response(_unknown(run_id))
    try:
        owner.check(request, job.owner, "cancelling a run")
    except ApiError as e:
        return error_response(e)
    if job.terminal and job.status != "cancelled":
        return error_response(ApiError(409, f"the run is already {job.status}; there is nothing to cancel"))
    manager.cancel(job)
    await manager.wait(job, manager.settings.cancel_grace_s + 5.0)
    return JSONResponse(manager.status(job))


@router.delete(
    "/runs/{run_id}/result",
    summary="Delete a finished run's result",
    responses={
        200: _json(
            {**_EXAMPLE_STATUS, "status": "expired", "reason": "its owner deleted the result"}, "Deleted: its status."
        ),
        403: _json(
            owner.refusal("deleting a run's result"), "The X-Owner-Token header is missing or is not this run's."
        ),
        404: _json("unknown run id '…'", "No such run."),
        409: _json("the run is running; cancel it (DELETE /api/runs/{id}) rather", "Not finished."),
    },
    openapi_extra={"parameters": [_TOKEN]},
)
def delete_result(run_id: RunId, request: Request, manager: Manager) -> Response:
    """Needs the run's owner token (`X-Owner-Token`). Frees the result from the server's store at
    once (it would expire after `CSFILTER_RESULT_TTL_S`); the run's record stays, `expired`."""
    job = manager.get(run_id)
    if job is None:
        return error_response(_unknown(run_id))
    try:
        owner.check(request, job.owner, "deleting a run's result")
    except ApiError as e:
        return error_response(e)
    if not job.terminal:
        return error_response(ApiError(409, f"the run is {job.status}; cancel it (DELETE /api/runs/{{id}}) rather"))
    manager.forget_result(job)
    return JSONResponse(manager.status(job))


def _unknown(run_id: str) -> ApiError:
    return ApiError(
        404, f"unknown run id {run_id!r} (records of finished runs are kept for the last CSFILTER_MAX_RUNS runs)"
    )


_QVALUE = re.compile(r"^(?:0(?:\.\d{0,3})?|1(?:\.0{0,3})?)$")


def _negotiate(accept: str | None) -> str | None:
    """json or csv from an Accept header (q-values honoured; JSON when absent or */*).

    A malformed q-value (``q=high``, ``q=2``) is ignored, as if absent (RFC 9110 allows 0–1 with
    three decimals): a client's typo must not turn an available format into a 406."""
    if not accept:
        return "json"
    best: tuple[float, int, str] | None = None
    for part in accept.split(","):
        fields = [f.strip() for f in part.split(";")]
        mtype, q = fields[0].lower(), 1.0
        for f in fields[1:]:
            name, _, value = f.partition("=")
            if name.strip().lower() == "q" and _QVALUE.match(value.strip()):
                q = float(value)
        fmt = {
            "application/json": "json",
            "text/csv": "csv",
            "application/*": "json",
            "text/*": "csv",
            "*/*": "json",
        }.get(mtype)
        if fmt is None or q <= 0:
            continue
        specific = 0 if "*" in mtype else 1
        if best is None or (q, specific) > (best[0], best[1]):
            best = (q, specific, fmt)
    return None if best is None else best[2]
