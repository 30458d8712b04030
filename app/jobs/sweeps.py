"""Sweeps on Dask: each cell of a grid is one task; the REST sweeps' records, limits and results.

:func:`dask_executor` is the executor :func:`csfilter.sweep.run_cells` uses to run cells on a
cluster — the CLI's ``csfilter sweep``, ``reproduce --scheduler`` and the server's
``/api/sweeps`` all go through it. Cells the cache already holds are never submitted; a cell whose
worker dies is run again by Dask (``distributed.scheduler.allowed-failures``), so an interrupted
or crashed sweep loses nothing it had finished and computes nothing twice. Records are written to
the cache by the process that drives the sweep, as they arrive (atomically), so a cluster whose
workers share no file system works the same.

:class:`SweepRuns` holds the REST sweeps: one driver thread each (at most ``max_sweeps`` at once),
progress (cells done, ETA), cancellation (a ``distributed.Event`` the cells look at between
blocks, and Dask's cancel for the cells not started), and results kept in the result store.
"""

from __future__ import annotations

import contextlib
import threading
import time
import uuid
from collections.abc import Callable, Generator, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

from distributed import Event, as_completed

from csfilter import sweep as S

from ..settings import Settings
from . import tasks
from .cluster import BATCH
from .cost import ServerBusy, check_limits, estimate
from .manager import PRIORITY_CELL, TERMINAL, JobManager, _failure, _iso
from .store import Entry

__all__ = ["SweepLimit", "SweepRun", "SweepRuns", "dask_executor", "map_cells", "validate_grid"]

_RESTARTS = 3  # times a sweep runs its missing cells again after the cluster was recreated under it

Item = TypeVar("Item")


def map_cells(
    client: Any,
    task: Callable[..., Any],
    items: Sequence[Item],
    columns: Sequence[Sequence[Any]],
    keys: Sequence[str],
    *,
    priority: int = PRIORITY_CELL,
    lanes: bool = False,
    on_started: Callable[[list[Any]], None] | None = None,
    on_cancel: Callable[[], None] | None = None,
) -> Generator[tuple[Item, Any], None, None]:
    """The job system's way to run cells: ``task(columns[0][i], columns[1][i], …)`` a task per item
    on ``client``'s cluster, all in one graph update (a submit each would cost a message each),
    keyed ``keys[i]``; yields ``(items[i], its result or the exception it raised)`` as each
    finishes, results gathered in the background several at a time (a round trip each would cost
    more than a small cell). A task the cluster dropped (cancelled or lost while the loop still
    ran: a scheduler gone or restarted) yields :class:`CellLost`, so its caller can run it again.
    Leaving the loop early (an error, Ctrl-C, a cancel) calls
    ``on_cancel`` and cancels the tasks not finished; close the generator (``contextlib.closing``)
    so that this happens at once. ``csfilter sweep``'s cells (:func:`dask_executor`) and
    ``csfilter fit``'s evaluations both run through it."""
    if not items:
        return
    kwargs: dict[str, Any] = {"pure": False, "priority": priority}
    if lanes:
        kwargs["resources"] = {BATCH: 1}
    by_key = dict(zip(keys, items, strict=True))
    futures = client.map(task, *columns, key=list(keys), **kwargs)
    if on_started is not None:
        on_started(futures)
    left = set(futures)
    try:
        for fut, res in as_completed(futures, loop=client.loop, with_results=True, raise_errors=False):
            left.discard(fut)
            item = by_key[fut.key]
            if fut.status in ("cancelled", "lost"):  # the cluster dropped it (this loop cancels only on leaving)
                res = CellLost(f"its task was {fut.status} by the cluster")
            fut.release()
            yield item, res
    finally:
        if left:
            with contextlib.suppress(Exception):
                if on_cancel is not None:
                    on_cancel()
                client.cancel(list(left))


