"""The job system: every REST run, export and sweep cell is a task on a Dask cluster.

With no scheduler configured the server starts an embedded ``LocalCluster`` of worker processes
sized to the CPUs it may use, and closes it on exit; ``CSFILTER_SCHEDULER`` (or ``--scheduler``)
points it at an existing cluster started with ``dask scheduler`` / ``dask worker``. What this
package keeps is a thin adapter over ``dask.distributed``:

- :mod:`.cost` — the cost model and per-request limits (a 422 before any work starts);
- :mod:`.store` — the result store (bytes and age);
- :mod:`.cluster` — the cluster's lifecycle, sized by :func:`app.settings.usable_cpus`;
- :mod:`.tasks` — what runs on a worker (its preparation, a run, a cell);
- :mod:`.manager` — run records, limits and 429s, progress, cancel, results;
- :mod:`.submit` — the one way a run becomes a job (REST runs and the live exports);
- :mod:`.sweeps` — sweeps: cells as tasks, cached by config hash.

Why worker processes and not threads of the server: a batch is CPU-bound and much of it holds
the GIL (the Python between compiled kernels, and above all serialising the result): with a
batch in a thread of the server the event loop stalls during the run, and for seconds while a
large result is serialised. In worker processes the server stays responsive, jobs run
in parallel, and a job that crashes its process fails (or is retried by Dask) while a fresh
worker takes its place.
"""

from ..settings import usable_cpus
from .cluster import Cluster, ClusterError
from .cost import Estimate, LimitError, ServerBusy, check_limits, estimate
from .manager import Job, JobManager
from .submit import OverLimit, Submission, submit_run

__all__ = [
    "Cluster",
    "ClusterError",
    "Estimate",
    "Job",
    "JobManager",
    "LimitError",
    "OverLimit",
    "ServerBusy",
    "Submission",
    "check_limits",
    "estimate",
    "submit_run",
    "usable_cpus",
]
