"""Request bodies: read within a size limit, parsed as strict JSON, validated off the event loop.

What every router that takes a body shares (``/api/runs``, ``/api/sweeps``, the live session's log
upload): :func:`read_body` (the size limit, a 413 that the client can read), :func:`parse_json`
(strict JSON: NaN, infinities, overlong integers, duplicate keys, lone surrogates and deep nesting
are errors with their path), :func:`off_loop` (the work on a thread, large bodies on one thread
of their own), :func:`parse_upload` (a multipart run: a CSV ``log`` and its ``config``) and
:func:`config_from_json` (then the one validation, ``RunConfig.from_dict``). Errors are
:class:`~app.api.errors.ApiError` with the bodies of :mod:`app.api.errors`.
"""

from __future__ import annotations

import asyncio
import dataclasses
import io
import json
import re
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

from fastapi import Request
from starlette.datastructures import UploadFile
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from csfilter.params import MAX_ERRORS, ConfigError, RunConfig
from csfilter.scenario import LogFormatError, Trajectory, load_log, log_config, log_wall_defaults

from ..settings import Settings
from .errors import ApiError, ClientGone, config_errors, item, more, too_large

__all__ = [
    "HEAVY_BYTES",
    "MAX_DEPTH",
    "MAX_INT_DIGITS",
    "config_from_json",
    "log_run_config",
    "off_loop",
    "parse_json",
    "parse_upload",
    "read_body",
    "safe_name",
]

T = TypeVar("T")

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
            422, [item(prefix, f"the body is not UTF-8 text ({e.reason} at byte {e.start})", type="json_invalid")]
        ) from None
    try:
        obj = json.loads(text, parse_constant=_CONSTANTS.__getitem__, parse_int=_int, object_pairs_hook=_pairs)
    except json.JSONDecodeError as e:
        raise ApiError(
            422, [item(prefix, f"invalid JSON at line {e.lineno}, column {e.colno}: {e.msg}", type="json_invalid")]
        ) from None
    except RecursionError:
        raise ApiError(
            422,
            [
                item(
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
        problems.append(item([*prefix, *reversed(loc)], msg, type=type))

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
        problems.append(more(prefix, omitted))
    return problems


async def read_body(request: Request, limit: int, what: str) -> bytes:
    """The whole body, at most ``limit`` bytes, else 413 (after draining a moderate excess so the
    client can read the answer instead of a reset connection)."""
    declared = request.headers.get("content-length")
    drain_cap = max(8 * limit, 64 << 20)
    if declared is not None and declared.isdigit() and int(declared) > drain_cap:
        raise too_large(what, limit, int(declared))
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
        raise ClientGone(total) from None
    if total > limit:
        raise too_large(what, limit, int(declared) if declared and declared.isdigit() else total)
    return bytes(buf)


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
        raise ApiError(422, [item([], f"malformed multipart body: {e.detail}", type="multipart")]) from None
    try:
        return _read_form(form)
    finally:
        for value in form.values():
            if isinstance(value, UploadFile):
                value.file.close()


def _read_form(form: Any) -> tuple[str | bytes, Trajectory]:
    errors = [
        item(
            [_printable(k)],
            "unknown form field; expected 'log' (a CSV file) and optionally 'config' (JSON)",
            type="unknown_field",
        )
        for k in dict.fromkeys(form.keys())
        if k not in ("log", "config")
    ]
    errors += [
        item([k], f"{n} '{k}' parts; send it once", type="duplicate_field")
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
        raise ApiError(422, [item(["log"], "missing: upload the CSV log as the form field 'log'", type="missing")])
    content = log.file.read() if isinstance(log, UploadFile) else log.encode()
    name = safe_name(log.filename) if isinstance(log, UploadFile) else "upload"
    try:
        text = content.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise ApiError(
            422, [item(["log"], f"the log is not UTF-8 text ({e.reason} at byte {e.start})", type="log_format")]
        ) from None
    try:
        traj = load_log(io.StringIO(text))
    except LogFormatError as e:
        raise ApiError(422, [item(["log"], str(e), type="log_format", line=e.line, column=e.column)]) from None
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
        raise config_errors(e, prefix) from None


def safe_name(filename: str | None) -> str:
    base = re.split(r"[\\/]", filename or "upload")[-1]
    return re.sub(r"[^\w.\- ]", "_", base)[:100] or "upload"


def log_run_config(cfg: RunConfig, traj: Trajectory) -> RunConfig:
    """The config as the engine runs it on ``traj`` (one trial; the log's time step and length),
    validated here so that a log the parameters cannot take is a 422, not a failed job."""
    try:
        return log_config(cfg, traj)
    except ConfigError as e:
        raise config_errors(e, ["config"]) from None
