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
  /api/runs/{id}`` cancels (answers once the job has stopped, within ``CSFILTER_CANCEL_GRACE_S``).
  ``GET /api/runs`` lists recent runs, the workers and the limits.

Errors: ``422`` (invalid body or a per-request limit) and ``413`` (body too large) carry
``{"detail": [{"loc": [...], "field": "params.mass", "msg": "...", ...}]}`` — ``loc`` is the path in
the body, ``field`` the same path dotted, and limit errors add ``limit`` and ``value``; a log error
adds ``line`` and ``column``. At most ``MAX_ERRORS`` (50) items are listed, then one
``{"type": "too_many_errors", "count": N}``. Other errors (404, 406, 409, 410, 415, 429, and the
400/403 of :mod:`app.security`) carry ``{"detail": "..."}``. Bodies are parsed and validated on a
thread (large ones on one dedicated thread), never on the event loop.

The route handlers are thin: body parsing and validation here, jobs in :mod:`app.jobs`, limits in
:mod:`app.settings`. The request schema the OpenAPI document shows is generated from the
parameter schema (:mod:`app.api.schema`), never written here.
"""

from __future__ import annotations

import asyncio
import dataclasses
import io
import json
import logging
import math
import re
import time
from collections.abc import AsyncIterator, Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from typing import Annotated, Any, TypeVar

from fastapi import APIRouter, Depends, FastAPI, Path, Query, Request
from fastapi.responses import JSONResponse, Response
from starlette.datastructures import UploadFile
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from csfilter.params import (
    MAX_ERRORS,
    ConfigError,
    RunConfig,
)
from csfilter.scenario import LogFormatError, Trajectory, load_log, log_config, log_wall_defaults

from ..jobs import JobManager, ServerBusy, check_limits, estimate
from ..security import unsupported_media_type
from ..settings import Settings
from .schema import run_config_schema

__all__ = ["lifespan", "router", "run_config_schema"]

router = APIRouter(tags=["runs"])
log = logging.getLogger("csfilter.api")
T = TypeVar("T")


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Start the job system (settings from ``CSFILTER_*``: an embedded Dask cluster, or the
    scheduler of ``CSFILTER_SCHEDULER``) and stop it at shutdown."""
    manager = JobManager(Settings.from_env())
    manager.announce = _announce
    await manager.start()
    app.state.jobs = manager
    try:
        yield
    finally:
        await manager.stop()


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


# --------------------------------------------------------------------------- errors
class ApiError(Exception):
    """An error answered as ``{"detail": ...}`` with ``status``."""

    def __init__(self, status: int, detail: Any, headers: dict[str, str] | None = None):
        self.status = status
        self.detail = detail
        self.headers = headers


def error_response(exc: ApiError) -> JSONResponse:
    return JSONResponse({"detail": exc.detail}, status_code=exc.status, headers=exc.headers)


def _item(loc: list[str | int], msg: str, **extra: Any) -> dict[str, Any]:
    loc = [_short(part) for part in loc]
    return {"loc": ["body", *loc], "field": _dotted(loc), "msg": msg, **extra}


def _short(part: str | int, limit: int = 200) -> str | int:
    """A path part as shown: a key of a megabyte is named by its start, not echoed whole."""
    if isinstance(part, str) and len(part) > limit:
        return f"{part[: limit // 2]}…({len(part)} characters)"
    return part