def dask_executor(
    client: Any,
    *,
    group_id: str | None = None,
    lanes: bool = False,
    priority: int = PRIORITY_CELL,
    on_started: Callable[[list[Any]], None] | None = None,
) -> S.Executor:
    """An executor for :func:`csfilter.sweep.run_cells`: every cell a task on ``client``'s cluster
    (:func:`map_cells`), results yielded as they finish. Leaving the loop early (an error, Ctrl-C,
    a cancel) cancels the cells not finished: Dask drops those not started and the running ones
    stop at their next block (they look at the ``distributed.Event`` named after ``group_id``)."""
    gid = group_id or uuid.uuid4().hex

    def stop_running() -> None:
        Event(tasks.cancel_event_name(gid), client=client).set()

    def execute(cells: Sequence[S.Cell]) -> Iterator[tuple[S.Cell, dict[str, Any] | BaseException]]:
        if not cells:
            return
        keys = [f"csfilter-cell-{gid}-{c.index}-{c.key[:16]}" for c in cells]
        columns: list[Sequence[Any]] = [
            [gid] * len(cells),
            [c.config for c in cells],
            [c.count_distinct for c in cells],
            [c.keep_traces for c in cells],
        ]
        running = map_cells(
            client,
            tasks.run_cell,
            cells,
            columns,
            keys,
            priority=priority,
            lanes=lanes,
            on_started=on_started,
            on_cancel=stop_running,
        )
        try:
            with contextlib.closing(running):
                for cell, res in running:
                    out: dict[str, Any] | BaseException
                    if isinstance(res, CellLost):  # run again by the sweep (see _RESTARTS)
                        out = res
                    elif isinstance(res, BaseException):  # the cell's task failed, its workers kept dying, or cancelled
                        out = RuntimeError(_failure(res)[1])
                    elif isinstance(res, dict) and "cancelled" in res:
                        out = RuntimeError(f"cancelled: {res['cancelled']}")
                    else:
                        out = res
                    yield cell, out
        finally:
            with contextlib.suppress(Exception):
                Event(tasks.cancel_event_name(gid), client=client).clear()

    return execute


class CellLost(RuntimeError):
    """A cell whose task the cluster dropped (a scheduler gone or restarted): run it again."""


def validate_grid(doc: Any, settings: Settings) -> S.Grid:
    """The grid of ``doc`` within the server's limits (every cell validated, the largest against
    the per-request limits, the whole against the server's budget), or
    :class:`~csfilter.params.ConfigError` / :class:`SweepLimit`. Its work grows with the cells, not
    with the body: the API runs it in its validator."""
    grid = S.parse_grid(doc, max_cells=settings.max_sweep_cells)
    errors: list[tuple[str, str]] = []
    worst = max(grid.cells, key=lambda c: c.work)
    for e in check_limits(estimate(worst.config), settings):
        errors.append((".".join(e.loc), f"the cell {_coords(worst)}: {e.msg}"))
    if grid.work > settings.max_server_work:
        errors.append(
            (
                "grid",
                f"the sweep's work is {grid.work:.4g} particle-steps, more than the server's whole "
                f"budget of {settings.max_server_work:.4g} (CSFILTER_MAX_SERVER_WORK); run it "
                "with `csfilter sweep` on a cluster",
            )
        )
    if errors:
        raise SweepLimit(errors)
    return grid


class SweepLimit(Exception):
    """A sweep the server can never run (a 422): too many cells, or a cell over a per-run limit."""

    def __init__(self, errors: list[tuple[str, str]]):
        super().__init__("; ".join(m for _, m in errors))
        self.errors = errors


