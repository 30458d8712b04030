"""REST sweeps: ``POST/GET/DELETE /api/sweeps`` — a grid of runs, each cell a task on the cluster.

- ``POST /api/sweeps`` takes the grid format of ``csfilter sweep GRID.json`` (``name``, ``base`` —
  a run config —, and ``grid``: swept field → values or a lin/log range) and answers ``202`` with
  the sweep's id and a ``Location``. Invalid grids answer ``422`` naming the field (``grid.K``,
  ``base.params.mass``, or the first cell a value makes invalid); a server whose work budget or
  sweep slots are full answers ``429`` with ``Retry-After``.
- ``GET /api/sweeps/{id}``: status (queued | running | done | failed | cancelled | expired), cells
  done / cached / failed, progress and ETA.
- ``GET /api/sweeps/{id}/results``: the tidy table (one row per cell and filter/model pair, each
  metric's mean and spread over trials) as JSON, or as CSV with ``Accept: text/csv`` or
  ``?format=csv``; while running, the cells done so far (``complete: false``).
- ``DELETE /api/sweeps/{id}``: cancels; answers once the sweep has stopped. ``DELETE
  /api/sweeps/{id}/results`` drops a finished sweep's table. Both need the sweep's owner token
  (``X-Owner-Token``), answered once by the ``POST`` (:mod:`app.api.owner`); reading stays open.
- ``GET /api/sweeps``: your recent sweeps (those of the token you send).

Body parsing (strict JSON, size limit, off the event loop) is the one of ``/api/runs``; the
Host, Origin and Content-Type checks of :mod:`app.security` cover these routes and the ``/sweep`` page.
"""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Path, Query, Request
from fastapi.responses import JSONResponse, Response

from csfilter import sweep as S
from csfilter.params import ConfigError

from ..jobs import JobManager, ServerBusy
from ..jobs.sweeps import SweepLimit, SweepRun, SweepRuns, validate_grid
from ..settings import Settings
from . import owner
from .body import VALIDATOR, parse_json, read_body
from .errors import ApiError, ClientGone, busy, error_response, item, loc_of
from .runs import get_manager

__all__ = ["router"]

router = APIRouter(tags=["sweeps"])

SweepId = Annotated[
    str, Path(description="sweep id returned by POST /api/sweeps", examples=["9b1f0c2a7b1d4c3e9a8b6d5f4e3c2b1a"])
]

_EXAMPLE_GRID = {
    "name": "input noise against F/T bias",
    "base": {
        "preset": "physical-like",
        "filters": ["nipf", "fspf"],
        "models": ["rigid"],
        "trials": 4,
        "params": {"steps": 400},
        "kalman": False,
    },
    "grid": {"input_noise": {"log": [0.25, 4], "num": 5}, "ft_bias": {"lin": [0, 2], "num": 3}},
}


def get_sweeps(request: Request) -> SweepRuns:
    manager: JobManager = get_manager(request)
    if manager.sweeps is None:
        SweepRuns(manager)
    runs: SweepRuns = manager.sweeps
    return runs


Sweeps = Annotated[SweepRuns, Depends(get_sweeps)]


def grid_from_json(raw: bytes, settings: Settings) -> S.Grid:
    """Strict JSON, then the grid validated within the server's limits; ApiError 422 naming the
    field (run by the validator: see :class:`app.api.body.Validator`)."""
    doc = parse_json(raw, [])
    try:
        return validate_grid(doc, settings)
    except ConfigError as e:
        raise ApiError(422, _items(e.errors)) from None
    except SweepLimit as e:
        raise ApiError(422, [dict(i, type="limit") for i in _items(e.errors)]) from None


def _items(errors: list[tuple[str, str]]) -> list[dict[str, Any]]:
    out = [dict(item(loc_of(path), msg, type="sweep"), field=path) for path, msg in errors[:50]]
    if len(errors) > 50:
        out.append(item([], f"… and {len(errors) - 50} more problems", type="sweep"))
    return out


def _json(example: Any, description: str) -> dict[str, Any]:
    return {"description": description, "content": {"application/json": {"example": example}}}


_TOKEN = owner.openapi_header("the owner token answered (X-Owner-Token, owner_token) when the sweep was created")