def _dotted(loc: list[str | int]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _loc(path: str) -> list[str | int]:
    """``params.mass`` → ["params", "mass"]; ``filters[2]`` → ["filters", 2]; "" → []."""
    out: list[str | int] = []
    for name, index in re.findall(r"([^.\[\]]+)|\[(\d+)\]", path):
        out.append(int(index) if index else name)
    return out


def _config_errors(e: ConfigError, prefix: list[str | int]) -> ApiError:
    items = [_item([*prefix, *_loc(path)], msg, type="config") for path, msg in e.errors]
    if e.omitted:
        items.append(_more(prefix, e.omitted))
    return ApiError(422, items)


# --------------------------------------------------------------------------- body parsing
MAX_DEPTH = 64
"""Deepest nesting a body may have. A run config nests two levels (``params`` → a value); a
much deeper body is refused with the path where it goes too deep, and checked without recursion."""
HEAVY_BYTES = 64 << 10
"""Bodies above this size are parsed and validated on one dedicated thread, one at a time.

All body work runs off the event loop, but Python threads share one interpreter lock: four
threads each validating a megabyte would leave the event loop a fifth of it, and every other
request (``/api/schema``, the live dashboard) would wait. Small bodies take a millisecond and
run side by side; large ones queue for the one thread, so the loop always gets half."""
MAX_INT_DIGITS = 4300
"""Longest integer read (Python's own limit for turning text into an int, a guard against the
quadratic cost of converting longer ones). Every integer of the config is far shorter."""

_YIELD_EVERY = 2000  # values walked between two offers of the interpreter lock (a fraction of a millisecond of work)
_SURROGATE = re.compile("[\ud800-\udfff]")


class _Invalid:
    """A JSON value the strict parser refuses; the walk reports it with its path."""

    def __init__(self, msg: str, type: str):
        self.msg = msg
        self.type = type


class _Object(dict[str, Any]):
    duplicates: list[str] = []  # noqa: RUF012 (replaced, never mutated, when an object has duplicates)


def _pairs(pairs: list[tuple[str, Any]]) -> _Object:
    obj = _Object(pairs)
    if len(obj) != len(pairs):  # only then look for which keys repeat
        seen: set[str] = set()
        obj.duplicates = []
        for k, _ in pairs:
            if k in seen:
                obj.duplicates.append(k)
            seen.add(k)
    return obj


def _int(text: str) -> int | _Invalid:
    digits = len(text) - text.startswith("-")
    if digits > MAX_INT_DIGITS:
        return _Invalid(
            f"an integer of {digits} digits is too long to read (at most {MAX_INT_DIGITS} digits)", "number_too_long"
        )
    return int(text)


# One object per constant, not one per occurrence: a body can hold 250 000 NaNs.
_CONSTANTS = {
    c: _Invalid(f"{c} is not allowed: JSON numbers must be finite", "finite_number")
    for c in ("NaN", "Infinity", "-Infinity")
}
_OVERFLOW = _Invalid(
    "the number is too large for a 64-bit float (it reads as infinity): JSON numbers must be finite", "finite_number"
)


def _printable(key: str) -> str:
    """``key`` with lone surrogates written as ``\\udXXX`` (they cannot be encoded in an answer)."""
    return key.encode("utf-8", "backslashreplace").decode("utf-8") if _SURROGATE.search(key) else key


def parse_json(raw: bytes | str, prefix: list[str | int]) -> Any:
    """Strict JSON: NaN, ±Infinity, overflowing numbers, integers of more than ``MAX_INT_DIGITS``
    digits, duplicate keys, lone UTF-16 surrogates (in keys or strings) and nesting deeper than
    ``MAX_DEPTH`` are errors with their path (at most ``MAX_ERRORS`` listed, the rest counted)."""
    try:
        text = raw.decode("utf-8") if isinstance(raw, bytes) else raw
    except UnicodeDecodeError as e:
        raise ApiError(
            422, [_item(prefix, f"the body is not UTF-8 text ({e.reason} at byte {e.start})", type="json_invalid")]
        ) from None
    try:
        obj = json.loads(text, parse_constant=_CONSTANTS.__getitem__, parse_int=_int, object_pairs_hook=_pairs)
    except json.JSONDecodeError as e:
        raise ApiError(
            422, [_item(prefix, f"invalid JSON at line {e.lineno}, column {e.colno}: {e.msg}", type="json_invalid")]
        ) from None
    except RecursionError:
        raise ApiError(
            422,
            [
                _item(
                    prefix,
                    f"invalid JSON: nested too deeply to read (a body may nest at most {MAX_DEPTH} levels)",
                    type="json_too_deep",
                )
            ],
        ) from None
    problems = _problems(obj, prefix)
    if problems:
        raise ApiError(422, problems)
    return obj


_KEY_SURROGATE = "the key holds a lone UTF-16 surrogate (\\ud800–\\udfff), which is not Unicode text"
_STR_SURROGATE = "the string holds a lone UTF-16 surrogate (\\ud800–\\udfff), which is not Unicode text"
_TOO_DEEP = f"nested deeper than {MAX_DEPTH} levels; a run config nests at most 2 (params → a value)"


def _problems(obj: Any, prefix: list[str | int]) -> list[dict[str, Any]]:
    """Every refused value of a parsed body, in document order, without recursion.

    A depth-first walk with a stack of (iterator over a container's children, node, depth); a
    node is ``(parent node, key)``, so a path is only built for a value that is reported. Scalars
    are checked where their container is read (a million-item list costs one pass of cheap type
    tests); past ``MAX_ERRORS`` problems are only counted."""
    problems: list[dict[str, Any]] = []
    omitted = 0

    def report(node: Any, msg: str, type: str) -> None:
        nonlocal omitted
        if len(problems) >= MAX_ERRORS:
            omitted += 1
            return
        loc: list[str | int] = []
        while node is not None:
            node, key = node
            loc.append(key)
        problems.append(_item([*prefix, *reversed(loc)], msg, type=type))

    def children(v: Any, node: Any) -> Any:
        if isinstance(v, dict):
            for k in getattr(v, "duplicates", ()):
                report((node, _printable(k)), "duplicate key", "duplicate_key")
            return iter(v.items())
        return enumerate(v)

    # a bare scalar body is checked as the one child, with no path part (key None), of a pseudo-root
    root = children(obj, None) if isinstance(obj, (dict, list)) else iter([(None, obj)])
    stack: list[tuple[Any, Any, int]] = [(root, None, 0)]
    seen = 0
    while stack:
        it, node, depth = stack[-1]
        for key, x in it:
            seen += 1
            if not seen % _YIELD_EVERY:
                time.sleep(0)  # let the event loop thread have the interpreter lock now (see HEAVY_BYTES)
            if type(key) is str and not key.isascii() and _SURROGATE.search(key):
                report((node, _printable(key)), _KEY_SURROGATE, "unicode")
                continue
            child = node if key is None else (node, key)
            t = type(x)
            if x is None or t is int or t is bool:
                continue
            if t is float:
                if x - x != 0.0:  # infinity: a literal like 1e400 (NaN literals arrive as _Invalid)
                    report(child, _OVERFLOW.msg, _OVERFLOW.type)
            elif t is str:
                if not x.isascii() and _SURROGATE.search(x):
                    report(child, _STR_SURROGATE, "unicode")
            elif t is _Invalid:
                report(child, x.msg, x.type)
            elif isinstance(x, (dict, list)):
                if depth + 1 >= MAX_DEPTH:
                    report(child, _TOO_DEEP, "json_too_deep")
                elif x:
                    stack.append((children(x, child), child, depth + 1))
                    break  # walk into it; this container's iterator resumes afterwards
        else:
            stack.pop()
    if omitted:
        problems.append(_more(prefix, omitted))
    return problems


def _more(prefix: list[str | int], omitted: int) -> dict[str, Any]:
    return _item(
        prefix,
        f"{omitted} more problem(s) not listed (only the first {MAX_ERRORS} are)",
        type="too_many_errors",
        count=omitted,
    )


async def read_body(request: Request, limit: int, what: str) -> bytes:
    """The whole body, at most ``limit`` bytes, else 413 (after draining a moderate excess so the
    client can read the answer instead of a reset connection)."""
    declared = request.headers.get("content-length")
    drain_cap = max(8 * limit, 64 << 20)
    if declared is not None and declared.isdigit() and int(declared) > drain_cap:
        raise _too_large(what, limit, int(declared))
    buf = bytearray()
    total = 0
    try:
        async for chunk in request.stream():
            total += len(chunk)
            if total <= limit:
                buf += chunk
            elif total > drain_cap:
                break
    except ClientDisconnect:
        raise _Gone(total) from None
    if total > limit:
        raise _too_large(what, limit, int(declared) if declared and declared.isdigit() else total)
    return bytes(buf)


class _Gone(Exception):
    """The client went away before its body was read: there is no one to answer."""

    def __init__(self, received: int):
        self.received = received


def _too_large(what: str, limit: int, value: int) -> ApiError:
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


async def parse_upload(request: Request, raw: bytes, settings: Settings) -> tuple[str | bytes, Trajectory]:
    """multipart/form-data: ``log`` (CSV file, required) and ``config`` (JSON text, optional), each
    once. Returns the config's text (``{}`` when absent) and the log read as a trajectory."""
    request._body = raw  # the limit was enforced while reading; let starlette parse from memory
    return await off_loop(len(raw), _read_upload, request, settings)


def _read_upload(request: Request, settings: Settings) -> tuple[str | bytes, Trajectory]:
    """The whole upload, on a worker thread: splitting a large multipart body and reading the CSV
    are long pure-Python work that would stall the event loop; the form is parsed from the body
    already in memory."""

    async def parse() -> Any:
        return await request.form(max_files=2, max_fields=4, max_part_size=settings.max_body_bytes)

    try:
        form = asyncio.run(parse())
    except StarletteHTTPException as e:
        raise ApiError(422, [_item([], f"malformed multipart body: {e.detail}", type="multipart")]) from None
    try:
        return _read_form(form)
    finally:
        for value in form.values():
            if isinstance(value, UploadFile):
                value.file.close()


def _read_form(form: Any) -> tuple[str | bytes, Trajectory]:
    errors = [
        _item(
            [_printable(k)],
            "unknown form field; expected 'log' (a CSV file) and optionally 'config' (JSON)",
            type="unknown_field",
        )
        for k in dict.fromkeys(form.keys())
        if k not in ("log", "config")
    ]
    errors += [
        _item([k], f"{n} '{k}' parts; send it once", type="duplicate_field")
        for k in ("log", "config")
        if (n := len(form.getlist(k))) > 1
    ]
    if errors:
        raise ApiError(422, errors)
    config: str | bytes = "{}"
    if "config" in form:
        cfg = form["config"]
        config = cfg.file.read() if isinstance(cfg, UploadFile) else cfg
    log = form.get("log")
    if log is None:
        raise ApiError(422, [_item(["log"], "missing: upload the CSV log as the form field 'log'", type="missing")])
    content = log.file.read() if isinstance(log, UploadFile) else log.encode()
    name = _safe_name(log.filename) if isinstance(log, UploadFile) else "upload"
    try:
        text = content.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise ApiError(
            422, [_item(["log"], f"the log is not UTF-8 text ({e.reason} at byte {e.start})", type="log_format")]
        ) from None
    try:
        traj = load_log(io.StringIO(text))
    except LogFormatError as e:
        raise ApiError(422, [_item(["log"], str(e), type="log_format", line=e.line, column=e.column)]) from None
    return config, dataclasses.replace(traj, source=f"log: {name}")


_heavy: ThreadPoolExecutor | None = None


async def off_loop(size: int, fn: Callable[..., T], *args: Any) -> T:
    """``fn(*args)`` on a thread: the shared pool for a small input, the one heavy-body thread
    (:data:`HEAVY_BYTES`) for a large one."""
    global _heavy
    if size <= HEAVY_BYTES:
        return await asyncio.to_thread(fn, *args)
    if _heavy is None:
        _heavy = ThreadPoolExecutor(max_workers=1, thread_name_prefix="csfilter-body")
    return await asyncio.get_running_loop().run_in_executor(_heavy, fn, *args)


def config_from_json(raw: bytes | str, prefix: list[str | int], trajectory: Trajectory | None = None) -> RunConfig:
    """Strict JSON, then the one validation (``RunConfig.from_dict``); ApiError 422 naming each field.

    With a log's ``trajectory``, a config that does not say where the wall is gets it estimated
    from a prior around the log's furthest position first (``log_wall_defaults``), as
    ``csfilter run --log`` does.

    The route runs it on a worker thread: its work grows with the body (up to the body limit),
    and on the event loop it would hold up every other request meanwhile. A fresh thread also
    starts with an empty stack, so the JSON reader takes nesting down to ~990 levels, and the
    depth check, not a RecursionError, names the field."""
    data = parse_json(raw, prefix)
    if trajectory is not None:
        data, _ = log_wall_defaults(data, trajectory)
    try:
        return RunConfig.from_dict(data)
    except ConfigError as e:
        raise _config_errors(e, prefix) from None


def _safe_name(filename: str | None) -> str:
    base = re.split(r"[\\/]", filename or "upload")[-1]
    return re.sub(r"[^\w.\- ]", "_", base)[:100] or "upload"


def _log_config(cfg: RunConfig, traj: Trajectory) -> RunConfig:
    """The config as the engine runs it on ``traj`` (one trial; the log's time step and length),
    validated here so that a log the parameters cannot take is a 422, not a failed job."""
    try:
        return log_config(cfg, traj)
    except ConfigError as e:
        raise _config_errors(e, ["config"]) from None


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


def _json(example: Any, description: str) -> dict[str, Any]:
    return {"description": description, "content": {"application/json": {"example": example}}}


_POST_OPENAPI: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {
                "schema": run_config_schema(),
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


# --------------------------------------------------------------------------- routes
@router.post(
    "/runs",
    summary="Submit a run (JSON config, or a CSV log upload)",
    status_code=200,
    openapi_extra=_POST_OPENAPI,
    responses={
        200: _json(
            _EXAMPLE_RESULT, "Small run: the result (as GET /api/runs/{id}/result), with Location and X-Run-Id headers."
        ),
        202: _json(
            {"id": _EXAMPLE_STATUS["id"], "status": "queued", "links": _EXAMPLE_STATUS["links"]},
            "Large run accepted: poll the Location.",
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
        if trajectory is not None:
            cfg = _log_config(cfg, trajectory)
            est = estimate(cfg, trajectory.steps, trajectory.trials)
        else:
            est = estimate(cfg)
        over = check_limits(est, settings)
        if over:
            raise ApiError(
                422, [dict(e.to_dict(), loc=["body", *prefix, *e.loc], field=_dotted([*prefix, *e.loc])) for e in over]
            )
        small = est.work <= settings.sync_work and not background
        try:
            job = manager.submit(
                cfg,
                est,
                trajectory=trajectory,
                source=trajectory.source if trajectory is not None else "simulated",
                priority=small,
            )
        except ServerBusy as e:
            raise ApiError(429, str(e), headers={"Retry-After": str(math.ceil(e.retry_after))}) from None
    except ApiError as e:
        return error_response(e)
    except _Gone as e:
        log.info("POST /api/runs: the client disconnected after sending %d bytes of its body", e.received)
        return Response(status_code=400)  # nobody reads it
    links = {"Location": f"/api/runs/{job.id}", "X-Run-Id": job.id}
    if small and await manager.wait(job, settings.sync_timeout_s):
        body, _ = manager.result(job)
        if job.status == "done" and body is not None:
            return Response(
                body,
                200,
                media_type="application/json",
                headers={**links, "Content-Location": f"/api/runs/{job.id}/result"},
            )
        if job.status == "failed":
            return JSONResponse({"detail": f"the run failed: {job.reason}", "id": job.id}, 500, headers=links)
        return JSONResponse(manager.status(job), 409, headers=links)
    return JSONResponse(manager.status(job), 202, headers=links)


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
            "Newest first.",
        )
    },
)
def list_runs(
    manager: Manager,
    limit: Annotated[int, Query(ge=1, le=1000, description="at most this many runs, newest first")] = 50,
) -> dict[str, Any]:
    """Recent runs newest first (each as GET /api/runs/{id} without its config), the worker pool,
    the result store and every limit in force."""
    return {
        "runs": [manager.status(j) for j in manager.recent(limit)],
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
        404: _json("unknown run id '…'", "No such run."),
        409: _json("the run is already done; there is nothing to cancel", "Already finished."),
    },
)
async def cancel_run(run_id: RunId, manager: Manager) -> Response:
    """Answers once the job has stopped: a running job stops at its next block (tens of ms), and a
    worker that does not stop within `cancel_grace_s` is killed and replaced. Cancelling a
    cancelled run again answers 200 (idempotent)."""
    job = manager.get(run_id)
    if job is None:
        return error_response(_unknown(run_id))
    if job.terminal and job.status != "cancelled":
        return error_response(ApiError(409, f"the run is already {job.status}; there is nothing to cancel"))
    manager.cancel(job)
    await manager.wait(job, manager.settings.cancel_grace_s + 5.0)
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