@dataclass(eq=False)
class SweepRun:
    """One REST sweep (mutable; guarded by the job manager's lock)."""

    id: str
    grid: S.Grid
    owner: str | None = None  # the SHA-256 of its owner token (app.api.owner): who may cancel it
    status: str = "queued"
    created: float = field(default_factory=time.time)
    started: float | None = None
    finished: float | None = None
    reason: str | None = None
    metrics: list[dict[str, Any] | None] = field(default_factory=list)  # per cell: its summaries
    errors: dict[int, str] = field(default_factory=dict)
    cached: int = 0
    done: int = 0
    result_bytes: int = 0
    cancel_requested: bool = False
    fail_reason: str | None = None  # set when it is stopped because no worker could run its cells
    restart: str | None = None  # set when the cluster was recreated under it: its missing cells run again
    futures: list[Any] = field(default_factory=list)
    stopped: threading.Event = field(default_factory=threading.Event)
    _t_start: float = 0.0

    @property
    def terminal(self) -> bool:
        return self.status in TERMINAL

    @property
    def remaining_work(self) -> float:
        if self.terminal:
            return 0.0
        return float(sum(c.work for c, m in zip(self.grid.cells, self.metrics, strict=True) if m is None))

    def drop_result(self, reason: str) -> None:
        self.metrics = [None] * len(self.grid.cells)
        self.result_bytes = 0
        self.status = "expired"
        self.reason = reason


