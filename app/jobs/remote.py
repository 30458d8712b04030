"""The cluster the engine's commands run on: ``csfilter run --scheduler`` (one run as a task) and
``csfilter reproduce --scheduler`` (its cells as tasks), registered as the ``csfilter.cluster``
entry point (:data:`CLUSTER`; see :mod:`csfilter.extensions`). The ``csfilter sweep`` command
is :mod:`app.sweep_cli`.
"""

from __future__ import annotations

import contextlib
import os
import signal
import uuid
from collections.abc import Callable, Iterator
from typing import Any

from csfilter import sweep as S
from csfilter.params import RunConfig
from csfilter.scenario import Trajectory

__all__ = ["CLUSTER", "run_remote", "scheduler_address", "sigterm_exits"]


def scheduler_address(arg: str | None) -> str | None:
    """``--scheduler`` if given, else ``CSFILTER_SCHEDULER``, else None (embedded / local)."""
    return arg or os.environ.get("CSFILTER_SCHEDULER") or None


@contextlib.contextmanager
def sigterm_exits() -> Iterator[None]:
    """SIGTERM ends the command like Ctrl-C does, through the ``finally`` blocks that stop the
    cluster's worker processes (the default action would end this process at once)."""

    def handler(signum: int, frame: Any) -> None:
        raise SystemExit(128 + signum)

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


# --------------------------------------------------------------------------- csfilter run --scheduler
def run_remote(
    address: str, config: RunConfig, trajectory: Trajectory | None, progress: Callable[[float], None] | None = None
) -> tuple[bytes, bytes | None]:
    """Run one config as a task on the cluster at ``address``: (result JSON bytes, CSV bytes or
    None). Ctrl-C or SIGTERM cancel the task (it stops at its next block)."""
    from distributed import Event

    from . import tasks
    from .cluster import ClusterError, start

    cluster = start(address, workers=0)
    client = cluster.client
    job_id = uuid.uuid4().hex

    def on_progress(event: tuple[float, dict[str, Any]]) -> None:
        msg = event[1]
        if progress is not None and isinstance(msg, dict) and msg.get("id") == job_id and "frac" in msg:
            progress(float(msg["frac"]))

    try:
        client.subscribe_topic(tasks.PROGRESS_TOPIC, on_progress)
        run = client.submit(tasks.run_job, job_id, config, trajectory, key=f"csfilter-run-{job_id}", pure=False)
        futs = [
            client.submit(tasks.result_json, run, key=f"csfilter-json-{job_id}", pure=False),
            client.submit(tasks.result_csv, run, key=f"csfilter-csv-{job_id}", pure=False),
        ]
        del run
        try:
            with sigterm_exits():
                js, cs = client.gather(futs)
        except BaseException:
            with contextlib.suppress(Exception):
                Event(tasks.cancel_event_name(job_id), client=client).set()
                client.cancel(futs)
            raise
        if js[0] != "done":
            raise ClusterError(f"the run was cancelled on the cluster: {js[1]}")
        return js[1], cs[1]
    finally:
        with contextlib.suppress(Exception):
            client.unsubscribe_topic(tasks.PROGRESS_TOPIC)
        cluster.close()


class _DaskCluster:
    """What ``csfilter run --scheduler`` and ``csfilter reproduce --scheduler`` run on (registered in
    the ``csfilter.cluster`` entry-point group; see :mod:`csfilter.extensions`)."""

    def run(
        self,
        address: str,
        config: RunConfig,
        trajectory: Trajectory | None,
        progress: Callable[[float], None] | None = None,
    ) -> tuple[bytes, bytes | None]:
        return run_remote(address, config, trajectory, progress)

    @contextlib.contextmanager
    def executor(self, address: str) -> Iterator[tuple[S.Executor, str]]:
        from .cluster import start
        from .sweeps import dask_executor

        cluster = start(address, workers=0)
        try:
            yield dask_executor(cluster.client), cluster.scheduler_address
        finally:
            cluster.close()


CLUSTER = _DaskCluster()
