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
import contextlib
import dataclasses
import io
import json
import os
import re
import signal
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
    "VALIDATOR",
    "Validator",
    "config_from_json",
    "configure",
    "log_run_config",
    "off_loop",
    "parse_json",
    "parse_upload",
    "read_body",
    "read_upload",
    "safe_name",
]

T = TypeVar("T")

MAX_DEPTH = 64
"""Deepest nesting a body may have. A run config nests two levels (``params`` → a value); a
much deeper body is refused with the path where it goes too deep, and checked without recursion."""
HEAVY_BYTES = 16 << 10
"""Bodies above this size are parsed and validated in a process of their own (:class:`Validator`),
one at a time, within a CPU-time budget; smaller ones on a thread of the server.

A thread would not do for them: Python threads share one interpreter lock, and a thread that
validates a megabyte meant to produce a hundred thousand errors holds it for most of the time —
four clients posting such bodies in a loop slowed every other request (``/api/schema``, the live
dashboard) several-fold. In its own process the work shares only the CPU, which the operating
system shares fairly. A config is a few hundred bytes and is answered on a thread in a
millisecond; the dashboard's own requests never reach the threshold."""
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
    return await off_loop(len(raw), read_upload, raw, request.headers.get("content-type", ""), settings)


def read_upload(raw: bytes, content_type: str, settings: Settings) -> tuple[str | bytes, Trajectory]:
    """The whole upload, off the event loop: splitting a large multipart body and reading the CSV
    are long pure-Python work. The form is parsed from the body already in memory (its size limit
    was enforced while it was read)."""
    scope = {
        "type": "http",
        "method": "POST",
        "path": "/",
        "query_string": b"",
        "headers": [(b"content-type", content_type.encode("latin-1", "replace"))],
    }
    request = Request(scope)
    request._body = raw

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


class Validator:
    """The large bodies' own process: one body at a time, each within ``cpu_s`` of CPU time, at
    most ``queue`` waiting (then ``429``), so that no body — and no number of them — takes more
    than a fair share of the machine from the server's other requests.

    ``fn`` and its arguments are pickled to the process (a module-level function; what it raises
    must be an :class:`~app.api.errors.ApiError`). The process is started on first use and again
    after it was killed (a body over its CPU budget is answered ``422`` and its process replaced);
    it ends with the server (it is a daemon, and it also exits when its pipe closes)."""

    def __init__(self, cpu_s: float = 10.0, queue: int = 8):
        self.cpu_s = cpu_s
        self.queue = queue
        self._waiting = 0
        self._turn: asyncio.Lock | None = None
        self._thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="csfilter-validate")
        self._proc: Any = None
        self._conn: Any = None
        self.pid: int | None = None

    async def run(self, fn: Callable[..., T], *args: Any) -> T:
        if self._waiting >= self.queue:
            raise ApiError(
                429,
                f"{self._waiting} large request bodies are being validated or wait for it, the server's limit "
                "(CSFILTER_VALIDATE_QUEUE); retry in a moment",
                headers={"Retry-After": "2"},
            )
        if self._turn is None:
            self._turn = asyncio.Lock()
        self._waiting += 1
        try:
            async with self._turn:
                out: T = await asyncio.get_running_loop().run_in_executor(self._thread, self._call, fn, args)
                return out
        finally:
            self._waiting -= 1

    def _call(self, fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
        """(the validator's thread) One call in the process; kill it if it overruns its budget."""
        if self._proc is None or not self._proc.is_alive():
            self._start()
        self._conn.send((fn, args, self.cpu_s))
        # the CPU budget is enforced in the process; this is the backstop of a process that cannot
        # even be interrupted (wall time, on a machine shared with other work)
        if not self._conn.poll(max(60.0, 10 * self.cpu_s)):
            self.close()
            raise ApiError(422, [item([], _too_costly(self.cpu_s), type="too_costly")])
        try:
            ok, value = self._conn.recv()
        except (EOFError, OSError):  # the process died (out of memory, killed)
            self.close()
            raise ApiError(422, [item([], _too_costly(self.cpu_s), type="too_costly")]) from None
        if ok:
            return value
        raise value

    def _start(self) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # a fresh interpreter: the server's threads are not forked
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_validator_main, args=(child,), name="csfilter-validate", daemon=True)
        self._proc.start()
        child.close()
        self._conn, self.pid = parent, self._proc.pid

    def close(self) -> None:
        if self._proc is not None:
            with contextlib.suppress(Exception):
                self._proc.kill()
                self._proc.join(5)
        if self._conn is not None:
            with contextlib.suppress(Exception):
                self._conn.close()
        self._proc = self._conn = self.pid = None


def _too_costly(cpu_s: float) -> str:
    return (
        f"the body took more than {cpu_s:g} s of CPU time to parse and validate (CSFILTER_VALIDATE_CPU_S); "
        "a run config or a grid needs a fraction of that: send a smaller body"
    )


class _OverBudget(Exception):
    pass


def _over_budget(signum: int, frame: Any) -> None:
    raise _OverBudget


def _validator_main(conn: Any) -> None:
    """The validator process: calls until its pipe closes, each within its CPU budget (SIGPROF
    fires after that much user + system CPU time of this process)."""
    signal.signal(signal.SIGPROF, _over_budget)
    with contextlib.suppress(OSError):
        # large bodies are background work: on a busy machine the server's own requests come first
        os.nice(5)
    while True:
        try:
            fn, args, cpu_s = conn.recv()
        except (EOFError, OSError):
            return
        try:
            signal.setitimer(signal.ITIMER_PROF, cpu_s)
            try:
                result: tuple[bool, Any] = (True, fn(*args))
            finally:
                signal.setitimer(signal.ITIMER_PROF, 0)
        except _OverBudget:
            result = (False, ApiError(422, [item([], _too_costly(cpu_s), type="too_costly")]))
        except ApiError as e:
            result = (False, e)
        except BaseException as e:  # a bug: say what, not a traceback
            result = (False, ApiError(500, f"the body could not be validated: {type(e).__name__}: {e}"))
        try:
            conn.send(result)
        except (EOFError, OSError):
            return


VALIDATOR = Validator()
"""The server's validator; :func:`configure` sets its budget from the settings at start-up."""


def configure(settings: Settings) -> None:
    VALIDATOR.cpu_s = settings.validate_cpu_s
    VALIDATOR.queue = settings.validate_queue


async def off_loop(size: int, fn: Callable[..., T], *args: Any) -> T:
    """``fn(*args)`` off the event loop: on a thread for a small input, in the validator's process
    (one at a time, within its CPU budget: :data:`HEAVY_BYTES`) for a large one."""
    if size <= HEAVY_BYTES:
        return await asyncio.to_thread(fn, *args)
    return await VALIDATOR.run(fn, *args)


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