class SweepRuns:
    """The REST sweeps of one server, on the job manager's cluster, lock and result store."""

    def __init__(self, manager: JobManager):
        self.manager = manager
        self.settings: Settings = manager.settings
        self._sweeps: dict[str, SweepRun] = {}
        self._threads: list[threading.Thread] = []
        manager.sweeps = self
        manager.work_providers.append(self._pending_work)

    @property
    def _lock(self) -> Any:
        return self.manager._lock

    def entries(self) -> list[SweepRun]:
        return list(self._sweeps.values())

    def _pending_work(self) -> float:
        with self._lock:
            return sum(s.remaining_work for s in self._sweeps.values())

    # ------------------------------------------------------------------ submission
    def validate(self, doc: Any) -> S.Grid:
        """The grid of ``doc``, or :class:`~csfilter.params.ConfigError` / :class:`SweepLimit`."""
        return validate_grid(doc, self.settings)

    def submit(self, grid: S.Grid, owner: str | None = None) -> SweepRun:
        """Start a validated sweep, owned by the holder of the token whose digest is ``owner``.
        Raises :class:`~app.jobs.cost.ServerBusy`."""
        cache = S.CellCache(self.settings.sweep_dir) if self.settings.sweep_dir else None
        with self._lock:
            if self.manager._stopping:
                raise ServerBusy("the server is shutting down", 5.0)
            self.manager.store.sweep(self._sweeps.values())
            live = sum(1 for s in self._sweeps.values() if not s.terminal)
            if live >= self.settings.max_sweeps:
                raise ServerBusy(
                    f"{live} sweeps are queued or running and the limit is {self.settings.max_sweeps} "
                    "(CSFILTER_MAX_SWEEPS); retry later",
                    10.0,
                )
        self.manager.check_budget(grid.work, "this sweep")
        run = SweepRun(uuid.uuid4().hex, grid, owner, metrics=[None] * len(grid.cells))
        with self._lock:
            self._sweeps[run.id] = run
            self._prune()
        t = threading.Thread(target=self._drive, args=(run, cache), name=f"csfilter-sweep-{run.id[:8]}", daemon=True)
        self._threads.append(t)
        t.start()
        return run

    def _prune(self) -> None:
        finished = [s for s in self._sweeps.values() if s.terminal]
        for s in finished[: max(0, len(self._sweeps) - self.settings.max_runs)]:
            self.manager.store.forget(s)
            del self._sweeps[s.id]

    def _drive(self, run: SweepRun, cache: S.CellCache | None) -> None:
        m = self.manager
        attempt = 0
        try:
            for _ in range(1 + _RESTARTS):
                self._wait_for_cluster()
                with self._lock:
                    if run.terminal:
                        return
                    if run.started is None:
                        run.status, run.started, run._t_start = "running", time.time(), time.monotonic()
                    run.restart = None
                    lanes = m._lanes
                    cells = [c for c in run.grid.cells if run.metrics[c.index] is None]
                    for c in cells:
                        run.errors.pop(c.index, None)
                self._run(run, cells, cache, lanes)
                with self._lock:
                    if run.restart is None or run.cancel_requested:
                        break
                    attempt += 1
                time.sleep(min(10.0, 2.0 * attempt))  # a cluster that drops cells again and again is not hammered
            with self._lock:
                run.futures = []
                if run.terminal:
                    return
                if run.restart is not None and not run.cancel_requested:  # dropped on every attempt
                    for c in run.grid.cells:
                        if run.metrics[c.index] is None and c.index not in run.errors:
                            run.errors[c.index] = f"{run.restart}, on each of {_RESTARTS + 1} attempts"
                total = len(run.grid.cells)
                if run.fail_reason is not None:
                    self._finish(run, "failed", f"{run.fail_reason} ({run.done} of {total} cells were done)", keep=True)
                elif run.cancel_requested:
                    self._finish(run, "cancelled", f"cancelled after {run.done} of {total} cells", keep=True)
                elif run.errors:
                    first = next(iter(run.errors.items()))
                    self._finish(
                        run,
                        "failed",
                        f"{len(run.errors)} of {total} cells failed; the first, "
                        f"{_coords(run.grid.cells[first[0]])}: {first[1]}",
                        keep=True,
                    )
                else:
                    self._finish(run, "done", None, keep=True)
        except Exception as e:
            with self._lock:
                if not run.terminal:
                    self._finish(run, "failed", f"{type(e).__name__}: {e}")
        finally:
            run.stopped.set()

    def _wait_for_cluster(self) -> None:
        """Until the job manager's cluster is up (it may be starting, or being recreated)."""
        m = self.manager
        while not m.ready and not m._stopping and m._start_error is None:
            time.sleep(0.05)
        if m._start_error is not None:
            raise RuntimeError(m._start_error)

    def _run(self, run: SweepRun, cells: list[S.Cell], cache: S.CellCache | None, lanes: bool) -> None:
        def on_record(cell: S.Cell, rec: dict[str, Any] | None, err: str | None, cached: bool) -> None:
            with self._lock:
                if rec is not None:
                    run.metrics[cell.index] = rec["metrics"]
                    run.done += 1
                    run.cached += int(cached)
                elif err is not None and err.startswith(f"{CellLost.__name__}:") and not run.cancel_requested:
                    run.restart = run.restart or f"the cluster dropped cells ({err.split(': ', 1)[-1]})"
                elif err is not None:
                    run.errors[cell.index] = err

        def on_started(futures: list[Any]) -> None:
            with self._lock:
                run.futures = futures

        execute = dask_executor(self.manager.client, group_id=run.id, lanes=lanes, on_started=on_started)
        S.run_cells(cells, execute=execute, cache=cache, on_record=on_record)

    def interrupt(self, why: str) -> None:
        """The cluster is being recreated: the cells in flight are dropped (their futures belong to
        the old cluster) and every running sweep runs its missing cells again on the new one."""
        with self._lock:
            live = [s for s in self._sweeps.values() if not s.terminal]
            for s in live:
                s.restart = why
            futures = [f for s in live for f in s.futures]
        if futures and self.manager.cluster is not None:
            with contextlib.suppress(Exception):
                self.manager.client.cancel(futures, force=True)

    def fail_waiting(self, reason: str, older_than: float) -> None:
        """No worker could run the cells for the job system's deadline: stop every unfinished
        sweep older than ``older_than`` s, failed with ``reason`` (the cells done so far are kept)."""
        now = time.time()
        with self._lock:
            live = [
                s
                for s in self._sweeps.values()
                if not s.terminal and s.fail_reason is None and now - s.created > older_than
            ]
            for s in live:
                s.fail_reason = reason
        for s in live:
            self.cancel(s)

    def _finish(self, run: SweepRun, status: str, reason: str | None, *, keep: bool = False) -> None:
        run.status, run.reason, run.finished = status, reason, time.time()
        if not keep:
            return
        size = len(S.write_csv(self.rows(run), S.table_columns(run.grid)).encode())
        entries: list[Entry] = [*self.manager._jobs.values(), *self._sweeps.values()]
        if self.manager.store.admit(size, run, entries):
            run.result_bytes = size
        else:
            run.metrics = [None] * len(run.grid.cells)
            run.status = "failed"
            run.reason = (
                f"the results are {size} bytes, more than the whole result store "
                f"({self.settings.store_bytes} bytes, CSFILTER_RESULT_STORE_BYTES)"
            )

    # ------------------------------------------------------------------ queries
    def get(self, sweep_id: str) -> SweepRun | None:
        with self._lock:
            self.manager.store.sweep(self._sweeps.values())
            return self._sweeps.get(sweep_id)

    def recent(self, limit: int, owner: str | None = None) -> list[SweepRun]:
        """The newest ``limit`` sweeps (only those owned by ``owner``'s digest when given)."""
        with self._lock:
            return [s for s in reversed(self._sweeps.values()) if owner is None or s.owner == owner][:limit]

    def forget_results(self, run: SweepRun) -> None:
        """Drop a finished sweep's table now (its owner asked): the sweep is then ``expired``."""
        with self._lock:
            if run.terminal and run.status != "expired":
                self.manager.store.forget(run)
                run.drop_result("its owner deleted the results")

    def cancel(self, run: SweepRun) -> None:
        with self._lock:
            if run.terminal:
                return
            run.cancel_requested = True
            if run.status == "queued":
                if run.fail_reason is not None:
                    self._finish(run, "failed", run.fail_reason)
                else:
                    self._finish(run, "cancelled", "cancelled while queued")
            futures = list(run.futures)
        client = self.manager.client if self.manager.cluster is not None else None
        if client is not None:
            self.manager._bg(_cancel_cells, client, run.id, futures)

    def status(self, run: SweepRun) -> dict[str, Any]:
        with self._lock:
            total = len(run.grid.cells)
            computed = run.done - run.cached
            elapsed = eta = None
            if run.status == "running":
                elapsed = time.monotonic() - run._t_start
                if computed > 0:
                    eta = elapsed * (total - run.done) / computed
            elif run.started is not None and run.finished is not None:
                elapsed = run.finished - run.started
            return {
                "id": run.id,
                "name": run.grid.name,
                "status": run.status,
                "progress": round(run.done / total, 6) if total else 1.0,
                "eta_s": None if eta is None else round(eta, 3),
                "elapsed_s": None if elapsed is None else round(elapsed, 3),
                "cells": {"total": total, "done": run.done, "cached": run.cached, "failed": len(run.errors)},
                "reason": run.reason,
                "errors": [
                    {"cell": i, "coords": _jsonable(run.grid.cells[i].coords), "error": e}
                    for i, e in list(run.errors.items())[:10]
                ],
                "created_at": _iso(run.created),
                "started_at": _iso(run.started),
                "finished_at": _iso(run.finished),
                "particle_steps": run.grid.work,
                "axes": run.grid.describe()["axes"],
                "result_bytes": run.result_bytes if run.status in ("done", "failed") else None,
                "links": {"self": f"/api/sweeps/{run.id}", "results": f"/api/sweeps/{run.id}/results"},
            }

    def rows(self, run: SweepRun) -> list[dict[str, Any]]:
        """The tidy table of the cells done so far (see :func:`csfilter.sweep.table`)."""
        with self._lock:
            recs = [None if m is None else {"metrics": m} for m in run.metrics]
        return S.table(run.grid, recs)

    async def stop(self) -> None:
        with self._lock:
            live = [s for s in self._sweeps.values() if not s.terminal]
        for s in live:
            self.cancel(s)
        for t in self._threads:
            await _join(t, 10.0)


def _cancel_cells(client: Any, run_id: str, futures: list[Any]) -> None:
    with contextlib.suppress(Exception):
        Event(tasks.cancel_event_name(run_id), client=client).set()
        if futures:
            client.cancel(futures)


async def _join(t: threading.Thread, timeout: float) -> None:
    import asyncio

    await asyncio.to_thread(t.join, timeout)


def _coords(cell: S.Cell) -> str:
    return ", ".join(f"{k}={S._label(v)}" for k, v in cell.coords.items()) or f"#{cell.index}"


def _jsonable(coords: Any) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in coords.items()}