@router.post(
    "/sweeps",
    summary="Start a sweep: a grid of runs, each cell a task on the cluster",
    status_code=202,
    openapi_extra={
        "parameters": [
            owner.openapi_header("optional: your own owner token (the server makes one without it)", required=False)
        ],
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {
                    "schema": {
                        "type": "object",
                        "additionalProperties": False,
                        "required": ["grid"],
                        "properties": {
                            "name": {"type": "string"},
                            "base": {"type": "object", "description": "a run config (the body of POST /api/runs)"},
                            "grid": {
                                "type": "object",
                                "description": "swept field (a schema parameter, or filters, models, trials, "
                                'seed, preset) → a list of values or a range {"lin"|"log": [lo, hi], "num": n}',
                            },
                        },
                    },
                    "examples": {"noise vs bias": {"summary": "a 5 × 3 grid", "value": _EXAMPLE_GRID}},
                }
            },
        },
    },
    responses={
        202: _json(
            {
                "id": "9b1f0c2a7b1d4c3e9a8b6d5f4e3c2b1a",
                "status": "queued",
                "cells": {"total": 15, "done": 0, "cached": 0, "failed": 0},
                "owner_token": "mJ0V8y3eQ2pWkq1s7Rr4nXo5bHc9tLzA",
            },
            "Accepted: poll the Location. `owner_token` (also the X-Owner-Token header) is answered once, here: "
            "cancelling the sweep needs it.",
        ),
        413: _json([{"loc": ["body"], "field": "", "msg": "the request body is … bytes; the limit …"}], "Too large."),
        415: _json("unsupported Content-Type 'text/plain': send application/json (a grid)", "Not JSON."),
        422: _json(
            [
                {
                    "loc": ["body", "grid", "stiffness"],
                    "field": "grid.stiffness",
                    "type": "sweep",
                    "msg": "in the cell stiffness=1e+09: filters' compliant model is unstable …",
                }
            ],
            "Invalid grid.",
        ),
        429: _json("4 sweeps are queued or running and the limit is 4 (CSFILTER_MAX_SWEEPS); retry later", "Busy."),
    },
)
async def submit_sweep(request: Request, sweeps: Sweeps) -> Response:
    """Validate the grid (every cell, before any runs), then run its cells on the cluster; cells
    already in the server's cell cache (`CSFILTER_SWEEP_DIR`) are not recomputed."""
    settings = sweeps.settings
    try:
        ctype = request.headers.get("content-type", "application/json").split(";")[0].strip().lower()
        if ctype not in ("application/json", "") and not ctype.endswith("+json"):
            raise ApiError(415, f"unsupported Content-Type {ctype!r}: send application/json (a grid)")
        raw = await read_body(request, settings.max_body_bytes, "json")
        # a small body may still ask for 10,000 cells, each validated: always in the validator
        grid = await VALIDATOR.run(grid_from_json, raw, settings)
        try:
            token = owner.token_for(request)
            run = sweeps.submit(grid, owner.digest(token))
        except ServerBusy as e:
            raise busy(e) from None
    except ApiError as e:
        return error_response(e)
    except ClientGone:
        return Response(status_code=400)  # the client left before its body was read: nobody reads this
    # the owner token, answered once: cancelling the sweep or deleting its results needs it
    return JSONResponse(
        {**sweeps.status(run), "owner_token": token},
        202,
        headers={"Location": f"/api/sweeps/{run.id}", "X-Sweep-Id": run.id, owner.HEADER: token},
    )


@router.get(
    "/sweeps",
    summary="Your recent sweeps, newest first",
    openapi_extra={"parameters": [owner.openapi_header("list the sweeps created with this token", required=False)]},
)
def list_sweeps(
    request: Request,
    sweeps: Sweeps,
    limit: Annotated[int, Query(ge=1, le=1000, description="at most this many")] = 50,
) -> dict[str, Any]:
    """The sweeps created with the owner token sent in `X-Owner-Token` (none without one: the
    list is not public), and the limits."""
    token = owner.presented(request)
    mine = sweeps.recent(limit, owner.digest(token)) if token else []
    return {
        "sweeps": [sweeps.status(s) for s in mine],
        "limits": {"max_sweep_cells": sweeps.settings.max_sweep_cells, "max_sweeps": sweeps.settings.max_sweeps},
    }


def _unknown(sweep_id: str) -> ApiError:
    return ApiError(404, f"unknown sweep id {sweep_id!r}")


@router.get(
    "/sweeps/{sweep_id}",
    summary="Status of a sweep: cells done, progress, ETA",
    responses={404: _json("unknown sweep id '…'", "No such sweep.")},
)
def get_sweep(sweep_id: SweepId, sweeps: Sweeps) -> Response:
    run = sweeps.get(sweep_id)
    if run is None:
        return error_response(_unknown(sweep_id))
    return JSONResponse(sweeps.status(run))


