"""A Dask worker preload: the worker makes its kernels ready *before* it registers with the scheduler.

Dask runs a worker's preloads (``dask_setup``) in ``Worker.start``, before the worker connects
to the scheduler; the worker plugins a client registers run later, inside the registration, and
Dask sends no heartbeat until they return. A plugin that loads the kernels (seconds; minutes
on a loaded machine when they must be compiled) therefore leaves a fresh worker registered but
silent: the scheduler's worker-ttl takes it for dead and restarts it, and the restart starts over
(dask/distributed#8694 is the same trap with a slow plugin). Loaded here instead, a worker is
ready the moment the scheduler first hears of it, and its heartbeats run from then on.

The embedded cluster passes this module to every worker (``LocalCluster(preload=[...])``). On a
cluster of your own, start the workers with it too::

    dask worker tcp://HOST:8786 --preload app.jobs.preload

Without it the :class:`~app.jobs.tasks.PrepareWorker` plugin prepares the worker in the
background after registration (heartbeats keep running; a small run waits for the worker to say
it is ready).
"""

from __future__ import annotations

import asyncio
from typing import Any

from . import tasks

__all__ = ["dask_setup"]


async def dask_setup(worker: Any) -> None:
    """Make this worker ready to run jobs (off its event loop, which keeps serving its nanny)."""
    await asyncio.get_running_loop().run_in_executor(None, tasks.prepare_worker)
    tasks.PREPARED.set()