@router.get(
    "/sweeps/{sweep_id}/results",
    summary="The sweep's tidy table, as JSON or CSV",
    responses={
        200: {
            "description": "One row per cell and filter/model pair; each metric's mean, std, p10, p50, p90 "
            "and n over the cell's trials.",
            "content": {
                "application/json": {
                    "example": {"complete": True, "columns": ["cell", "…"], "rows": [{"cell": 0, "…": "…"}]}
                },
                "text/csv": {"example": "cell,input_noise,ft_bias,filter,model,…\n0,0.25,0,nipf,…\n"},
            },
        },
        404: _json("unknown sweep id '…'", "No such sweep."),
        410: _json("the result expired …", "Expired."),
    },
)
def get_results(
    sweep_id: SweepId,
    request: Request,
    sweeps: Sweeps,
    format: Annotated[str | None, Query(pattern="^(json|csv)$", description="json or csv")] = None,
) -> Response:
    run = sweeps.get(sweep_id)
    if run is None:
        return error_response(_unknown(sweep_id))
    if run.status == "expired":
        return error_response(ApiError(410, run.reason or "the result expired"))
    fmt = format or ("csv" if "text/csv" in (request.headers.get("accept") or "") else "json")
    rows = sweeps.rows(run)
    columns = S.table_columns(run.grid)
    if fmt == "csv":
        return Response(
            S.write_csv(rows, columns),
            media_type="text/csv; charset=utf-8",
            headers={"Content-Disposition": f'attachment; filename="csfilter-sweep-{run.id}.csv"'},
        )
    return JSONResponse(
        {
            "id": run.id,
            "status": run.status,
            "complete": run.status == "done",
            "grid": run.grid.to_dict(),
            "axes": run.grid.describe()["axes"],
            "columns": columns,
            "rows": rows,
        }
    )


@router.delete(
    "/sweeps/{sweep_id}",
    summary="Cancel a sweep",
    responses={
        403: _json(owner.refusal("cancelling a sweep"), "No or another X-Owner-Token."),
        404: _json("unknown sweep id '…'", "No such sweep."),
        409: _json("the sweep is already done; there is nothing to cancel", "Finished."),
    },
    openapi_extra={"parameters": [_TOKEN]},
)
async def cancel_sweep(sweep_id: SweepId, request: Request, sweeps: Sweeps) -> Response:
    """Needs the sweep's owner token (`X-Owner-Token`). Cells not started are dropped; running
    ones stop at their next block. Answers once the sweep has stopped, with its final status
    (cells done so far stay in the results)."""
    run: SweepRun | None = sweeps.get(sweep_id)
    if run is None:
        return error_response(_unknown(sweep_id))
    try:
        owner.check(request, run.owner, "cancelling a sweep")
    except ApiError as e:
        return error_response(e)
    if run.terminal and run.status != "cancelled":
        return error_response(ApiError(409, f"the sweep is already {run.status}; there is nothing to cancel"))
    sweeps.cancel(run)
    await asyncio.to_thread(run.stopped.wait, sweeps.settings.cancel_grace_s + 10.0)
    return JSONResponse(sweeps.status(run))


@router.delete(
    "/sweeps/{sweep_id}/results",
    summary="Delete a finished sweep's table",
    responses={
        403: _json(owner.refusal("deleting a sweep's results"), "No or another X-Owner-Token."),
        404: _json("unknown sweep id '…'", "No such sweep."),
        409: _json("the sweep is running; cancel it (DELETE /api/sweeps/{id}) rather", "Not finished."),
    },
    openapi_extra={"parameters": [_TOKEN]},
)
def delete_results(sweep_id: SweepId, request: Request, sweeps: Sweeps) -> Response:
    """Needs the sweep's owner token. Frees its table from the server's store at once; the
    sweep's record stays, `expired`."""
    run = sweeps.get(sweep_id)
    if run is None:
        return error_response(_unknown(sweep_id))
    try:
        owner.check(request, run.owner, "deleting a sweep's results")
    except ApiError as e:
        return error_response(e)
    if not run.terminal:
        return error_response(ApiError(409, f"the sweep is {run.status}; cancel it (DELETE /api/sweeps/{{id}}) rather"))
    sweeps.forget_results(run)
    return JSONResponse(sweeps.status(run))
